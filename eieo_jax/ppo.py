"""PPO on one task, as pure functions of a static env and config (DESIGN §4): collect, optimise, evaluate.

    ppo = make_ppo(env, PPOConfig(...))                   # static: shapes, code, architecture
    state = ppo.init_state(key, env_key, params, env_params, hp)
    state, eval_key, terms = ppo.train_period(state, env_params, hp, anchor)   # eval_every updates
    summary = ppo.evaluate(state.params, env_params, eval_key)

Nothing here knows about curricula: :mod:`eieo_jax.loop` runs these functions in a loop that evaluates, applies
the stage rule and switches tasks (``make_train``, the entry point of a sweep).

Static vs traced
----------------
:class:`PPOConfig` (static, hashable) holds only what changes shapes or code: number of envs, rollout length,
minibatches, epochs, network architecture, total budget, number of curriculum stages ``K``, eval episodes.
:class:`Hyperparams` (traced, every leaf an array) holds what a sweep varies per run: learning rate, PPO
coefficients, loss-term coefficients; the env's ``EnvParams`` and the L²-SP anchor are traced arguments too.

Semantics (SPEC §1.1, the reference's stable-baselines PPO2): rollouts of ``n_steps`` per env, GAE, ``n_epochs``
passes over ``n_minibatches`` shuffled minibatches, per-minibatch advantage normalisation, clipped surrogate and
clipped value loss, global grad-norm clipping then Adam (eps 1e-5), unclipped sampled actions stored and
clipped actions sent to the env, episode ends (time limits included) treated as terminal unless
``bootstrap_truncation``. The policy distribution follows the env's action space (categorical for ``Discrete``;
for ``Box`` the static ``PPOConfig.policy``: the clipped-action likelihood by default, the reference's unbounded
Gaussian as an option; :mod:`eieo_jax.distributions`). Evaluations are deterministic (clipped mean / argmax)
unless ``eval_stochastic``. ``PPOState.steps`` counts exactly the env steps consumed by training; evaluation steps
are not counted. A non-finite loss or gradient marks the run failed and it stops learning.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from eieo_jax import distributions, losses, networks, shuffle, validate
from eieo_jax.batching import batched_like, fold_lanes
from eieo_jax.networks import Network, NetworkConfig, make_network
from envs.core import AutoReset, Environment, EpisodeSummary, State, run_episode, run_episodes

# ---- configuration ------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Static PPO configuration (changes shapes or code). Defaults are the reference's (SPEC §1.1).

    n_envs: parallel training envs per run (1 in the reference).
    n_steps: rollout length per env per update (128).
    n_minibatches, n_epochs: minibatches per epoch (4) and epochs per update (4).
    total_steps: env-step budget per run; ``n_updates = total_steps // (n_envs·n_steps)``; at most
        :data:`eieo_jax.validate.MAX_STEPS` (the step counters are int32).
    network: the architecture (:class:`~eieo_jax.networks.NetworkConfig`).
    n_stages: length ``K`` of the curriculum table in :class:`~eieo_jax.loop.Run` (1 = plain training on one task).
    eval_episodes: deterministic evaluation episodes per evaluation (1 for deterministic envs).
    eval_every: updates between evaluations (1 = after every update, the reference). The budget is rounded down
        to whole evaluation periods; records and the stage rule see one entry per evaluation.
    bootstrap_truncation: bootstrap V(final obs) at time-limit ends (the reference does not).
    bss_k: number of smallest singular values BSS penalises (1).
    with_bss: compute the BSS term at all (False drops the eigendecompositions from a program in which no run uses BSS).
    adam_eps: Adam epsilon (1e-5).
    normalize_obs: running observation normaliser (:mod:`eieo_jax.networks`; off in the reference's PPO2 runs).
        A trainer-level option, not a method's architecture: every method of a program shares it. Its one place
        (``NetworkConfig`` has none; :func:`make_ppo` passes it to :func:`~eieo_jax.networks.make_network`).
    policy: the distribution of a ``Box`` action space (:data:`eieo_jax.distributions.BOX_POLICIES`): ``"capg"``
        (default, the clipped-action likelihood), ``"tanh"`` (a tanh-squashed Gaussian), ``"bounded"`` (bounded
        mean, clipped sample) or ``"gaussian"`` (the reference's unbounded Gaussian; ``--protocol reference``).
        Ignored for a ``Discrete`` space.
    init_std: the Gaussian's initial σ: ``"box"`` (default) — 1 in the policy's own units (the reference's σ = 1
        for ``"gaussian"``; half the box for the normalised policies) — or ``"reference"``: σ = 1 in the env's
        units for every policy, the reference's exploration (25 half-widths on Navigation 1, whose steering bound
        is 0.04: nearly every sample at a bound) — or a positive number: σ in the policy's own units (so
        ``"box"`` is 1.0; rl-baselines3-zoo's PPO on the Bullet Ant starts at ``log_std_init = -2``, σ ≈ 0.135).
    lr_decay: decay the learning rate linearly to 0 over the run (update ``u`` of ``n_updates`` trains at
        ``learning_rate · (1 − u / n_updates)``; the Feeding reference's ``--use-linear-lr-decay``, SPEC §7.2,
        a2c_ppo_acktr's ``update_linear_schedule``). Off by default (a constant rate).
    normalize_reward: divide the rewards the critic and the advantages see by the running standard deviation of
        each env's discounted return and clip them to ±10 (baselines' ``VecNormalize(ret=True)``, which the
        Feeding reference wraps around its envs: γ the run's, ε 1e-8, the statistics starting at count 1e-4).
        Evaluations and thresholds read the env's own rewards. Off by default.
    eval_stochastic: evaluate with sampled actions (the policy's own noise, clipped to the box) instead of the
        deterministic mode: the Ant reference's 100 sampled episodes (SPEC §6.2). Off by default (the reference's
        deterministic ``predict`` elsewhere).
    eval_group: evaluation episodes stepped together on a device (0, the default: all of them). Under ``vmap`` an
        evaluation episode (a ``while_loop``) steps until the longest episode of its batch ends, every lane
        computing until then; with ``eval_group = W`` the device's episodes (runs × tasks × ``eval_episodes``) are
        queued over ``W`` workers (:func:`envs.core.run_episodes`, folded across the vmaps by
        :func:`~eieo_jax.batching.fold_lanes`), each starting the next episode when its own ends. The same
        episodes up to float rounding, at a lower cost where lengths vary (the lander's hovering episodes run
        their 1 000 steps while most end in 100–400).
    """

    n_envs: int = 1
    n_steps: int = 128
    n_minibatches: int = 4
    n_epochs: int = 4
    total_steps: int = 256_000
    network: NetworkConfig = NetworkConfig()
    n_stages: int = 1
    eval_episodes: int = 1
    eval_every: int = 1
    bootstrap_truncation: bool = False
    bss_k: int = 1
    with_bss: bool = True
    adam_eps: float = 1e-5
    normalize_obs: bool = False
    policy: str = distributions.DEFAULT_BOX_POLICY
    init_std: str | float = "box"
    lr_decay: bool = False
    normalize_reward: bool = False
    eval_stochastic: bool = False
    eval_group: int = 0

    def __post_init__(self):
        for name in ("bootstrap_truncation", "with_bss", "normalize_obs", "lr_decay", "normalize_reward",
                     "eval_stochastic"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"PPOConfig.{name} must be True or False, got {getattr(self, name)!r}")
        if isinstance(self.init_std, str):
            if self.init_std not in ("box", "reference"):
                raise ValueError(f"PPOConfig.init_std must be 'box', 'reference' or a positive σ, got "
                                 f"{self.init_std!r}")
        else:
            validate.number("PPOConfig.init_std", self.init_std, 0.0, lo_open=True)
        if self.policy not in distributions.BOX_POLICIES:
            raise ValueError(f"PPOConfig.policy must be one of {sorted(distributions.BOX_POLICIES)}, got "
                             f"{self.policy!r}")
        if not isinstance(self.network, NetworkConfig):
            raise TypeError(f"PPOConfig.network must be an eieo_jax.NetworkConfig, got {self.network!r}")
        validate.number("PPOConfig.adam_eps", self.adam_eps, 0.0, lo_open=True)
        counts = ("n_envs", "n_steps", "n_minibatches", "n_epochs", "n_stages", "eval_episodes", "eval_every", "bss_k")
        for name in counts + ("total_steps", "eval_group"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"PPOConfig.{name} must be an integer, got {value!r}")
        validate.steps("PPOConfig.total_steps", self.total_steps)
        for name in counts:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"PPOConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if int(self.eval_group) < 0:
            raise ValueError(f"PPOConfig.eval_group must be >= 0 (0: every episode in one batch), got "
                             f"{self.eval_group!r}")
        if self.batch_size % self.n_minibatches:
            raise ValueError(
                f"PPOConfig: n_envs·n_steps = {self.batch_size} is not divisible by n_minibatches = "
                f"{self.n_minibatches}")
        if self.total_steps < self.batch_size * self.eval_every:
            raise ValueError(f"PPOConfig.total_steps = {self.total_steps} is less than one evaluation period "
                             f"(eval_every·n_envs·n_steps = {self.eval_every}·{self.batch_size})")
        if self.bss_k > self.minibatch_size:
            raise ValueError(f"PPOConfig.bss_k = {self.bss_k} exceeds the minibatch size {self.minibatch_size}")

    @property
    def batch_size(self) -> int:
        return self.n_envs * self.n_steps

    @property
    def minibatch_size(self) -> int:
        return self.batch_size // self.n_minibatches

    @property
    def n_updates(self) -> int:
        """Updates in the budget, rounded down to whole evaluation periods."""
        return self.n_evals * self.eval_every

    @property
    def n_evals(self) -> int:
        """Evaluations after the initial one (records: ``n_evals + 1``)."""
        return self.total_steps // self.batch_size // self.eval_every


@struct.dataclass
class Hyperparams:
    """Traced per-run scalars (reference defaults). The loss is

    ``policy − ent_coef·H + vf_coef·value + l2sp_alpha·Σ mean((θ−θ⁰)²) + l2sp_beta·Σ mean(θ²) + bss_eta·Σ σ_min²``.

    reward_scale multiplies the rewards the critic and the advantages see (not the returns that evaluations and
    thresholds read); 1 is the reference. The value clip (``vf_clip``) and the gradient-norm clip act in these
    scaled units.
    """

    learning_rate: jax.Array
    gamma: jax.Array
    gae_lambda: jax.Array
    clip_eps: jax.Array
    vf_clip: jax.Array
    vf_coef: jax.Array
    ent_coef: jax.Array
    max_grad_norm: jax.Array
    l2sp_alpha: jax.Array
    l2sp_beta: jax.Array
    bss_eta: jax.Array
    reward_scale: jax.Array

    @classmethod
    def make(cls, **overrides) -> "Hyperparams":
        """Reference defaults with overrides; unknown names raise ``ValueError``, a host value outside
        :data:`HP_RANGES` (finite and ``>= 0`` for the others) ``ValueError``, a non-number ``TypeError``. A value
        may be an array (one per run, for ``vmap``); traced values pass unchecked."""
        defaults = dict(learning_rate=1e-3, gamma=0.99, gae_lambda=0.95, clip_eps=0.2, vf_clip=0.2, vf_coef=0.5,
                        ent_coef=0.01, max_grad_norm=0.5, l2sp_alpha=0.0, l2sp_beta=0.0, bss_eta=0.0,
                        reward_scale=1.0)
        unknown = sorted(set(overrides) - set(defaults))
        if unknown:
            raise ValueError(f"unknown hyperparameter(s) {unknown}; valid names are {sorted(defaults)}")
        for name, value in overrides.items():
            if not validate.traced(value):
                lo, hi, lo_open = HP_RANGES.get(name, (0.0, validate.INF, False))
                validate.in_range(f"hyperparameter {name}", validate.array(f"hyperparameter {name}", value), lo, hi,
                                  lo_open=lo_open)
        defaults.update(overrides)
        return cls(**{k: jnp.asarray(v, jnp.float32) for k, v in defaults.items()})


#: (low, high, low excluded) of each hyperparameter; the rest must be finite and >= 0. The sweep's ``--hp`` ranges,
#: except that a learning rate of 0 is allowed here (a frozen policy, for tests and probes)
HP_RANGES = {"learning_rate": (0.0, 1.0, False), "gamma": (0.0, 1.0, True), "gae_lambda": (0.0, 1.0, False),
             "clip_eps": (0.0, validate.INF, True), "max_grad_norm": (0.0, validate.INF, True),
             "reward_scale": (0.0, validate.INF, True)}



# ---- state ----------------------------------------------------------------------------------------------------


@struct.dataclass
class PPOState:
    """What PPO carries from one update to the next (one run).

    params, opt_state: network parameters and Adam state. env: batched training ``State`` ``[n_envs]``. key:
    PRNG key. steps: i32[] env steps consumed by training. failed: bool[] a non-finite loss or gradient was met
    (updates stop). reward_norm: the running reward normaliser (``PPOConfig.normalize_reward``).
    """

    params: Any
    opt_state: Any
    env: State
    key: jax.Array
    steps: jax.Array
    failed: jax.Array
    reward_norm: networks.RewardNorm


@struct.dataclass
class Transition:
    """Rollout storage, ``[T, n_envs, ...]`` (``action``: f[..., A] for a Gaussian, i32 for a categorical)."""

    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array
    done: jax.Array
    truncated: jax.Array
    final_obs: jax.Array


# ---- PPO ------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Trainer:
    """``make_ppo``'s result: PPO's pure functions closed over a static env and config."""

    env: Environment
    config: PPOConfig
    network: Network

    @property
    def distribution(self) -> distributions.Distribution:
        return self.network.distribution

    def init_state(self, key: jax.Array, env_key: jax.Array, params: Any, env_params: Any,
                   hp: Hyperparams) -> PPOState:
        """The state before any training: ``params`` with a fresh optimiser, training envs reset with ``env_key``
        on ``env_params``, ``key`` the state's own."""
        return PPOState(params=params, opt_state=self.optimizer(hp).init(params),
                        env=self.reset_envs(env_key, env_params), key=key, steps=jnp.zeros((), jnp.int32),
                        failed=jnp.zeros((), bool), reward_norm=networks.RewardNorm.fresh(self.config.n_envs))

    def train_period(self, state: PPOState, env_params: Any, hp: Hyperparams,
                     anchor_params: Any) -> tuple[PPOState, jax.Array, losses.LossTerms]:
        """``eval_every`` updates on ``env_params``: the state, the key of the evaluation that follows, the mean
        loss terms."""
        state, (terms, eval_keys) = jax.lax.scan(lambda s, _: self.train_step(s, env_params, hp, anchor_params),
                                                 state, None, length=self.config.eval_every)
        return state, eval_keys[-1], jax.tree.map(jnp.mean, terms)

    def train_step(self, state: PPOState, env_params: Any, hp: Hyperparams,
                   anchor_params: Any) -> tuple[PPOState, tuple[losses.LossTerms, jax.Array]]:
        """One update — collect, advantages, optimise. Returns the state, the loss terms and the key of the
        evaluation that follows (when it does)."""
        cfg = self.config
        key, rollout_key, sgd_key, eval_key = jax.random.split(state.key, 4)
        env_state, traj = self.collect(state.params, state.env, env_params, rollout_key)
        params = self.network.observe(state.params, traj.obs)
        batch, reward_norm = self._batch(params, env_state, traj, state.reward_norm, hp)
        progress = (state.steps // cfg.batch_size).astype(jnp.float32) / cfg.n_updates  # this update's u / n_updates
        new_params, opt_state, terms, bad = self.optimise(params, state.opt_state, batch, hp, anchor_params, sgd_key,
                                                          progress)
        failed = state.failed | bad
        keep_old = lambda new, old: jnp.where(failed, old, new)  # noqa: E731  a failed run stops learning
        state = state.replace(
            params=jax.tree.map(keep_old, new_params, params),
            opt_state=jax.tree.map(keep_old, opt_state, state.opt_state),
            env=env_state,
            key=key,
            steps=state.steps + cfg.batch_size,
            failed=failed,
            reward_norm=reward_norm,
        )
        return state, (terms, eval_key)

    def _batch(self, params, env_state: State, traj: Transition, reward_norm: networks.RewardNorm,
               hp: Hyperparams) -> tuple[losses.PPOBatch, networks.RewardNorm]:
        """GAE advantages and returns of a rollout, flattened to ``[batch_size, ...]``."""
        cfg = self.config
        last_value = self.network.apply(params, env_state.obs).value  # [n_envs]
        next_values = jnp.concatenate([traj.value[1:], last_value[None]])
        dones = traj.done.astype(next_values.dtype)
        next_values = next_values * (1.0 - dones)
        if cfg.bootstrap_truncation:  # static
            final_value = self.network.apply(params, traj.final_obs).value
            next_values = next_values + traj.truncated * final_value
        reward = traj.reward
        if cfg.normalize_reward:  # static
            reward, reward_norm = networks.normalize_rewards(reward_norm, reward, traj.done, hp.gamma)
        adv, ret = losses.gae(reward * hp.reward_scale, traj.value, next_values, dones, hp.gamma, hp.gae_lambda)
        flat = losses.PPOBatch(
            obs=traj.obs, action=traj.action, log_prob=traj.log_prob, value=traj.value, advantage=adv, ret=ret)
        return jax.tree.map(lambda x: x.reshape((cfg.batch_size,) + x.shape[2:]), flat), reward_norm

    def optimizer(self, hp: Hyperparams, progress: jax.Array | None = None) -> optax.GradientTransformation:
        """Global-norm clipping, Adam, then ``−lr`` (all traced), ``−lr·(1 − progress)`` with ``lr_decay``
        (``progress`` f[]: the update's index over ``n_updates``; None where only ``init`` is wanted)."""
        clip = optax.GradientTransformation(
            lambda params: optax.EmptyState(),
            lambda g, s, p=None: (jax.tree.map(
                lambda x: x * jnp.minimum(1.0, hp.max_grad_norm / (optax.tree.norm(g) + 1e-12)), g), s),
        )
        return optax.chain(clip, optax.scale_by_adam(eps=self.config.adam_eps),
                           optax.scale_by_learning_rate(self._learning_rate(hp, progress)))

    def _learning_rate(self, hp: Hyperparams, progress: jax.Array | None) -> jax.Array:
        if self.config.lr_decay and progress is not None:  # static
            return hp.learning_rate * (1.0 - progress)
        return hp.learning_rate

    def reset_envs(self, key: jax.Array, env_params: Any) -> State:
        """``n_envs`` training envs reset on ``env_params``."""
        keys = jax.random.split(key, self.config.n_envs)
        return jax.vmap(self.env.reset, in_axes=(0, None))(keys, env_params)

    def collect(self, params, env_state: State, env_params, key) -> tuple[State, Transition]:
        """``n_steps`` steps of every training env (auto-reset), sampled actions stored as sampled."""
        env = AutoReset(self.env)
        step = jax.vmap(env.step, in_axes=(0, 0, None))
        dist = self.distribution

        def body(env_state, step_key):
            net_key, noise_key = jax.random.split(step_key)
            out = self.network.apply(params, env_state.obs, net_key, train=True)
            action = dist.sample(noise_key, out.pi, out.log_std)  # stored as sampled (a Gaussian's unclipped)
            log_prob = dist.log_prob(out.pi, out.log_std, action)
            nxt = step(env_state, self._to_env(dist.to_env(action), env_state.obs.dtype), env_params)
            return nxt, Transition(obs=env_state.obs, action=action, log_prob=log_prob, value=out.value,
                                   reward=nxt.reward.astype(jnp.float32), done=nxt.done,
                                   truncated=nxt.truncated.astype(jnp.float32), final_obs=nxt.final_obs)

        return jax.lax.scan(body, env_state, jax.random.split(key, self.config.n_steps))

    def _loss(self, params, batch: losses.PPOBatch, hp: Hyperparams, key) -> tuple[jax.Array, losses.LossTerms]:
        out = self.network.apply(params, batch.obs, key, train=True)
        dist = self.distribution
        policy, value, approx_kl, clip_frac = losses.ppo_terms(
            dist.log_prob(out.pi, out.log_std, batch.action), out.value, batch, hp.clip_eps, hp.vf_clip)
        entropy = jnp.mean(dist.entropy(out.pi, out.log_std))
        bss = (losses.bss_penalty(out.features, hp.bss_eta, self.config.bss_k)
               if self.config.with_bss else jnp.zeros((), jnp.float32))
        # L²-SP is not differentiated here: optimise adds its closed-form gradient (losses.l2sp_grad)
        total = policy - hp.ent_coef * entropy + hp.vf_coef * value + bss
        return total, losses.LossTerms(total=total, policy=policy, value=value, entropy=entropy,
                                       l2sp=jnp.zeros((), jnp.float32), bss=bss, approx_kl=approx_kl,
                                       clip_frac=clip_frac)

    def optimise(self, params, opt_state, batch: losses.PPOBatch, hp: Hyperparams, anchor_params: Any, key,
                 progress: jax.Array | None = None):
        """``n_epochs`` × ``n_minibatches`` Adam steps. Returns (params, opt_state, mean terms, non-finite?).

        Each step's gradient is the PPO loss's plus L²-SP's in closed form (:func:`losses.l2sp_grad`, at the
        step's own parameters, pulled towards ``anchor_params``). The reported ``l2sp`` term (and its share of
        ``total``) is the penalty at the parameters the update started from, evaluated once, not the mean over the
        minibatches' parameters."""
        cfg = self.config
        optimizer = self.optimizer(hp, progress)
        grad_fn = jax.grad(self._loss, has_aux=True)

        def minibatch_step(carry, xs):
            params, opt_state, bad = carry
            mb, mb_key = xs
            grads, terms = grad_fn(params, mb, hp, mb_key)
            grads = jax.tree.map(jnp.add, grads, losses.l2sp_grad(params, anchor_params, hp.l2sp_alpha, hp.l2sp_beta))
            updates, opt_state = optimizer.update(grads, opt_state, params)
            # A non-finite loss or gradient marks the update bad. Nothing is undone here: the caller keeps the
            # pre-update params and optimiser state of a bad update and marks the run failed, so the later
            # minibatches' work (on non-finite params) is discarded. (Finite gradients give finite Adam steps: a
            # finite global norm bounds every squared entry.)
            bad = bad | ~(jnp.isfinite(terms.total) & jnp.isfinite(optax.tree.norm(grads)))
            return (optax.apply_updates(params, updates), opt_state, bad), terms

        def epoch(carry, epoch_key):
            perm_key, mb_key = jax.random.split(epoch_key)
            perm = shuffle.permutation(perm_key, cfg.batch_size)  # = jax.random.permutation, faster on CPU
            shuffled = jax.tree.map(
                lambda x: x[perm].reshape((cfg.n_minibatches, cfg.minibatch_size) + x.shape[1:]), batch)
            return jax.lax.scan(minibatch_step, carry, (shuffled, jax.random.split(mb_key, cfg.n_minibatches)))

        l2sp = losses.l2sp_penalty(params, anchor_params, hp.l2sp_alpha, hp.l2sp_beta)
        (params, opt_state, bad), terms = jax.lax.scan(
            epoch, (params, opt_state, batched_like(jnp.zeros((), bool), key)),
            jax.random.split(key, cfg.n_epochs))
        terms = jax.tree.map(jnp.mean, terms)
        return params, opt_state, terms.replace(l2sp=l2sp, total=terms.total + l2sp), bad

    def deterministic_policy(self, params):
        """``policy(obs, key) -> mode``: the reference's deterministic ``predict`` (evaluation mode): the clipped
        mean of a Gaussian, the argmax of a categorical."""

        def policy(obs, key):
            pi = self.network.apply(params, obs, key, train=False).pi
            return self._to_env(self.distribution.mode(pi), obs.dtype)

        return policy

    def stochastic_policy(self, params):
        """``policy(obs, key) -> sample``: an action drawn from the policy (evaluation mode: no dropout), as the
        env receives it."""

        def policy(obs, key):
            out = self.network.apply(params, obs, key, train=False)
            action = self.distribution.sample(key, out.pi, out.log_std)
            return self._to_env(self.distribution.to_env(action), obs.dtype)

        return policy

    def evaluation_policy(self, params):
        """What evaluations run: :meth:`stochastic_policy` with ``PPOConfig.eval_stochastic``, else
        :meth:`deterministic_policy`."""
        return self.stochastic_policy(params) if self.config.eval_stochastic else self.deterministic_policy(params)

    def _to_env(self, action: jax.Array, obs_dtype) -> jax.Array:
        """Continuous actions in the env's float dtype; discrete ones stay integers."""
        return action.astype(obs_dtype) if distributions.is_continuous(self.distribution) else action

    def evaluate(self, params, env_params, key) -> Evaluation:
        """Deterministic evaluation (``clip(mean)``; sampled actions with ``eval_stochastic``), ``eval_episodes``
        vmapped episodes, reduced to means (returns, lengths, collision counts), any (collided, terminated), the
        last episode's class and every episode's class (:class:`Evaluation`)."""
        keys = jax.random.split(key, self.config.eval_episodes)
        if self.config.eval_group:  # the device's episodes queued over eval_group workers
            queue = lambda p, e, k: run_episodes(self.env, self.evaluation_policy, p, k, e,  # noqa: E731
                                                 self.config.eval_group)
            summaries = jax.vmap(lambda k: fold_lanes(queue, params, env_params, k))(keys)
        else:
            policy = self.evaluation_policy(params)
            summaries = jax.vmap(lambda k: run_episode(self.env, policy, k, env_params)[0])(keys)
        return Evaluation(
            ret=jnp.mean(summaries.ret.astype(jnp.float32)),
            length=jnp.mean(summaries.length.astype(jnp.float32)),
            collided=jnp.any(summaries.collided),
            n_collisions=jnp.mean(summaries.n_collisions.astype(jnp.float32)),
            homotopy_class=summaries.homotopy_class[-1],
            terminated=jnp.any(summaries.terminated),
            classes=summaries.homotopy_class,
        )


@struct.dataclass
class Evaluation(EpisodeSummary):
    """One evaluation (:meth:`Trainer.evaluate`): the :class:`~envs.core.EpisodeSummary` fields reduced over its
    ``E`` episodes (means for returns, lengths and collision counts; any for ``collided`` and ``terminated``;
    ``homotopy_class`` is the last episode's, kept for the records) and every episode's class.

    classes: i32[E, N_BARRIERS] — the class of each episode, from which the success rule and the stage gates take
    a *fraction* (:func:`class_fraction`): with random resets one episode's class says little.
    """

    classes: jax.Array


#: the default quorum of the class rules: more than half of an evaluation's episodes (for up to 512 episodes,
#: ``fraction ≥ MAJORITY`` is ``fraction > 1/2``); with one episode (or identical deterministic ones) it is the
#: earlier rule, that episode's class
MAJORITY = 0.5 + 1.0 / 1024


def class_fraction(classes: jax.Array, wanted: jax.Array) -> jax.Array:
    """f[]: the fraction of episodes whose class matches ``wanted`` on every barrier where ``wanted`` is not 0
    (``NOT_REACHED`` = no requirement). classes: i32[E, NB]; wanted: i32[NB]."""
    hit = jnp.all((wanted == 0) | (classes == wanted), axis=-1)
    return jnp.mean(hit.astype(jnp.float32))


def left_fraction(classes: jax.Array, source: jax.Array) -> jax.Array:
    """f[]: the fraction of episodes whose class differs from ``source`` on at least one barrier (1 where
    ``source`` is all 0: no requirement). classes: i32[E, NB]; source: i32[NB]."""
    left = jnp.any(classes != source, axis=-1) | jnp.all(source == 0)
    return jnp.mean(left.astype(jnp.float32))


def no_losses() -> losses.LossTerms:
    """The loss terms recorded with the evaluation before any training (all zero)."""
    zero = jnp.zeros((), jnp.float32)
    return losses.LossTerms(*(zero,) * len(dataclasses.fields(losses.LossTerms)))


def make_ppo(env: Environment, config: PPOConfig = PPOConfig()) -> Trainer:
    """Bind a static env and config: the network follows the env's action space and ``config.policy``."""
    if not isinstance(env, Environment):
        raise TypeError(f"make_ppo expects an envs.core.Environment, got {type(env).__name__}")
    if not isinstance(config, PPOConfig):
        raise TypeError(f"the config must be an eieo_jax.PPOConfig, got {config!r}")
    dist = distributions.for_space(env.action_space, config.policy)
    init_log_std = 0.0
    if config.init_std == "reference" and distributions.is_continuous(dist):
        init_log_std = -dist.log_unit()  # σ = 1 env unit, in the policy's units
    elif not isinstance(config.init_std, str) and distributions.is_continuous(dist):
        init_log_std = math.log(float(config.init_std))  # σ given in the policy's units
    return Trainer(env=env, config=config, network=make_network(config.network, dist, init_log_std,
                                                                     config.normalize_obs))
