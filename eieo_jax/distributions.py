"""Policy distributions, chosen statically from the env's action space (in the spirit of Brax's
``parametric_action_distribution``). The network's policy head emits ``P = param_size`` numbers per state
(``pi: f[..., P]``) plus a state-independent ``log_std: f[A]`` for the Gaussian; the loss only ever sees
log-probabilities and entropies, so it does not know which distribution it trains.

* :class:`Gaussian` — diagonal, state-independent log-std (SB's PPO2 policy, SPEC §1.1). ``sample`` draws the
  unclipped action PPO stores; :meth:`Gaussian.to_env` clips it to the box on the way out; ``mode`` is the
  clipped mean (the reference's deterministic ``predict``).
* :class:`Categorical` — logits over ``n`` actions; ``mode`` is the argmax (SPEC §1.1, Lunar Lander).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from envs.spaces import Box, Discrete

LOG_2PI = math.log(2 * math.pi)


@dataclasses.dataclass(frozen=True)
class Gaussian:
    """Diagonal Gaussian over ``f[size]`` with mean ``pi`` and a state-independent ``log_std: f[size]``."""

    size: int
    low: float
    high: float
    uses_log_std = True

    @property
    def param_size(self) -> int:
        return self.size

    def sample(self, key: jax.Array, pi: jax.Array, log_std: jax.Array) -> jax.Array:
        """``f[..., A]``, unclipped."""
        return pi + jnp.exp(log_std) * jax.random.normal(key, pi.shape, pi.dtype)

    def log_prob(self, pi: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
        """``f[...]``."""
        z = (action - pi) * jnp.exp(-log_std)
        return jnp.sum(-0.5 * z**2 - log_std - 0.5 * LOG_2PI, axis=-1)

    def entropy(self, pi: jax.Array, log_std: jax.Array) -> jax.Array:
        """``Σ (log σ + ½ ln 2πe)``, broadcast to ``f[...]``."""
        return jnp.broadcast_to(jnp.sum(log_std + 0.5 * (LOG_2PI + 1.0)), pi.shape[:-1])

    def mode(self, pi: jax.Array) -> jax.Array:
        """The clipped mean, ``f[..., A]``."""
        return self.to_env(pi)

    def to_env(self, action: jax.Array) -> jax.Array:
        return jnp.clip(action, self.low, self.high)


@dataclasses.dataclass(frozen=True)
class Categorical:
    """Categorical over ``n`` actions with logits ``pi: f[..., n]``; actions ``i32[...]``."""

    n: int
    uses_log_std = False

    @property
    def param_size(self) -> int:
        return self.n

    def sample(self, key: jax.Array, pi: jax.Array, log_std: jax.Array | None = None) -> jax.Array:
        return jax.random.categorical(key, pi, axis=-1).astype(jnp.int32)

    def log_prob(self, pi: jax.Array, log_std: jax.Array | None, action: jax.Array) -> jax.Array:
        logp = jax.nn.log_softmax(pi, axis=-1)
        return jnp.take_along_axis(logp, action[..., None].astype(jnp.int32), axis=-1)[..., 0]

    def entropy(self, pi: jax.Array, log_std: jax.Array | None = None) -> jax.Array:
        logp = jax.nn.log_softmax(pi, axis=-1)
        return -jnp.sum(jnp.exp(logp) * logp, axis=-1)

    def mode(self, pi: jax.Array) -> jax.Array:
        return jnp.argmax(pi, axis=-1).astype(jnp.int32)

    def to_env(self, action: jax.Array) -> jax.Array:
        return action


Distribution = Gaussian | Categorical


def for_space(space: Box | Discrete) -> Distribution:
    """The policy distribution of an action space (static)."""
    if isinstance(space, Box):
        return Gaussian(int(space.size), float(space.low), float(space.high))
    if isinstance(space, Discrete):
        return Categorical(int(space.n))
    raise TypeError(f"no policy distribution for action space {space!r}")
