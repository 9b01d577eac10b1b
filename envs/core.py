"""The environment contract every eieo-jax environment follows (DESIGN §3).

Static vs traced
----------------
* An :class:`Environment` object is **static** configuration: shapes, horizon, world geometry constants,
  flags that change code (e.g. ``persist_pid``). It is hashable by identity and closed over by ``jit``.
* Its ``EnvParams`` (a ``flax.struct.dataclass`` defined per env) is **traced**: every leaf is an array, so
  a sweep can ``vmap`` over barrier weight α, barrier mask / barrier scale and homotopy target without
  recompiling. Build params with :meth:`Environment.make_params`, which validates names, shapes and values
  *before* tracing and raises ``ValueError`` naming the bad value.

Functional API (gymnax-style, one signature for every env)::

    params = env.make_params(barrier_size=7.0, homotopy="left")
    state  = env.reset(key, params)            # -> State
    state  = env.step(state, action, params)   # -> State, pure, no Python branching on traced values

``State.terminated`` (the MDP ended: goal, crash, out of the world) and ``State.truncated`` (time limit) are
kept apart. Auto-reset lives in one wrapper, :class:`AutoReset`, never in an env's ``step``.

Barriers are data. An env describes its barrier set ``S_b`` as ``n_cells`` cells; ``EnvParams`` carries
``barrier_alpha`` (penalty applied is ``α·M``) and ``barrier_mask: bool[n_cells]`` (the barrier-set
curriculum), plus whatever continuous scale the env grows. The relaxed task is ``alpha = 0`` or an all-false
mask, never a zero-size geometry.

Barriers live in a *feature space* the env defines: :meth:`Environment.feature` maps a state to ``f[F]`` (the
car's (x, y, heading), the lander's (x, y), a 3-D end-effector position, a joint angle …), a :class:`Trajectory`
records features, and a barrier is a region of that space. :meth:`Environment.barrier` reads the shared
:class:`BarrierParams` view (α, mask, scale) of any ``EnvParams``; an env that describes its cells per feature
(:meth:`Environment.barrier_hits`) gets the collision oracle for free from the base class.

Action spaces are declared on the env (:attr:`Environment.action_space`, :mod:`envs.spaces`); the trainer picks
the policy distribution from it (Gaussian for ``Box``, categorical for ``Discrete``).

Oracles (needed by Algorithm 2 and by the evaluation metrics), both pure and jittable:

* :meth:`Environment.trajectory_collides` — does a trajectory visit the cells of a given sub-mask?
* :meth:`Environment.homotopy_class` — which side of each barrier did a trajectory pass
  (:data:`NOT_REACHED`, :data:`LEFT`, :data:`RIGHT` or :data:`THROUGH` per barrier; what "left" means is the
  env's, named in :attr:`Environment.class_names`)?
"""

from __future__ import annotations

import abc
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs import validate
from envs.spaces import Box, Discrete

# Homotopy-class codes, one per barrier (int32).
NOT_REACHED = 0  # the trajectory never crossed the barrier's line
LEFT = 1  # passed on the −x side of the barrier
RIGHT = 2  # passed on the +x side of the barrier
THROUGH = 3  # crossed the line within the barrier's extent
CLASS_NAMES = {NOT_REACHED: "none", LEFT: "left", RIGHT: "right", THROUGH: "through"}


def float_dtype():
    """The default float dtype: float32, or float64 when ``jax_enable_x64`` is on."""
    return jnp.zeros(()).dtype if jax.config.jax_enable_x64 else jnp.float32


@struct.dataclass
class StepMetrics:
    """Small typed per-step metrics every env reports.

    collided: bool[]              the agent overlapped an *active, penalised* barrier cell at this step.
    homotopy_class: i32[N_BAR]    class of the episode so far, per barrier (codes above; ``NOT_REACHED``
                                  until the agent crosses that barrier's line).
    """

    collided: jax.Array
    homotopy_class: jax.Array


@struct.dataclass
class State:
    """What ``reset``/``step`` return.

    obs: f[OBS]            observation after the step (after an auto-reset, the first obs of the new episode).
    reward: f[]            reward of the last step (0 after ``reset``).
    terminated: bool[]     the episode ended by the MDP (goal, out of world, crash).
    truncated: bool[]      the episode hit the time limit without terminating.
    env_state: pytree      the env's internal state (car, controller, step counter, physics...).
    key: PRNGKey           for envs whose step is stochastic; deterministic envs carry it untouched.
    metrics: StepMetrics   typed per-step metrics.
    final_obs: f[OBS]      the observation the step actually reached, before any auto-reset (equal to ``obs``
                           without the wrapper); needed to bootstrap through truncation.
    """

    obs: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    env_state: Any
    key: jax.Array
    metrics: StepMetrics
    final_obs: jax.Array

    @property
    def done(self) -> jax.Array:
        return jnp.logical_or(self.terminated, self.truncated)


@struct.dataclass
class BarrierParams:
    """The barrier part every ``EnvParams`` shares (a view: :meth:`Environment.barrier`).

    alpha: f[]           barrier weight α (penalty applied is α·M); 0 = the relaxed task.
    mask: bool[N_CELLS]  active barrier cells (the barrier-set curriculum); all False = the relaxed task.
    scale: f[...]        the continuous size the env grows (Nav1 size, Nav2 widths, the lander's half-width
                         factor); its shape is the env's.
    """

    alpha: jax.Array
    mask: jax.Array
    scale: jax.Array


@struct.dataclass
class Trajectory:
    """A fixed-length trajectory for the oracles.

    feature: f[T, F]  the env's barrier feature after each step (:meth:`Environment.feature`; the navigation
                      envs' is (x, y, heading), the lander's (x, y)); ``feature[:, :2]`` is what plots draw.
    valid: bool[T]    False for padding after the episode ended.
    """

    feature: jax.Array
    valid: jax.Array

    @property
    def pose(self) -> jax.Array:
        """Alias of ``feature`` (the navigation envs' (x, y, heading))."""
        return self.feature


def signed_target(value, names: dict, what: str = "homotopy target"):
    """A ±1 class target given by name (``names``: name -> ±1) or number; raises ``ValueError`` naming the
    valid choices. Traced values pass unchecked."""
    if isinstance(value, str):
        if value not in names:
            raise ValueError(f"{what} must be one of {sorted(names)}, got {value!r}")
        return names[value]
    if not isinstance(value, jax.core.Tracer) and not np.all(np.isin(np.asarray(value), (1.0, -1.0))):
        raise ValueError(f"{what} must be one of {sorted(names)} (±1), got {value!r}")
    return value


class MDP(abc.ABC):
    """The MDP half of the contract: static configuration (value semantics), validated traced params, pure
    ``reset``/``step``; see the module docstring."""

    #: dimension of the observation vector
    obs_size: int
    #: dimension of the continuous action vector (``Box`` envs; see :attr:`action_space`)
    action_size: int
    #: episode time limit (steps)
    max_steps: int
    #: action bounds, broadcast to ``[action_size]``; the policy's actions are clipped to them (``Box`` envs)
    action_low: float
    action_high: float

    @property
    def action_space(self) -> Box | Discrete:
        """The action space (static). Default: ``Box(action_low, action_high, action_size)``."""
        return Box(self.action_low, self.action_high, self.action_size)

    # ---- identity: static configuration has value semantics ----------------------------------------------
    #: names of the attributes that define this env's static configuration
    static_fields: tuple[str, ...] = ()

    def static_config(self) -> tuple:
        """The static options that define this env (equal envs share compiled programs and caches)."""
        return tuple(getattr(self, name) for name in self.static_fields)

    def __repr__(self):
        args = ", ".join(f"{name}={getattr(self, name)!r}" for name in self.static_fields)
        return f"{type(self).__name__}({args})"

    def __eq__(self, other):
        return type(self) is type(other) and self.static_config() == other.static_config()

    def __hash__(self):
        return hash((type(self).__name__, self.static_config()))

    # ---- params ------------------------------------------------------------------------------------------
    @abc.abstractmethod
    def default_params(self) -> Any:
        """The target task's ``EnvParams`` (full barrier, α = 1)."""

    def make_params(self, **overrides) -> Any:
        """``default_params()`` with validated overrides; raises ``ValueError`` naming a bad name or value."""
        params = self.default_params()
        valid = set(params.__dataclass_fields__)
        unknown = sorted(set(overrides) - valid)
        if unknown:
            raise ValueError(
                f"{type(self).__name__}: unknown parameter(s) {unknown}; valid names are {sorted(valid)}"
            )
        converted = {name: self._convert_param(name, value) for name, value in overrides.items()}
        return params.replace(**converted)

    def _convert_param(self, name: str, value) -> jax.Array:
        """Convert and validate one override; envs extend this for names with special values. A host value must
        be numeric (``TypeError`` for a string or an object) and finite; traced values pass unchecked."""
        default = getattr(self.default_params(), name)
        host = self._host(name, value)
        if host is not None and default.dtype == jnp.bool_ and not np.all(np.isin(host, (0, 1))):
            raise ValueError(f"{type(self).__name__}: parameter {name!r} is boolean (a barrier-set mask: 0/1 or "
                             f"False/True per cell), got {value!r}; a partial penalty is barrier_alpha")
        if host is not None and jnp.issubdtype(default.dtype, jnp.integer) and np.any(host != np.round(host)):
            raise ValueError(f"{type(self).__name__}: parameter {name!r} is an integer, got {value!r}")
        if host is not None and name == "barrier_alpha":
            validate.in_range(f"{type(self).__name__}: parameter 'barrier_alpha'", host, 0.0,
                              hint=" (0: the relaxed task; a negative weight rewards the barrier)")
        arr = jnp.asarray(value, dtype=default.dtype)
        if arr.shape != default.shape:
            raise ValueError(
                f"{type(self).__name__}: parameter {name!r} must have shape {default.shape}, got {arr.shape}"
            )
        return arr

    def _host(self, name: str, value) -> np.ndarray | None:
        """An override as a checked host array (numeric, every float finite), or None when it is traced."""
        if validate.traced(value):
            return None
        return validate.array(f"{type(self).__name__}: parameter {name!r}", value)

    # ---- dynamics ----------------------------------------------------------------------------------------
    @abc.abstractmethod
    def reset(self, key: jax.Array, params: Any) -> State:
        """Start an episode."""

    @abc.abstractmethod
    def step(self, state: State, action: jax.Array, params: Any) -> State:
        """Advance one step. ``action: f[action_size]``, already clipped or not (envs clip what they need)."""

    def carry_over(self, previous: Any, fresh: Any) -> Any:
        """Auto-reset hook: what of the finished episode's ``env_state`` survives into the new one.

        Default: nothing (``fresh``). The navigation envs use it to emulate the reference's PID controller
        that persists across episodes (``persist_pid=True``)."""
        del previous
        return fresh

    def check_action(self, action: jax.Array) -> None:
        """Raise at trace time if the action has the wrong shape (shapes are static even under jit)."""
        shape = self.action_space.shape
        if jnp.shape(action) != shape:
            raise ValueError(
                f"{type(self).__name__}.step: action must have shape {shape}, got {jnp.shape(action)}")


class BarrierOracles(abc.ABC):
    """The barrier half of the contract: where the barriers are in a feature space, which cells a trajectory
    visits, which side of each barrier it passed (the oracles Algorithm 2, the class gates and the metrics use)."""

    #: number of barrier cells (length of ``EnvParams.barrier_mask``)
    n_cells: int
    #: number of separate barriers (length of ``StepMetrics.homotopy_class``)
    n_barriers: int
    #: homotopy-class code -> name (what "left" means in this env)
    class_names: dict = CLASS_NAMES
    #: dimension of :meth:`feature`
    feature_size: int = 3

    def barrier(self, params: Any) -> BarrierParams:
        """The shared barrier view of ``params`` (``barrier_alpha``, ``barrier_mask`` and the env's scale field,
        ``barrier_scale`` or ``barrier_size``)."""
        scale = getattr(params, "barrier_scale", None)
        if scale is None:
            scale = getattr(params, "barrier_size")
        return BarrierParams(alpha=params.barrier_alpha, mask=params.barrier_mask, scale=scale)

    def feature(self, state: State) -> jax.Array:
        """``f[feature_size]``: the point of the barrier feature space this state occupies (recorded in a
        :class:`Trajectory`). Default: :meth:`pose`."""
        return self.pose(state)

    def pose(self, state: State) -> jax.Array:
        """``f[3]`` (x, y, heading) of a planar agent (the navigation envs); others define :meth:`feature`."""
        raise NotImplementedError(f"{type(self).__name__} defines feature(), not pose()")

    def barrier_hits(self, feature: jax.Array, params: Any) -> jax.Array:
        """``bool[n_cells]``: which cells (geometry from ``params``, α and mask ignored) contain ``feature``.
        Envs whose collision is per feature define this and inherit :meth:`trajectory_collides`."""
        raise NotImplementedError(f"{type(self).__name__} does not describe its barrier cells per feature")

    def trajectory_collides(self, traj: Trajectory, params: Any, mask: jax.Array | None = None) -> jax.Array:
        """``bool[]``: does any valid feature of ``traj`` lie in a cell of ``mask`` (default
        ``params.barrier_mask``)? Geometry (sizes) comes from ``params``; α is ignored. Derived from
        :meth:`barrier_hits`; envs with a different collision rule (a swept segment) override it."""
        mask = self.barrier(params).mask if mask is None else mask
        hits = jax.vmap(lambda f: self.barrier_hits(f, params))(traj.feature)  # [T, N_CELLS]
        return jnp.any(hits & mask[None, :] & traj.valid[:, None])

    def cell_centers(self, params: Any) -> jax.Array:
        """``f[n_cells, D]``: a representative point of each barrier cell in its feature space (for halving)."""
        raise NotImplementedError(f"{type(self).__name__} does not describe its cell geometry")

    def cell_neighbors(self) -> np.ndarray:
        """``bool[n_cells, n_cells]`` (static): which cells are connected (for inflating a barrier set)."""
        raise NotImplementedError(f"{type(self).__name__} does not describe its cell connectivity")

    @abc.abstractmethod
    def homotopy_class(self, traj: Trajectory, params: Any, mask: jax.Array | None = None) -> jax.Array:
        """``i32[n_barriers]``: which side of each barrier (restricted to the cells of ``mask``, default all
        cells) ``traj`` passed, as the codes ``NOT_REACHED``/``LEFT``/``RIGHT``/``THROUGH``."""


class Environment(MDP, BarrierOracles):
    """An eieo-jax environment: an :class:`MDP` whose params carry barriers, with the :class:`BarrierOracles`. What
    every env subclasses (the module docstring has the contract)."""


class NamedTargetEnv(Environment):
    """An env whose ``homotopy`` is a ±1 target given by name (:attr:`homotopy_targets`) and whose ``barrier_scale``
    must be positive (the relaxed task is the mask off): the physics and arm envs."""

    #: names of the ±1 ``homotopy`` targets (``make_params(homotopy="Up")``)
    homotopy_targets: dict = {}

    def _convert_param(self, name, value):
        if name == "homotopy":
            value = signed_target(value, self.homotopy_targets)
        host = self._host(name, value) if name == "barrier_scale" else None
        if host is not None and not np.all(host > 0):
            raise ValueError(f"barrier_scale must be > 0, got {value!r}; the relaxed task is barrier_mask all False")
        return super()._convert_param(name, value)


class Wrapper:
    """An env around an env (Brax's ``Wrapper``): every attribute not defined here is the wrapped env's, so a
    wrapper overrides only what it changes. Registered as a virtual :class:`Environment` (``isinstance`` holds)
    without inheriting its defaults, which would shadow the wrapped env's own methods."""

    def __init__(self, env: Environment):
        self.env = env

    def __getattr__(self, name):
        if name == "env":  # not set yet (e.g. during unpickling)
            raise AttributeError(name)
        return getattr(self.env, name)

    def __repr__(self):
        return f"{type(self).__name__}(env={self.env!r})"

    def __eq__(self, other):
        return type(self) is type(other) and self.env == other.env

    def __hash__(self):
        return hash((type(self).__name__, self.env))


Environment.register(Wrapper)


class AutoReset(Wrapper):
    """Wraps an env so that a finished episode restarts inside ``step``.

    The returned ``State`` keeps the finished step's ``reward``, ``terminated``, ``truncated``, ``metrics``
    and ``final_obs``; ``obs`` and ``env_state`` are those of the new episode (passed through
    ``env.carry_over``). Everything else is the wrapped env's.

    Cost: the reset runs under ``lax.cond(done, …)``, so an unbatched step pays it only when the episode ended.
    Under ``vmap`` XLA evaluates both branches and selects, so envs keep ``reset`` cheap (the MJX envs reset
    without a physics call: :mod:`envs.mjx_base`)."""

    def step(self, state, action, params):
        stepped = self.env.step(state, action, params)
        key, reset_key = jax.random.split(stepped.key)

        def restart(_):
            fresh = self.env.reset(reset_key, params)
            return fresh.obs, self.env.carry_over(stepped.env_state, fresh.env_state)

        obs, env_state = jax.lax.cond(stepped.done, restart, lambda _: (stepped.obs, stepped.env_state), None)
        return stepped.replace(obs=obs, env_state=env_state, key=key)


# ---- rollout helpers ---------------------------------------------------------------------------------------

Policy = Callable[[jax.Array, jax.Array], jax.Array]  # (obs f[OBS], key) -> action f[ACT]


@struct.dataclass
class EpisodeSummary:
    """Reduced result of one episode (see :func:`run_episode`).

    ret: f[]                 undiscounted return.
    length: i32[]            number of steps taken.
    collided: bool[]         any step collided with an active barrier cell.
    n_collisions: i32[]      number of colliding steps.
    homotopy_class: i32[NB]  class at the end of the episode, per barrier.
    terminated: bool[]       ended by the MDP (not by the time limit).
    """

    ret: jax.Array
    length: jax.Array
    collided: jax.Array
    n_collisions: jax.Array
    homotopy_class: jax.Array
    terminated: jax.Array


def batched_like(tree: Any, like: jax.Array) -> Any:
    """``tree`` unchanged; under ``vmap`` with ``like`` batched, every leaf of ``tree`` comes out batched (an
    unbatched leaf is broadcast over the batch).

    For the initial carry of a ``lax.scan`` whose unbatched leaves (zeros, counters, flags) become batched in its
    body: ``vmap`` finds the carry's batching by a fixpoint that traces the body's batching again each time it
    grows, and nested scans multiply those passes (a ``while_loop`` makes one more pass unless every carry is
    batched). Starting the carry batched makes one pass enough. Values are unchanged (a broadcast), so results
    are too.

    Every level of ``vmap`` counts: the rule's output goes through ``batched_like`` again, so a ``vmap`` applied
    later to a staged program (a scan body, batched when the enclosing ``vmap`` meets the scan) batches it too."""
    leaves, treedef = jax.tree.flatten(tree)

    @jax.custom_batching.custom_vmap
    def ident(like, *leaves):
        return leaves

    @ident.def_vmap
    def _batched(axis_size, in_batched, like, *leaves):
        out = tuple(x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))
                    for x, b in zip(leaves, in_batched[1:]))
        return ident(like, *out), (True,) * len(out)

    return jax.tree.unflatten(treedef, ident(like, *leaves))


def _first_summary(state: State) -> EpisodeSummary:
    """The accumulator of an episode that starts at ``state`` (no step yet)."""
    zero_i = jnp.zeros((), jnp.int32)
    return EpisodeSummary(ret=jnp.zeros((), state.reward.dtype), length=zero_i, collided=jnp.zeros((), bool),
                          n_collisions=zero_i, homotopy_class=state.metrics.homotopy_class,
                          terminated=jnp.zeros((), bool))


def _accumulate(acc: EpisodeSummary, nxt: State) -> EpisodeSummary:
    """``acc`` after one more step of its episode (to ``nxt``)."""
    return EpisodeSummary(ret=acc.ret + nxt.reward, length=acc.length + 1, collided=acc.collided | nxt.metrics.collided,
                          n_collisions=acc.n_collisions + nxt.metrics.collided.astype(jnp.int32),
                          homotopy_class=nxt.metrics.homotopy_class, terminated=nxt.terminated)


def run_episode(
    env: Environment, policy: Policy, key: jax.Array, params: Any, record: bool = False
) -> tuple[EpisodeSummary, Trajectory | None]:
    """Run one episode of at most ``env.max_steps`` steps (``env`` must not auto-reset).

    ``record`` (static) also returns the :class:`Trajectory` of features (``f[max_steps, F]``): a ``lax.scan``
    over every step, those after the end computed but masked out so the shapes are static. Without ``record`` the
    episode is a ``lax.while_loop`` that stops when it ends (under ``vmap``: when every episode of the batch has
    ended) — the same result, at the cost of the longest episode instead of ``max_steps`` (a lander evaluation
    that crashes or lands after 100–400 of its 1000 steps)."""
    reset_key, policy_key = jax.random.split(key)
    state = env.reset(reset_key, params)
    zero_i = jnp.zeros((), jnp.int32)
    init = (state, _first_summary(state), jnp.zeros((), bool))

    def body(carry, step_key):
        state, acc, finished = carry
        action = policy(state.obs, step_key)
        nxt = env.step(state, action, params)
        live = jnp.logical_not(finished)
        acc = EpisodeSummary(
            ret=acc.ret + jnp.where(live, nxt.reward, 0.0),
            length=acc.length + live.astype(jnp.int32),
            collided=acc.collided | (live & nxt.metrics.collided),
            n_collisions=acc.n_collisions + (live & nxt.metrics.collided).astype(jnp.int32),
            homotopy_class=jnp.where(live, nxt.metrics.homotopy_class, acc.homotopy_class),
            terminated=jnp.where(live, nxt.terminated, acc.terminated),
        )
        feature = env.feature(nxt)
        state = jax.tree.map(lambda new, old: jnp.where(finished, old, new), nxt, state)
        return (state, acc, finished | nxt.done), (feature, live)

    keys = jax.random.split(policy_key, env.max_steps)
    if not record:
        def cond(loop):
            t, (_, _, finished) = loop
            return (t < env.max_steps) & ~finished

        def step(loop):
            t, carry = loop
            return t + 1, body(carry, keys[t])[0]

        _, (_, summary, _) = jax.lax.while_loop(cond, step, (zero_i, init))
        return summary, None
    (_, summary, _), (features, valid) = jax.lax.scan(body, init, keys)
    return summary, Trajectory(feature=features, valid=valid)


@struct.dataclass
class _Queue:
    """The carry of :func:`run_episodes`: each of the ``W`` workers' env state, episode so far (``acc``), step in
    its episode ``t: i32[W]`` and lane ``lane: i32[W]`` (``L``: idle); the next lane to start ``next_lane: i32[]``;
    the summaries of the ended episodes ``out`` (``[L]``)."""

    state: State
    acc: EpisodeSummary
    t: jax.Array
    lane: jax.Array
    next_lane: jax.Array
    out: EpisodeSummary


def run_episodes(env: Environment, policy_of: Callable[[Any], Policy], policy_params: Any, keys: jax.Array,
                 params: Any, workers: int) -> EpisodeSummary:
    """``L`` episodes, each as :func:`run_episode` would run it (lane ``i``: ``run_episode(env,
    policy_of(policy_params[i]), keys[i], params[i])``), stepped by ``W = min(workers, L)`` workers from a queue:
    a worker whose episode ends writes its summary and resets into the next episode not yet started, in the same
    step. Every leaf of ``policy_params``, ``params`` and ``keys`` has a leading axis ``L``; returns
    ``EpisodeSummary`` with a leading ``[L]``. ``workers`` is static.

    The cost is about ``Σ lengths / W`` steps of ``W`` envs instead of ``max length`` steps of ``L`` envs (a
    batched :func:`run_episode`: every lane steps until the batch's longest episode ends). The lander's
    evaluations mostly crash or land in 100–400 steps while a few hover for all 1 000: at 64 runs, queued over 16
    workers per device, a whole training run took 13–19 % less wall time. Each step also resets every worker
    (selected where one ends), so it suits envs whose ``reset`` is cheap (no physics call: every env of
    :mod:`envs`). Results equal :func:`run_episode`'s episode by episode up to float rounding (XLA's code for
    ``W`` lanes may round differently in the last bit than for ``L``; a chaotic episode can then end elsewhere)."""
    n = keys.shape[0]
    w = min(int(workers), n)
    reset_keys, policy_keys = jax.vmap(jax.random.split, out_axes=1)(keys)
    step_keys = jax.vmap(lambda k: jax.random.split(k, env.max_steps))(policy_keys)  # [L, T] as run_episode's
    take = lambda tree, i: jax.tree.map(lambda x: x[jnp.minimum(i, n - 1)], tree)  # noqa: E731 - idle: any lane
    reset, policy = jax.vmap(env.reset), jax.vmap(lambda p, obs, k: policy_of(p)(obs, k))
    first = jnp.arange(w, dtype=jnp.int32)
    state = reset(reset_keys[first], take(params, first))
    acc = jax.vmap(_first_summary)(state)
    out = jax.tree.map(lambda x: jnp.zeros((n,) + x.shape[1:], x.dtype), acc)

    def step(q: _Queue) -> _Queue:
        action = policy(take(policy_params, q.lane), q.state.obs, step_keys[jnp.minimum(q.lane, n - 1), q.t])
        nxt = jax.vmap(env.step)(q.state, action, take(params, q.lane))
        acc = jax.vmap(_accumulate)(q.acc, nxt)
        ended = (q.lane < n) & (nxt.done | (q.t + 1 >= env.max_steps))
        out = jax.tree.map(lambda o, a: o.at[jnp.where(ended, q.lane, n)].set(a, mode="drop"), q.out, acc)
        lane = jnp.where(ended, q.next_lane + jnp.cumsum(ended) - 1, q.lane).astype(jnp.int32)
        lane = jnp.where(ended & (lane >= n), n, lane)  # nothing left to start: idle
        fresh = reset(reset_keys[jnp.minimum(lane, n - 1)], take(params, lane))
        pick = lambda new, old: jax.tree.map(  # noqa: E731
            lambda a, b: jnp.where(ended.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, old)
        return _Queue(state=pick(fresh, nxt), acc=pick(jax.vmap(_first_summary)(fresh), acc),
                      t=jnp.where(ended, 0, q.t + 1), lane=lane,
                      next_lane=q.next_lane + jnp.sum(ended, dtype=jnp.int32), out=out)

    start = _Queue(state=state, acc=acc, t=jnp.zeros((w,), jnp.int32), lane=first, next_lane=jnp.int32(w), out=out)
    return jax.lax.while_loop(lambda q: jnp.any(q.lane < n), step, start).out


def batch_reset(env: Environment, keys: jax.Array, params: Any) -> State:
    """``reset`` vmapped over ``keys: [B]`` and over ``params`` when its leaves have a leading ``B`` axis
    (pass ``params`` unbatched to share it)."""
    return jax.vmap(env.reset, in_axes=(0, _axes_of(params, keys.shape[0])))(keys, params)


def rollout(
    env: Environment, policy: Policy, state: State, params: Any, key: jax.Array, n_steps: int
) -> tuple[State, State]:
    """Step a batch of auto-resetting envs ``n_steps`` times (``n_steps`` static) under a shared policy.

    ``state``: a batched ``State`` (leading axis ``B``); ``params``: shared or batched ``EnvParams``;
    ``policy(obs f[B, OBS], key) -> action [B, ...]``. Returns ``(final_state, per-step states)`` with the
    per-step states stacked ``[n_steps, B, ...]``. Wrap ``env`` in :class:`AutoReset` for continuing rollouts."""
    batch = state.obs.shape[0]
    step = jax.vmap(env.step, in_axes=(0, 0, _axes_of(params, batch)))

    def body(state, step_key):
        nxt = step(state, policy(state.obs, step_key), params)
        return nxt, nxt

    return jax.lax.scan(body, state, jax.random.split(key, n_steps))


def _axes_of(params: Any, batch: int):
    """``0`` for params batched along a leading axis of size ``batch`` (every leaf), else ``None``."""
    leaves = jax.tree.leaves(params)
    batched = leaves and all(jnp.ndim(x) > 0 and jnp.shape(x)[0] == batch for x in leaves)
    # A scalar leaf can never be batched, so "every leaf has a leading B axis" decides unambiguously for
    # params that contain at least one scalar field (all our EnvParams do).
    return 0 if batched else None
