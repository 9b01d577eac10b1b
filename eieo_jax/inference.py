"""A trained policy you can run: Brax's ``make_inference_fn``, episodes and their scores over many resets.

    policy = eieo_jax.make_inference_fn(trainer)          # trainer: make_train(env, config) or make_ppo(...)
    act = policy(params, deterministic=True)              # act(obs f[OBS], key) -> action, as the env takes it
    score = eieo_jax.evaluate(trainer, params, task, jax.random.key(0), episodes=32, target_class="left")
    score.ret, score.class_fraction                       # mean return; fraction of the episodes in the class

An evaluation's class is a *fraction* over its episodes: with random resets one episode's class says little (the
success rule of :class:`~eieo_jax.loop.Run` reads the same fraction against its ``class_quorum``). Every episode is
:func:`envs.run_episode`'s, so these numbers are those of the trainer's own evaluations at ``eval_episodes``.

:func:`saturation` measures how a continuous policy sits against its action box (the source check of the sweep:
a policy whose actions are pinned at a bound, its centre far past it, gives fine-tuning next to no gradient back
inside the box).

Static vs traced: the trainer, ``episodes`` and ``deterministic`` are static (they change the program); params, env
params, key and class codes are traced, so every function here works under ``jit`` and ``vmap`` (over candidates'
params, say). Arguments are checked on the host where given as host values.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from eieo_jax import distributions, validate
from eieo_jax.ppo import class_fraction
from envs.core import EpisodeSummary, Trajectory, run_episode

#: the saturation warning's limit: some action dimension pinned at a bound on more than this fraction of steps
PINNED_LIMIT = 0.5
#: a step is *stuck* when the policy's centre lies more than this many σ past the box's edge: fewer than 2.3 % of
#: its samples then fall inside the box. A pinned step need not be stuck: where the task's optimum is a full-lock
#: action a policy sits at the bound by design and stays steerable while its centre is within ~2 σ of it.
STUCK_SIGMA = 2.0

Policy = Callable[[jax.Array, jax.Array], jax.Array]


def make_inference_fn(trainer) -> Callable[..., Policy]:
    """Brax's convention: ``make_policy(params, deterministic=True) -> act(obs, key) -> action``. Deterministic:
    the mode (a Gaussian's clipped mean, a categorical's argmax), what evaluations run; else a sample of the
    policy (no dropout), clipped to the box. Unlike Brax's, ``act`` returns the action alone (no extras dict), as
    :func:`envs.run_episode` takes it. ``obs``: f[OBS] or f[..., OBS]."""
    _check_trainer(trainer)

    def make_policy(params: Any, deterministic: bool = True) -> Policy:
        validate.boolean("deterministic", deterministic)
        return trainer.deterministic_policy(params) if deterministic else trainer.stochastic_policy(params)

    return make_policy


@struct.dataclass
class Rollout:
    """``episodes`` episodes of one policy: ``summary`` (:class:`~envs.core.EpisodeSummary`, leading ``[E]``) and,
    when recorded, ``trajectory`` (:class:`~envs.core.Trajectory`, ``feature`` f[E, T, F], ``valid`` bool[E, T])."""

    summary: EpisodeSummary
    trajectory: Trajectory | None = None


def rollout(trainer, params: Any, env_params: Any, key: jax.Array, episodes: int = 32, deterministic: bool = True,
            record: bool = False) -> Rollout:
    """``episodes`` episodes of ``params`` on ``env_params`` (:func:`envs.run_episode`, one key each, split from
    ``key``), vmapped. ``record`` also returns the features of every step (a scan over ``max_steps``)."""
    _check_trainer(trainer)
    episodes = validate.integer("episodes", episodes, lo=1)
    validate.boolean("deterministic", deterministic)
    validate.boolean("record", record)
    return _rollout(trainer, params, env_params, key, episodes, deterministic, record)


@functools.partial(jax.jit, static_argnums=(0, 4, 5, 6))
def _rollout(trainer, params, env_params, key, episodes: int, deterministic: bool, record: bool) -> Rollout:
    policy = make_inference_fn(trainer)(params, deterministic)
    summary, traj = jax.vmap(lambda k: run_episode(trainer.env, policy, k, env_params, record=record))(
        jax.random.split(key, episodes))
    return Rollout(summary=summary, trajectory=traj)


@struct.dataclass
class PolicyScore:
    """A policy scored over ``E`` episodes (:func:`evaluate`); a leading axis per vmapped policy.

    ret: f[] mean return; ret_std: f[] its standard deviation over the episodes. class_fraction: f[] the fraction
    of episodes in the wanted class (every barrier where it is not ``NOT_REACHED``; 1 with no class wanted).
    collided: f[] the fraction that touched an active barrier cell. clean_fraction: f[] the fraction in the class
    without touching one. length: f[] mean episode length. episodes: the :class:`~envs.core.EpisodeSummary` of each
    (leading ``[E]``: returns, classes i32[E, NB], ...)."""

    ret: jax.Array
    ret_std: jax.Array
    class_fraction: jax.Array
    collided: jax.Array
    clean_fraction: jax.Array
    length: jax.Array
    episodes: EpisodeSummary


def evaluate(trainer, params: Any, env_params: Any, key: jax.Array, episodes: int = 32, target_class=None,
             deterministic: bool = True) -> PolicyScore:
    """Score ``params`` over ``episodes`` episodes of :func:`rollout`: mean return and the fraction of episodes in
    ``target_class`` (a code ``envs.LEFT``, a name of ``env.class_names`` such as ``"left"``, one per barrier, or
    None: no class wanted)."""
    _check_trainer(trainer)
    wanted = validate.class_codes("target_class", target_class, trainer.env)
    out = rollout(trainer, params, env_params, key, episodes, deterministic)
    return score(out.summary, wanted)


def score(summary: EpisodeSummary, wanted: jax.Array) -> PolicyScore:
    """The :class:`PolicyScore` of episodes ``summary`` (leading ``[E]``) against class codes ``wanted``
    (i32[NB]; 0 per barrier: no requirement). Pure."""
    ret = summary.ret.astype(jnp.float32)
    classes = summary.homotopy_class.reshape(ret.shape[0], -1)
    hit = jnp.all((wanted == 0) | (classes == wanted), axis=-1)
    return PolicyScore(ret=jnp.mean(ret), ret_std=jnp.std(ret), class_fraction=class_fraction(classes, wanted),
                       collided=jnp.mean(summary.collided.astype(jnp.float32)),
                       clean_fraction=jnp.mean((hit & ~summary.collided).astype(jnp.float32)),
                       length=jnp.mean(summary.length.astype(jnp.float32)), episodes=summary)


@struct.dataclass
class ActionSaturation:
    """How a continuous policy's deterministic actions sit against the box, per action dimension (f[A]), over the
    live steps of its episodes (:func:`saturation`).

    pinned: the fraction of steps whose action is at a bound (a Gaussian's mean outside the box, a tanh policy's
    latent mean past ``atanh(0.98)``: :meth:`eieo_jax.distributions.Gaussian.saturation` and its siblings).
    stuck: the fraction of steps whose centre lies more than :data:`STUCK_SIGMA` σ past the box's edge.
    excess_sigma: the mean over steps of how many σ the centre lies past the edge (negative: inside)."""

    pinned: jax.Array
    stuck: jax.Array
    excess_sigma: jax.Array


def saturation(trainer, params: Any, env_params: Any, key: jax.Array, episodes: int = 1) -> ActionSaturation | None:
    """:class:`ActionSaturation` of the deterministic policy over ``episodes`` episodes (the keys, resets and
    actions of :func:`rollout`'s); None for a discrete action space (nothing to saturate)."""
    _check_trainer(trainer)
    episodes = validate.integer("episodes", episodes, lo=1)
    if not distributions.is_continuous(trainer.distribution):  # static: the action space's kind
        return None
    return _saturation(trainer, params, env_params, key, episodes)


def saturation_steps(trainer, params: Any, env_params: Any, key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One deterministic episode from ``key`` (:func:`envs.run_episode`'s reset and step keys), step by step with the
    network's outputs: per step and action dimension whether the action is pinned at a bound and how many σ the
    policy's centre lies past the box's edge (0 once the episode has ended), and whether the step is live.
    Returns ``(pinned: bool[T, A], excess: f[T, A], live: bool[T])`` (traceable; a continuous policy)."""
    env, dist, net = trainer.env, trainer.distribution, trainer.network
    policy = trainer.deterministic_policy(params)

    def body(carry, step_key):
        state, finished = carry
        out = net.apply(params, state.obs, step_key, train=False)
        sat = dist.saturation(out.pi, out.log_std)
        nxt = env.step(state, policy(state.obs, step_key), env_params)
        live = ~finished
        state = jax.tree.map(lambda new, old: jnp.where(finished, old, new), nxt, state)
        return (state, finished | nxt.done), (sat.pinned & live, jnp.where(live, sat.excess, 0.0), live)

    reset_key, policy_key = jax.random.split(key)
    state = env.reset(reset_key, env_params)
    _, steps = jax.lax.scan(body, (state, jnp.zeros((), bool)), jax.random.split(policy_key, env.max_steps))
    return steps


def reduce_saturation(pinned: jax.Array, excess: jax.Array, live: jax.Array) -> ActionSaturation:
    """:class:`ActionSaturation` from :func:`saturation_steps`' outputs (any leading axes before ``[T, A]``)."""
    lead = tuple(range(live.ndim))
    n = jnp.maximum(jnp.sum(live), 1)
    stuck = live[..., None] & (excess > STUCK_SIGMA)
    return ActionSaturation(pinned=jnp.sum(pinned, lead) / n, stuck=jnp.sum(stuck, lead) / n,
                            excess_sigma=jnp.sum(excess, lead) / n)


@functools.partial(jax.jit, static_argnums=(0, 4))
def _saturation(trainer, params, env_params, key, episodes: int) -> ActionSaturation:
    steps = jax.vmap(lambda k: saturation_steps(trainer, params, env_params, k))(jax.random.split(key, episodes))
    return reduce_saturation(*steps)  # [E, T, A], [E, T, A], [E, T]


def saturation_warning(sat: ActionSaturation | None, limit: float = PINNED_LIMIT) -> str | None:
    """A warning line when some action dimension is pinned on more than ``limit`` of its steps (None otherwise,
    and for a discrete policy). Host values."""
    if sat is None:
        return None
    pinned, stuck, excess = (jax.device_get(x).tolist() for x in (sat.pinned, sat.stuck, sat.excess_sigma))
    bad = [(i, p) for i, p in enumerate(pinned) if p > limit]
    if not bad:
        return None
    dims = ", ".join(f"dim {i}: {p:.0%} of steps, {excess[i]:+.1f} σ on average, {stuck[i]:.0%} more than "
                     f"{STUCK_SIGMA:g} σ past" for i, p in bad)
    return (f"WARNING saturated policy: action pinned at its bound on more than {limit:.0%} of steps ({dims}); "
            f"where its centre is far past the bound fine-tuning gets no gradient toward the inside of the box")


def _check_trainer(trainer) -> None:
    if not all(hasattr(trainer, a) for a in ("env", "deterministic_policy", "stochastic_policy", "network")):
        raise TypeError(f"trainer must be eieo_jax.make_train(env, config) or eieo_jax.make_ppo(env, config), got "
                        f"{type(trainer).__name__}")
