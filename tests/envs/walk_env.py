"""A tiny gymnax environment for the adapter and transfer tests (the notebook ``own_env.ipynb`` defines the same
one): a point from (0, 0) to y >= 4, paid ``0.1 · side · x`` per step."""

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces


@struct.dataclass
class WalkState(environment.EnvState):
    pos: jax.Array
    time: int


@struct.dataclass
class WalkParams(environment.EnvParams):
    side: float = -1.0
    max_steps_in_episode: int = 40


class Walk(environment.Environment):
    @property
    def default_params(self):
        return WalkParams()

    def reset_env(self, key, params):
        state = WalkState(pos=0.05 * jax.random.normal(key, (2,)), time=0)
        return self.get_obs(state), state

    def step_env(self, key, state, action, params):
        pos = state.pos + 0.25 * jnp.clip(action, -1.0, 1.0)
        pos = pos.at[0].set(jnp.clip(pos[0], -2.0, 2.0))  # walls at x = ±2
        done = pos[1] >= 4.0
        reward = (pos[1] - state.pos[1]) + 0.1 * params.side * pos[0] + 5.0 * done
        state = WalkState(pos=pos, time=state.time + 1)
        return self.get_obs(state), state, reward, done, {}

    def get_obs(self, state, params=None, key=None):
        return jnp.concatenate([state.pos, jnp.array([state.time / 40.0])])

    def action_space(self, params=None):
        return spaces.Box(-1.0, 1.0, (2,))
