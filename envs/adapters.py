"""Any gymnax or Brax environment as an eieo-jax environment: a barrier from a feature function and a region, its
weight, mask, scale and geometry traced, and a homotopy-class rule.

    import gymnax, envs
    from envs import regions

    inner, inner_params = gymnax.make("Pendulum-v1")
    env = envs.from_gymnax(inner, inner_params,
                           feature=lambda s: jnp.stack([jnp.cos(s.theta), jnp.sin(s.theta)]),  # the pole's tip
                           region=regions.ball([0.0, 1.0], 0.3), penalty=10.0,
                           classes=regions.SideAtCrossing(along=0, at=0.9, side=1))
    params = env.make_params(barrier_alpha=0.5)      # traced like every env's: α, mask, scale, region geometry
    state = env.step(env.reset(key, params), action, params)

    brax_env = envs.from_brax(brax.envs.get_environment("inverted_pendulum", backend="mjx"),
                              feature=lambda s: s.pipeline_state.q, region=regions.band(0, 0.2, 0.5),
                              classes=regions.SideAtCrossing(along=1, at=0.1, side=0), max_steps=200)

The adapted env's reward is the wrapped env's minus ``α · penalty`` on every step whose feature lies in an active
cell (``barrier_mask``), so the relaxed task is ``α = 0`` or the mask off and the barrier never enters the wrapped
env's dynamics. Its params are :class:`AdaptedParams` (the wrapped env's own params under ``inner``, traced too).
Episodes end when the wrapped env terminates or after ``max_steps`` (truncated); auto-reset is
:class:`envs.core.AutoReset`'s, never the wrapped env's. The wrapped env, the feature function and the class rule
are static (part of the env's identity: keep one object per task so equal envs share compiled programs).
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs import regions as rg
from envs.core import Environment, State, StepMetrics, Trajectory, float_dtype
from envs.spaces import Box, Discrete


@struct.dataclass
class AdaptedParams:
    """Traced task parameters of an adapted env.

    inner: pytree         the wrapped env's params (gymnax ``EnvParams``; ``None`` for Brax).
    barrier_alpha: f[]    barrier weight α (0: the relaxed task).
    barrier_mask: bool[N] active cells of ``region``.
    barrier_scale: f[]    each cell's size about its centre (a barrier-size curriculum grows it).
    barrier_penalty: f[]  the per-step penalty inside an active cell, charged as ``α · penalty``.
    region: Region        the cells' geometry (:mod:`envs.regions`), traced.
    """

    inner: Any
    barrier_alpha: jax.Array
    barrier_mask: jax.Array
    barrier_scale: jax.Array
    barrier_penalty: jax.Array
    region: Any


@struct.dataclass
class AdaptedState:
    """``inner``: the wrapped env's state; ``t: i32[]`` steps in this episode; ``cls: i32[NB]`` the running class."""

    inner: Any
    t: jax.Array
    cls: jax.Array


class FeatureBarrierEnv(Environment):
    """The contract around a wrapped env; subclasses say how to reset and step it (:class:`GymnaxEnv`,
    :class:`BraxEnv`)."""

    static_fields = ("inner_env", "feature_fn", "classes", "max_steps")

    def __init__(self, inner_env, feature: Callable, region: rg.Region, classes, penalty: float, max_steps: int,
                 action_space: Box | Discrete, obs_size: int, inner_params: Any = None, neighbors=None):
        if int(max_steps) < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
        self.inner_env, self.feature_fn, self.classes, self.max_steps = inner_env, feature, classes, int(max_steps)
        self._space, self.obs_size, self._inner_params = action_space, int(obs_size), inner_params
        self._region, self._penalty = region, float(penalty)
        self.feature_size = self._probe_feature_size()
        self.n_cells = int(jax.eval_shape(lambda r: r.hits(jnp.zeros(self.feature_size), 1.0), region).shape[0])
        self.n_barriers = int(classes.n_barriers)
        self.class_names = dict(getattr(classes, "class_names", self.class_names))
        self._neighbors = (np.zeros((self.n_cells, self.n_cells), bool) if neighbors is None
                           else np.asarray(neighbors, bool))
        if isinstance(action_space, Box):
            self.action_size, self.action_low, self.action_high = action_space.size, action_space.low, action_space.high

    @property
    def action_space(self) -> Box | Discrete:
        return self._space

    def default_params(self) -> AdaptedParams:
        f = float_dtype()
        return AdaptedParams(inner=self._inner_params, barrier_alpha=jnp.asarray(1.0, f),
                             barrier_mask=jnp.ones(self.n_cells, bool), barrier_scale=jnp.asarray(1.0, f),
                             barrier_penalty=jnp.asarray(self._penalty, f), region=self._region)

    def _convert_param(self, name, value):
        if name in ("region", "inner"):  # pytrees of their own: a region of envs.regions, the wrapped env's params
            default = getattr(self.default_params(), name)
            same = jax.tree.structure(value) == jax.tree.structure(default) and all(
                jnp.shape(a) == jnp.shape(b) for a, b in zip(jax.tree.leaves(value), jax.tree.leaves(default)))
            if not same:
                raise ValueError(f"{type(self).__name__}: parameter {name!r} must have the default's type and shapes "
                                 f"({default!r}), got {value!r}")
            return value
        return super()._convert_param(name, value)

    # ---- the wrapped env (subclasses) ------------------------------------------------------------------------
    def _probe_feature_size(self) -> int:
        raise NotImplementedError

    def _inner_reset(self, key: jax.Array, inner_params: Any) -> tuple[jax.Array, Any]:
        """``(obs f[OBS], inner state)``."""
        raise NotImplementedError

    def _inner_step(self, key, inner_state, action, inner_params) -> tuple[jax.Array, Any, jax.Array, jax.Array]:
        """``(obs, inner state, reward f[], terminated bool[])`` without any auto-reset."""
        raise NotImplementedError

    # ---- the contract ---------------------------------------------------------------------------------------
    def feature(self, state: State) -> jax.Array:
        return jnp.asarray(self.feature_fn(state.env_state.inner), float_dtype())

    def barrier_hits(self, feature: jax.Array, params: AdaptedParams) -> jax.Array:
        return params.region.hits(feature, params.barrier_scale)

    def cell_centers(self, params: AdaptedParams) -> jax.Array:
        return params.region.centers()

    def cell_neighbors(self) -> np.ndarray:
        return self._neighbors

    def reset(self, key: jax.Array, params: AdaptedParams) -> State:
        key, reset_key = jax.random.split(key)
        obs, inner = self._inner_reset(reset_key, params.inner)
        f = float_dtype()
        obs = jnp.ravel(obs).astype(f)
        cls = jnp.zeros(self.n_barriers, jnp.int32)
        return State(obs=obs, reward=jnp.zeros((), f), terminated=jnp.zeros((), bool),
                     truncated=jnp.zeros((), bool), env_state=AdaptedState(inner=inner, t=jnp.zeros((), jnp.int32),
                                                                            cls=cls),
                     key=key, metrics=StepMetrics(collided=jnp.zeros((), bool), homotopy_class=cls),
                     final_obs=obs)

    def step(self, state: State, action: jax.Array, params: AdaptedParams) -> State:
        self.check_action(action)
        key, step_key = jax.random.split(state.key)
        obs, inner, reward, terminated = self._inner_step(step_key, state.env_state.inner, action, params.inner)
        feature = jnp.asarray(self.feature_fn(inner), float_dtype())
        hits = self.barrier_hits(feature, params)
        collided = jnp.any(hits & params.barrier_mask) & (params.barrier_alpha > 0)
        cls = self.classes.update(state.env_state.cls, feature, hits)
        t = state.env_state.t + 1
        terminated = jnp.asarray(terminated, bool)
        obs = jnp.ravel(obs).astype(float_dtype())
        reward = (jnp.asarray(reward, float_dtype())
                  - params.barrier_alpha * params.barrier_penalty * jnp.any(hits & params.barrier_mask))
        return State(obs=obs, reward=reward, terminated=terminated, truncated=(t >= self.max_steps) & ~terminated,
                     env_state=AdaptedState(inner=inner, t=t, cls=cls), key=key,
                     metrics=StepMetrics(collided=collided, homotopy_class=cls), final_obs=obs)

    def homotopy_class(self, traj: Trajectory, params: AdaptedParams, mask: jax.Array | None = None) -> jax.Array:
        """The class rule run over ``traj``'s valid steps (``mask`` restricts the cells that count as
        ``THROUGH``; default every cell, as the running class in ``step``)."""
        mask = jnp.ones(self.n_cells, bool) if mask is None else mask

        def body(cls, x):
            feature, valid = x
            new = self.classes.update(cls, feature, self.barrier_hits(feature, params) & mask)
            return jnp.where(valid, new, cls), None

        cls, _ = jax.lax.scan(body, jnp.zeros(self.n_barriers, jnp.int32), (traj.feature, traj.valid))
        return cls


class GymnaxEnv(FeatureBarrierEnv):
    """A gymnax environment (``reset_env`` / ``step_env``, without gymnax's own auto-reset)."""

    def _probe_feature_size(self) -> int:
        _, state = jax.eval_shape(self.inner_env.reset_env, jax.random.key(0), self._inner_params)
        return int(jax.eval_shape(self.feature_fn, state).shape[0])

    def _inner_reset(self, key, inner_params):
        return self.inner_env.reset_env(key, inner_params)

    def _inner_step(self, key, inner_state, action, inner_params):
        obs, inner, reward, done, _ = self.inner_env.step_env(key, inner_state, action, inner_params)
        return obs, inner, reward, done


class BraxEnv(FeatureBarrierEnv):
    """A ``brax.envs.Env`` (any pipeline, MJX included, so MuJoCo Playground's Brax-style envs too); its own
    params are ``None`` and its step takes no key."""

    def _probe_feature_size(self) -> int:
        state = jax.eval_shape(self.inner_env.reset, jax.random.key(0))
        return int(jax.eval_shape(self.feature_fn, state).shape[0])

    def _inner_reset(self, key, inner_params):
        del inner_params
        state = self.inner_env.reset(key)
        return state.obs, state

    def _inner_step(self, key, inner_state, action, inner_params):
        del key, inner_params
        state = self.inner_env.step(inner_state, action)
        return state.obs, state, state.reward, state.done > 0.5


def _gymnax_space(space) -> Box | Discrete:
    """gymnax's action space as ours (a ``Box`` of one bound, or ``Discrete``)."""
    if hasattr(space, "n") or hasattr(space, "num_categories"):
        return Discrete(int(getattr(space, "num_categories", getattr(space, "n", 0))))
    low, high = np.asarray(space.low, float), np.asarray(space.high, float)
    if low.min() != low.max() or high.min() != high.max():
        raise ValueError(f"the gymnax action space has per-component bounds {low} .. {high}; eieo-jax's Box has one")
    return Box(float(low.min()), float(high.max()), int(np.prod(space.shape) or 1))


def from_gymnax(env, params=None, *, feature: Callable, region: rg.Region, classes, penalty: float = 1.0,
                max_steps: int | None = None, neighbors=None) -> GymnaxEnv:
    """A gymnax ``env`` (and its ``params``, default ``env.default_params``) with a barrier: ``feature(state) ->
    f[F]`` of the gymnax state, a ``region`` of that space (:mod:`envs.regions`), the class rule ``classes``
    (e.g. :class:`envs.regions.SideAtCrossing`), the per-step ``penalty``; ``max_steps`` defaults to
    ``params.max_steps_in_episode``."""
    params = env.default_params if params is None else params
    max_steps = int(max_steps or getattr(params, "max_steps_in_episode", 0) or 0)
    if not max_steps:
        raise ValueError("give max_steps: the gymnax params have no max_steps_in_episode")
    obs, _ = jax.eval_shape(env.reset_env, jax.random.key(0), params)
    return GymnaxEnv(env, feature, region, classes, penalty, max_steps, _gymnax_space(env.action_space(params)),
                     int(np.prod(obs.shape)), inner_params=params, neighbors=neighbors)


def from_brax(env, *, feature: Callable, region: rg.Region, classes, penalty: float = 1.0, max_steps: int = 1000,
              neighbors=None) -> BraxEnv:
    """A Brax ``env`` (actions in ``[-1, 1]^action_size``) with a barrier: ``feature(brax_state) -> f[F]`` (e.g.
    ``lambda s: s.pipeline_state.q``), a ``region``, the class rule, the per-step ``penalty``, and the time limit
    ``max_steps`` (Brax envs have none of their own)."""
    obs = jax.eval_shape(env.reset, jax.random.key(0)).obs
    return BraxEnv(env, feature, region, classes, penalty, max_steps, Box(-1.0, 1.0, int(env.action_size)),
                   int(np.prod(obs.shape)), neighbors=neighbors)
