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
from envs import validate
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
                 action_space: Box | Discrete, obs_size: int, inner_params: Any = None, neighbors=None,
                 action_map: tuple | None = None):
        self.max_steps = validate.integer("max_steps", max_steps, lo=1)
        self.inner_env, self.feature_fn, self.classes = inner_env, feature, classes
        self._space, self.obs_size, self._inner_params = action_space, int(obs_size), inner_params
        self._region = region
        self._penalty = validate.number("penalty", penalty, lo=0.0)
        self._action_map = action_map
        # one abstract evaluation on a reset state: the feature's size, then every index and shape against it
        self.feature_size = self._probe_feature()
        self.n_cells = self._check_region(region)
        self.n_barriers = self._check_classes(classes)
        self.class_names = dict(getattr(classes, "class_names", self.class_names))
        self._neighbors = np.zeros((self.n_cells, self.n_cells), bool)
        if neighbors is not None:
            self._neighbors = validate.array("neighbors", neighbors).astype(bool)
            if self._neighbors.shape != (self.n_cells,) * 2:
                raise ValueError(f"neighbors must be bool[{self.n_cells}, {self.n_cells}] (one row and column per "
                                 f"cell of the region), got shape {self._neighbors.shape}")
        if isinstance(action_space, Box):
            self.action_size, self.action_low, self.action_high = action_space.size, action_space.low, action_space.high

    def _probe_feature(self) -> int:
        """``D`` of the feature ``f[D]`` on a reset state of the wrapped env (evaluated abstractly, by
        ``jax.eval_shape``: no compile, no physics); raises ``ValueError`` unless it is a 1-D numeric array."""
        state = self._reset_shape()
        try:
            f = jax.eval_shape(self.feature_fn, state)
        except Exception as e:  # the user's function: say where it failed
            raise ValueError(f"feature(state) failed on the wrapped env's reset state: {type(e).__name__}: {e}") from e
        ok = isinstance(f, jax.ShapeDtypeStruct) and len(f.shape) == 1 and f.shape[0] >= 1
        if not ok or np.dtype(f.dtype).kind not in "biuf":
            got = f"shape {f.shape} ({f.dtype})" if isinstance(f, jax.ShapeDtypeStruct) else type(f).__name__
            raise ValueError(f"feature must return f[D], one numeric vector per state (D >= 1), got {got}; wrap a "
                             f"scalar as jnp.atleast_1d(x) or jnp.stack([x, y]), flatten an array with jnp.ravel")
        return int(f.shape[0])

    def _check_region(self, region) -> int:
        """The region's cell count ``N``, after its dimension and indices are checked against the feature."""
        if not hasattr(region, "hits"):
            raise TypeError(f"region must be a region of envs.regions (ball, box, band, half_space) or have "
                            f"hits(feature, scale) -> bool[N], got {type(region).__name__}")
        if hasattr(region, "check"):
            region.check(self.feature_size)
        f = float_dtype()
        try:
            hits = jax.eval_shape(lambda r: r.hits(jnp.zeros(self.feature_size, f), jnp.ones((), f)), region)
        except Exception as e:
            raise ValueError(f"region.hits failed on the feature f[{self.feature_size}]: {type(e).__name__}: "
                             f"{e}") from e
        if not isinstance(hits, jax.ShapeDtypeStruct) or len(hits.shape) != 1 or hits.dtype != jnp.bool_:
            raise ValueError(f"region.hits must return bool[N] (one entry per cell), got {hits}")
        return int(hits.shape[0])

    def _check_classes(self, classes) -> int:
        """The rule's barrier count, after its indices are checked against the feature and its ``update`` is
        evaluated once (abstractly) to return ``i32[n_barriers]``."""
        if not (hasattr(classes, "n_barriers") and hasattr(classes, "update")):
            raise TypeError(f"classes must be a class rule (e.g. envs.regions.SideAtCrossing) with n_barriers and "
                            f"update(cls, feature, inside) -> cls, got {classes!r}")
        n = validate.integer("classes.n_barriers", classes.n_barriers, lo=1)
        if hasattr(classes, "check"):
            classes.check(self.feature_size)
        sds = jax.ShapeDtypeStruct
        try:
            out = jax.eval_shape(classes.update, sds((n,), jnp.int32), sds((self.feature_size,), float_dtype()),
                                 sds((self.n_cells,), jnp.bool_))
        except Exception as e:
            raise ValueError(f"classes.update failed on the feature f[{self.feature_size}]: {type(e).__name__}: "
                             f"{e}") from e
        if not isinstance(out, sds) or out.shape != (n,) or np.dtype(out.dtype).kind not in "iu":
            raise ValueError(f"classes.update must return i32[{n}] (one class code per barrier), got {out}")
        return n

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
            if name == "region" and hasattr(value, "check"):
                value.check(self.feature_size)
            return value
        host = self._host(name, value) if name in ("barrier_penalty", "barrier_scale") else None
        if host is not None and name == "barrier_penalty":
            validate.in_range(f"{type(self).__name__}: parameter 'barrier_penalty'", host, 0.0)
        if host is not None and name == "barrier_scale":
            validate.in_range(f"{type(self).__name__}: parameter 'barrier_scale'", host, 0.0, lo_open=True,
                              hint="; the relaxed task is barrier_mask all False or barrier_alpha 0")
        return super()._convert_param(name, value)

    # ---- the wrapped env (subclasses) ------------------------------------------------------------------------
    def _reset_shape(self) -> Any:
        """The wrapped env's state after a reset, abstract (``jax.eval_shape``)."""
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
        if self._action_map is not None:  # [-1, 1] per component to the wrapped env's own bounds
            low, high = self._action_map
            action = jnp.asarray(action, float_dtype())
            action = jnp.asarray(low, action.dtype) + (action + 1) / 2 * jnp.asarray(high - low, action.dtype)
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

    def _reset_shape(self):
        return jax.eval_shape(self.inner_env.reset_env, jax.random.key(0), self._inner_params)[1]

    def _inner_reset(self, key, inner_params):
        return self.inner_env.reset_env(key, inner_params)

    def _inner_step(self, key, inner_state, action, inner_params):
        obs, inner, reward, done, _ = self.inner_env.step_env(key, inner_state, action, inner_params)
        return obs, inner, reward, done


class BraxEnv(FeatureBarrierEnv):
    """A ``brax.envs.Env`` (any pipeline, MJX included, so MuJoCo Playground's Brax-style envs too); its own
    params are ``None`` and its step takes no key."""

    def _reset_shape(self):
        return jax.eval_shape(self.inner_env.reset, jax.random.key(0))

    def _inner_reset(self, key, inner_params):
        del inner_params
        state = self.inner_env.reset(key)
        return state.obs, state

    def _inner_step(self, key, inner_state, action, inner_params):
        del key, inner_params
        state = self.inner_env.step(inner_state, action)
        return state.obs, state, state.reward, state.done > 0.5


def _gymnax_space(space) -> tuple[Box | Discrete, tuple | None]:
    """gymnax's action space as ours: ``Discrete``, a ``Box`` of one bound, or, for per-component finite bounds,
    ``Box(-1, 1)`` with the map to the wrapped env's bounds (``(low f[A], high f[A])``, applied in ``step``)."""
    if hasattr(space, "n") or hasattr(space, "num_categories"):
        return Discrete(int(getattr(space, "num_categories", getattr(space, "n", 0)))), None
    size = int(np.prod(space.shape) or 1)
    low = np.broadcast_to(np.asarray(space.low, float), (size,)).copy()
    high = np.broadcast_to(np.asarray(space.high, float), (size,)).copy()
    if low.min() == low.max() and high.min() == high.max():
        return Box(float(low[0]), float(high[0]), size), None
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low < high)):
        raise ValueError(f"the gymnax action space has per-component bounds {low.tolist()} .. {high.tolist()}; "
                         f"eieo-jax maps per-component bounds from [-1, 1] only when every bound is finite and "
                         f"low < high: wrap the env so that its action space has one bound (e.g. rescale its "
                         f"actions in step_env)")
    return Box(-1.0, 1.0, size), (low, high)


def from_gymnax(env, params=None, *, feature: Callable, region: rg.Region, classes, penalty: float = 1.0,
                max_steps: int | None = None, neighbors=None) -> GymnaxEnv:
    """A gymnax ``env`` (and its ``params``, default ``env.default_params``) with a barrier: ``feature(state) ->
    f[F]`` of the gymnax state, a ``region`` of that space (:mod:`envs.regions`), the class rule ``classes``
    (e.g. :class:`envs.regions.SideAtCrossing`), the per-step ``penalty``; ``max_steps`` defaults to
    ``params.max_steps_in_episode``.

    The feature, the region and the class rule are checked once at construction, on the feature of a reset state
    (abstractly): the feature must be ``f[D]``, the region live in that space and every index of the region and
    the rule be below ``D`` (``ValueError`` naming it). An action space with per-component bounds becomes
    ``Box(-1, 1)``, mapped affinely to the wrapped env's bounds in ``step``."""
    params = env.default_params if params is None else params
    if max_steps is None:
        max_steps = getattr(params, "max_steps_in_episode", None)
        if max_steps is None:
            raise ValueError("give max_steps: the gymnax params have no max_steps_in_episode")
        max_steps = validate.integer("params.max_steps_in_episode", int(np.asarray(max_steps)), lo=1)
    obs, _ = jax.eval_shape(env.reset_env, jax.random.key(0), params)
    space, action_map = _gymnax_space(env.action_space(params))
    return GymnaxEnv(env, feature, region, classes, penalty, max_steps, space, int(np.prod(obs.shape)),
                     inner_params=params, neighbors=neighbors, action_map=action_map)


def from_brax(env, *, feature: Callable, region: rg.Region, classes, penalty: float = 1.0, max_steps: int = 1000,
              neighbors=None) -> BraxEnv:
    """A Brax ``env`` (actions in ``[-1, 1]^action_size``) with a barrier: ``feature(brax_state) -> f[F]`` (e.g.
    ``lambda s: s.pipeline_state.q``), a ``region``, the class rule, the per-step ``penalty``, and the time limit
    ``max_steps`` (Brax envs have none of their own)."""
    obs = jax.eval_shape(env.reset, jax.random.key(0)).obs
    size = validate.integer("env.action_size", env.action_size, lo=1)
    return BraxEnv(env, feature, region, classes, penalty, max_steps, Box(-1.0, 1.0, size),
                   int(np.prod(obs.shape)), neighbors=neighbors)
