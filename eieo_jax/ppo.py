"""PPO as one pure, vmappable training function (DESIGN §4), with the curriculum stage inside the loop.

    trainer = make_train(env, PPOConfig(...))           # static: shapes, code, architecture
    out = trainer.train(key, run)                       # run: Run, a pytree of traced per-run settings
    outs = jax.jit(jax.vmap(trainer.train))(keys, runs) # a grid of runs, one program

Static vs traced
----------------
:class:`PPOConfig` (static, hashable) holds only what changes shapes or code: number of envs, rollout length,
minibatches, epochs, network architecture, total budget, number of curriculum stages ``K``, eval episodes.
:class:`Run` (traced, every leaf an array) holds what a sweep varies: initial parameters, L²-SP anchor, the
curriculum table (``K`` stages of ``EnvParams`` plus thresholds), the target task and its threshold, and the
:class:`Hyperparams` (learning rate, PPO coefficients, loss-term coefficients). Any mix of runs that share a
``PPOConfig`` compiles once.

Semantics (SPEC §1.1, the reference's stable-baselines PPO2): rollouts of ``n_steps`` per env, GAE, ``n_epochs``
passes over ``n_minibatches`` shuffled minibatches, per-minibatch advantage normalisation, clipped surrogate and
clipped value loss, global grad-norm clipping then Adam (eps 1e-5), unclipped sampled actions stored and
clipped actions sent to the env, episode ends (time limits included) treated as terminal unless
``bootstrap_truncation``. The policy distribution follows the env's action space (categorical for ``Discrete``;
for ``Box`` the static ``PPOConfig.policy``: the clipped-action likelihood by default, the reference's unbounded
Gaussian as an option; :mod:`eieo_jax.distributions`). After every ``eval_every`` updates (static; 1 = every
update, the reference), a deterministic evaluation (clipped mean / argmax) under the target task and, when
``K > 1``, under the current stage; the run's :class:`~eieo_jax.curriculum.StageRule` decides from the
stage evaluation (:func:`~eieo_jax.curriculum.advance`: threshold, plateau or step cap) when the stage ends; the
next stage starts from the stage-best parameters with a fresh optimiser state and freshly reset training envs (as
a new ``learn()`` call did). A collapse (return below the stage best by ``Δ`` for ``N`` evaluations) can roll
the parameters back to the stage best.

Counting (DESIGN §4): ``steps`` counts exactly the env steps consumed by training, from the initial parameters
on, across all stages; evaluation steps are not counted. Per-update records are reduced scalars, so memory is
flat in the budget. With ``eval_every = E`` the updates run as a scan of ``E`` updates inside a scan of
evaluations, so the evaluation costs nothing between them (a ``cond`` would not skip it under ``vmap``), and there
is one record per evaluation.

Cost under ``vmap``: a batched ``cond`` runs both branches, so the rare work of a stage switch (fresh training envs)
goes through :func:`eieo_jax.batching.cond_any`, which the batch runs only when one of its runs switches; a
program with one stage (``n_stages = 1``) traces no switch at all. ``train`` holds one copy of the evaluation.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from eieo_jax import distributions, losses, networks, shuffle
from eieo_jax.batching import batched_like, cond_any
from eieo_jax.curriculum import (END_NONE, Curriculum, StageProgress, StageRule, advance, insert_midpoint)
from eieo_jax.networks import Network, NetworkConfig, make_network
from envs.core import AutoReset, Environment, EpisodeSummary, State, run_episode

# ---- configuration ------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Static PPO configuration (changes shapes or code). Defaults are the reference's (SPEC §1.1).

    n_envs: parallel training envs per run (1 in the reference).
    n_steps: rollout length per env per update (128).
    n_minibatches, n_epochs: minibatches per epoch (4) and epochs per update (4).
    total_steps: env-step budget per run; ``n_updates = total_steps // (n_envs·n_steps)``.
    network: the architecture (:class:`~eieo_jax.networks.NetworkConfig`).
    n_stages: length ``K`` of the curriculum table in :class:`Run` (1 = plain training on one task).
    eval_episodes: deterministic evaluation episodes per evaluation (1 for deterministic envs).
    eval_every: updates between evaluations (1 = after every update, the reference). The budget is rounded down
        to whole evaluation periods; records and the stage rule see one entry per evaluation.
    bootstrap_truncation: bootstrap V(final obs) at time-limit ends (the reference does not).
    bss_k: number of smallest singular values BSS penalises (1).
    with_bss: compute the BSS term at all (False drops the eigendecompositions from a program in which no run uses BSS).
    adam_eps: Adam epsilon (1e-5).
    normalize_obs: running observation normaliser (:mod:`eieo_jax.networks`; off in the reference's PPO2 runs).
        A trainer-level option, not a method's architecture: every method of a program shares it.
    policy: the distribution of a ``Box`` action space (:data:`eieo_jax.distributions.BOX_POLICIES`): ``"capg"``
        (default, the clipped-action likelihood), ``"tanh"`` (a tanh-squashed Gaussian), ``"bounded"`` (bounded
        mean, clipped sample) or ``"gaussian"`` (the reference's unbounded Gaussian; ``--protocol reference``).
        Ignored for a ``Discrete`` space.
    init_std: the Gaussian's initial σ: ``"box"`` (default) — 1 in the policy's own units (the reference's σ = 1
        for ``"gaussian"``; half the box for the normalised policies) — or ``"reference"``: σ = 1 in the env's
        units for every policy, the reference's exploration (25 half-widths on Navigation 1, whose steering bound
        is 0.04: nearly every sample at a bound).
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
    init_std: str = dataclasses.field(default="box", repr=False)
    lr_decay: bool = dataclasses.field(default=False, repr=False)
    normalize_reward: bool = dataclasses.field(default=False, repr=False)
    eval_stochastic: bool = dataclasses.field(default=False, repr=False)

    def __repr__(self) -> str:
        """The dataclass repr (run ids and caches are keyed by it), with the fields added later (``repr=False``:
        ``init_std``, ``lr_decay``, ``normalize_reward``, ``eval_stochastic``) only when they are not their
        defaults, so the ids of every run made before they existed stay valid."""
        shown = [f for f in dataclasses.fields(self) if f.repr or getattr(self, f.name) != f.default]
        text = ", ".join(f"{f.name}={getattr(self, f.name)!r}" for f in shown)
        return f"{type(self).__qualname__}({text})"

    def __post_init__(self):
        for name in ("bootstrap_truncation", "with_bss", "normalize_obs", "lr_decay", "normalize_reward",
                     "eval_stochastic"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"PPOConfig.{name} must be True or False, got {getattr(self, name)!r}")
        if self.init_std not in ("box", "reference"):
            raise ValueError(f"PPOConfig.init_std must be 'box' or 'reference', got {self.init_std!r}")
        if self.policy not in distributions.BOX_POLICIES:
            raise ValueError(f"PPOConfig.policy must be one of {sorted(distributions.BOX_POLICIES)}, got "
                             f"{self.policy!r}")
        counts = ("n_envs", "n_steps", "n_minibatches", "n_epochs", "n_stages", "eval_episodes", "eval_every", "bss_k")
        for name in counts + ("total_steps",):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"PPOConfig.{name} must be an integer, got {value!r}")
        for name in counts:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"PPOConfig.{name} must be >= 1, got {getattr(self, name)!r}")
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
        """Reference defaults with overrides; unknown names raise ``ValueError``."""
        defaults = dict(learning_rate=1e-3, gamma=0.99, gae_lambda=0.95, clip_eps=0.2, vf_clip=0.2, vf_coef=0.5,
                        ent_coef=0.01, max_grad_norm=0.5, l2sp_alpha=0.0, l2sp_beta=0.0, bss_eta=0.0,
                        reward_scale=1.0)
        unknown = sorted(set(overrides) - set(defaults))
        if unknown:
            raise ValueError(f"unknown hyperparameter(s) {unknown}; valid names are {sorted(defaults)}")
        defaults.update(overrides)
        return cls(**{k: jnp.asarray(v, jnp.float32) for k, v in defaults.items()})


@struct.dataclass
class Run:
    """Traced per-run settings (vmap over a batch of these).

    init_params: network params to start from (source policy or fresh).
    anchor_params: θ⁰ of L²-SP (the source; same structure as ``init_params``).
    curriculum: the training tasks (:class:`Curriculum`).
    target: ``EnvParams`` of the target task, evaluated after every update.
    target_threshold: f[] — the first update whose target return reaches it (and whose trajectory is in
        ``target_class``) is recorded in ``solved_at``.
    target_class: i32[N_BARRIERS] — homotopy class (``envs.core`` codes) the target evaluation must be in to
        count as solved; 0 (``NOT_REACHED``) per barrier = no requirement (the reference's return-only rule).
    source_class: i32[N_BARRIERS] — a curriculum stage is converged only when its evaluation is *not* in this
        class (differs on at least one barrier: the policy has left the source class); all 0 = no requirement.
    hp: :class:`Hyperparams`.
    stage_budget: i32[] — automatic reward-weight refinement (``--curriculum auto-reward``): when a stage
        ``k ≥ 1`` has trained this many env steps without converging and the table has a free row, a stage at the
        midpoint weight is inserted before it (:func:`insert_midpoint`) and training moves to it. 0 = off.
    max_stages: i32[] — stages the table may grow to by insertion (also capped by the program's ``K`` rows), so a
        run's refinement does not depend on which other runs share its program.
    rule: :class:`~eieo_jax.curriculum.StageRule` — when a stage ends, rollback, where the next stage starts.
    """

    init_params: Any
    anchor_params: Any
    curriculum: Curriculum
    target: Any
    target_threshold: jax.Array
    target_class: jax.Array
    source_class: jax.Array
    hp: Hyperparams
    stage_budget: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros((), jnp.int32))
    max_stages: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(1 << 30, jnp.int32))
    rule: StageRule = dataclasses.field(default_factory=StageRule.online)


# ---- state and outputs ----------------------------------------------------------------------------------------


@struct.dataclass
class TrainState:
    """The carry of the update loop (one run).

    params, opt_state: network parameters and Adam state. env: batched training ``State`` ``[n_envs]``.
    key: PRNG key. stage: i32[] current curriculum stage. steps: i32[] env steps consumed. failed: bool[] a
    non-finite loss or gradient was met (updates stop). best_params, best_return: the best target evaluation so
    far and its params. solved_at: i32[] env steps at the first target evaluation ≥ threshold (−1: not yet).
    progress: :class:`~eieo_jax.curriculum.StageProgress` of the current stage; stage_best_params: the params of
    its best evaluation (where the next stage starts, and where a rollback returns to).
    stage_end_params: params with a leading ``[K]`` axis: row k holds the policy stage k handed over (the
    initial params until then), e.g. the relaxed policy in row 0 — for trajectory plots.
    stage_end_step: i32[K] env steps at which stage k ended (−1: not ended); stage_end_reason: i32[K] why
    (``END_*`` of :mod:`eieo_jax.curriculum`). curriculum: the run's stage table as trained (``run.curriculum``
    plus any stage inserted by automatic refinement). inserted: i32[] stages inserted. rollbacks: i32[].
    """

    params: Any
    opt_state: Any
    env: State
    key: jax.Array
    stage: jax.Array
    steps: jax.Array
    failed: jax.Array
    best_params: Any
    best_return: jax.Array
    solved_at: jax.Array
    progress: StageProgress
    stage_best_params: Any
    stage_end_params: Any
    stage_end_step: jax.Array
    stage_end_reason: jax.Array
    curriculum: Curriculum
    inserted: jax.Array
    rollbacks: jax.Array
    reward_norm: networks.RewardNorm


@struct.dataclass
class UpdateRecord:
    """Reduced metrics of one update (entry 0: the evaluation before any training).

    steps: env steps consumed after the update. stage: the stage trained on. stage_return: deterministic return
    under that stage (equals ``target.ret`` when ``K = 1``). stage_class: i32[N_BARRIERS] its class.
    advanced: the run moved to the next stage after this update; end_reason: why (``END_*``; 0 = it did not).
    rolled_back: the params were restored to the stage best. inserted: a midpoint stage was inserted after this
    update (automatic refinement). target: :class:`~envs.core.EpisodeSummary` of the target-task evaluation
    (mean over episodes for floats, any/last for flags). losses: :class:`~eieo_jax.losses.LossTerms`.
    failed: the run has failed.
    """

    steps: jax.Array
    stage: jax.Array
    stage_return: jax.Array
    stage_class: jax.Array
    advanced: jax.Array
    end_reason: jax.Array
    rolled_back: jax.Array
    inserted: jax.Array
    target: EpisodeSummary
    losses: losses.LossTerms
    failed: jax.Array


@struct.dataclass
class TrainOutput:
    """history: ``UpdateRecord`` with a leading ``[n_evals + 1]`` axis; final: the last ``TrainState``."""

    history: UpdateRecord
    final: TrainState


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


# ---- the trainer ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Trainer:
    """``make_train``'s result: pure functions closed over a static env and config.

    ``train(key, run)`` runs the whole budget; ``init`` and ``updates`` split it into chunks (for progress
    reporting from the host) without changing the result: ``train == updates(init(...), n_updates)``.
    """

    env: Environment
    config: PPOConfig
    network: Network

    @property
    def distribution(self) -> distributions.Distribution:
        return self.network.distribution

    # -- public API --
    def init(self, key: jax.Array, run: Run) -> tuple[TrainState, UpdateRecord]:
        """Initial state and the record of the evaluation before any training (``steps = 0``)."""
        state, eval_key = self._fresh_state(key, run)
        return self._evaluate_and_advance(state, run, eval_key, _no_losses(), may_advance=False)

    def _fresh_state(self, key: jax.Array, run: Run) -> tuple[TrainState, jax.Array]:
        """The state before the first evaluation, and that evaluation's key."""
        key, env_key, eval_key = jax.random.split(key, 3)
        k = self.config.n_stages
        state = TrainState(
            params=run.init_params,
            opt_state=self._optimizer(run.hp).init(run.init_params),
            env=self._reset_envs(env_key, run.curriculum.row(0)),
            key=key,
            stage=jnp.zeros((), jnp.int32),
            steps=jnp.zeros((), jnp.int32),
            failed=jnp.zeros((), bool),
            best_params=run.init_params,
            best_return=jnp.asarray(-jnp.inf, jnp.float32),
            solved_at=jnp.asarray(-1, jnp.int32),
            progress=StageProgress.fresh(jnp.zeros((), jnp.int32)),
            stage_best_params=run.init_params,
            stage_end_params=jax.tree.map(lambda x: jnp.broadcast_to(x, (k,) + x.shape), run.init_params),
            stage_end_step=jnp.full((k,), -1, jnp.int32),
            stage_end_reason=jnp.zeros((k,), jnp.int32),
            curriculum=run.curriculum,
            inserted=jnp.zeros((), jnp.int32),
            rollbacks=jnp.zeros((), jnp.int32),
            reward_norm=networks.RewardNorm.fresh(self.config.n_envs),
        )
        return batched_like(state, key), eval_key

    def updates(self, state: TrainState, run: Run, n: int) -> tuple[TrainState, UpdateRecord]:
        """``n`` (static, a multiple of ``eval_every``) PPO updates; one record per evaluation, ``[n // E]``."""
        e = self.config.eval_every
        if n % e:
            raise ValueError(f"updates: n = {n} is not a multiple of eval_every = {e}")
        return jax.lax.scan(lambda s, _: self.period(s, run), state, None, length=n // e)

    def period(self, state: TrainState, run: Run) -> tuple[TrainState, UpdateRecord]:
        """``eval_every`` training updates, then one evaluation and the stage rule (loss terms: their mean)."""
        state, eval_key, terms = self._train_period(state, run)
        return self._evaluate_and_advance(state, run, eval_key, terms, may_advance=True)

    def _train_period(self, state: TrainState, run: Run) -> tuple[TrainState, jax.Array, losses.LossTerms]:
        """``eval_every`` training updates: the state, the key of the evaluation that follows, the mean loss terms."""
        state, (terms, eval_keys) = jax.lax.scan(lambda s, _: self._train_step(s, run), state, None,
                                                 length=self.config.eval_every)
        return state, eval_keys[-1], jax.tree.map(jnp.mean, terms)

    def train(self, key: jax.Array, run: Run) -> TrainOutput:
        """The whole budget: ``init`` then ``updates(…, n_updates)``, with the same keys and results, written as
        one scan over the ``n_evals + 1`` evaluations so that the program holds one copy of the evaluation and
        the stage rule (half the episode code to compile). Each step evaluates, applies the stage rule (not at
        the first evaluation), then trains one period; the last period's training is skipped by a ``cond`` on
        the scan index, which is the same for every run, so under ``vmap`` it stays a branch."""
        cfg = self.config
        state, eval_key = self._fresh_state(key, run)

        def step(carry, i):
            state, eval_key, terms = carry
            state, record = self._evaluate_and_advance(state, run, eval_key, terms, may_advance=i > 0)
            carry = jax.lax.cond(i < cfg.n_evals, lambda s: self._train_period(s, run),
                                 lambda s: (s, eval_key, terms), state)
            return carry, record

        (state, _, _), history = jax.lax.scan(step, (state, eval_key, batched_like(_no_losses(), key)),
                                               jnp.arange(cfg.n_evals + 1))
        return TrainOutput(history=history, final=state)

    def update(self, state: TrainState, run: Run) -> tuple[TrainState, UpdateRecord]:
        """One PPO update, then an evaluation and the stage rule (``eval_every = 1``'s period)."""
        state, (terms, eval_key) = self._train_step(state, run)
        return self._evaluate_and_advance(state, run, eval_key, terms, may_advance=True)

    def _train_step(self, state: TrainState, run: Run) -> tuple[TrainState, tuple[losses.LossTerms, jax.Array]]:
        """Collect, advantages, optimise. Returns the state, the loss terms and the key of the evaluation that
        follows (when it does)."""
        cfg, hp = self.config, run.hp
        key, rollout_key, sgd_key, eval_key = jax.random.split(state.key, 4)
        stage_params = state.curriculum.row(state.stage)

        # ---- collect ----
        env_state, traj = self._collect(state.params, state.env, stage_params, rollout_key)
        state = state.replace(params=self.network.observe(state.params, traj.obs))

        # ---- advantages ----
        last_value = self.network.apply(state.params, env_state.obs).value  # [n_envs]
        next_values = jnp.concatenate([traj.value[1:], last_value[None]])
        dones = traj.done.astype(next_values.dtype)
        next_values = next_values * (1.0 - dones)
        if cfg.bootstrap_truncation:
            final_value = self.network.apply(state.params, traj.final_obs).value
            next_values = next_values + traj.truncated * final_value
        reward, reward_norm = traj.reward, state.reward_norm
        if cfg.normalize_reward:  # static
            reward, reward_norm = networks.normalize_rewards(reward_norm, reward, traj.done, hp.gamma)
        adv, ret = losses.gae(reward * hp.reward_scale, traj.value, next_values, dones, hp.gamma, hp.gae_lambda)
        flat = losses.PPOBatch(
            obs=traj.obs, action=traj.action, log_prob=traj.log_prob, value=traj.value, advantage=adv, ret=ret)
        flat = jax.tree.map(lambda x: x.reshape((cfg.batch_size,) + x.shape[2:]), flat)

        # ---- optimise ----
        progress = (state.steps // cfg.batch_size).astype(jnp.float32) / cfg.n_updates  # this update's u / n_updates
        params, opt_state, terms, bad = self._optimise(state.params, state.opt_state, flat, run, sgd_key, progress)
        failed = state.failed | bad
        keep_old = lambda new, old: jnp.where(failed, old, new)  # noqa: E731  a failed run stops learning
        state = state.replace(
            params=jax.tree.map(keep_old, params, state.params),
            opt_state=jax.tree.map(keep_old, opt_state, state.opt_state),
            env=env_state,
            key=key,
            steps=state.steps + cfg.batch_size,
            failed=failed,
            reward_norm=reward_norm,
        )
        return state, (terms, eval_key)

    # -- pieces --
    def _optimizer(self, hp: Hyperparams, progress: jax.Array | None = None) -> optax.GradientTransformation:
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

    def _reset_envs(self, key: jax.Array, env_params: Any) -> State:
        keys = jax.random.split(key, self.config.n_envs)
        return jax.vmap(self.env.reset, in_axes=(0, None))(keys, env_params)

    def _collect(self, params, env_state: State, env_params, key) -> tuple[State, Transition]:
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

    def _loss(self, params, batch: losses.PPOBatch, run: Run, key) -> tuple[jax.Array, losses.LossTerms]:
        hp = run.hp
        out = self.network.apply(params, batch.obs, key, train=True)
        dist = self.distribution
        policy, value, approx_kl, clip_frac = losses.ppo_terms(
            dist.log_prob(out.pi, out.log_std, batch.action), out.value, batch, hp.clip_eps, hp.vf_clip)
        entropy = jnp.mean(dist.entropy(out.pi, out.log_std))
        bss = (losses.bss_penalty(out.features, hp.bss_eta, self.config.bss_k)
               if self.config.with_bss else jnp.zeros((), jnp.float32))
        # L²-SP is not differentiated here: _optimise adds its closed-form gradient (losses.l2sp_grad)
        total = policy - hp.ent_coef * entropy + hp.vf_coef * value + bss
        return total, losses.LossTerms(total=total, policy=policy, value=value, entropy=entropy,
                                       l2sp=jnp.zeros((), jnp.float32), bss=bss, approx_kl=approx_kl,
                                       clip_frac=clip_frac)

    def _optimise(self, params, opt_state, batch: losses.PPOBatch, run: Run, key, progress: jax.Array | None = None):
        """``n_epochs`` × ``n_minibatches`` Adam steps. Returns (params, opt_state, mean terms, non-finite?).

        Each step's gradient is the PPO loss's plus L²-SP's in closed form (:func:`losses.l2sp_grad`, at the
        step's own parameters). The reported ``l2sp`` term (and its share of ``total``) is the penalty at the
        parameters the update started from, evaluated once, not the mean over the minibatches' parameters."""
        cfg, hp = self.config, run.hp
        optimizer = self._optimizer(hp, progress)
        grad_fn = jax.grad(self._loss, has_aux=True)

        def minibatch_step(carry, xs):
            params, opt_state, bad = carry
            mb, mb_key = xs
            grads, terms = grad_fn(params, mb, run, mb_key)
            grads = jax.tree.map(jnp.add, grads,
                                 losses.l2sp_grad(params, run.anchor_params, hp.l2sp_alpha, hp.l2sp_beta))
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

        l2sp = losses.l2sp_penalty(params, run.anchor_params, hp.l2sp_alpha, hp.l2sp_beta)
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

    def evaluate(self, params, env_params, key) -> EpisodeSummary:
        """Deterministic evaluation (``clip(mean)``; sampled actions with ``eval_stochastic``), ``eval_episodes``
        vmapped episodes, reduced to means (returns, lengths, collision counts), any (collided, terminated) and the
        last episode's class."""
        policy = self.evaluation_policy(params)
        keys = jax.random.split(key, self.config.eval_episodes)
        summaries = jax.vmap(lambda k: run_episode(self.env, policy, k, env_params)[0])(keys)
        return EpisodeSummary(
            ret=jnp.mean(summaries.ret.astype(jnp.float32)),
            length=jnp.mean(summaries.length.astype(jnp.float32)),
            collided=jnp.any(summaries.collided),
            n_collisions=jnp.mean(summaries.n_collisions.astype(jnp.float32)),
            homotopy_class=summaries.homotopy_class[-1],
            terminated=jnp.any(summaries.terminated),
        )

    def _evaluate_and_advance(self, state: TrainState, run: Run, key, terms, may_advance: bool):
        """Evaluate on the target (and the current stage), record, then apply the stage rule."""
        keys = jax.random.split(key, 3)  # target, stage, reset
        reset_key = keys[2]
        if self.config.n_stages > 1:  # both tasks in one vmapped episode: one scan of the policy, not two
            tasks = jax.tree.map(lambda a, b: jnp.stack([a, b]), run.target, state.curriculum.row(state.stage))
            both = jax.vmap(self.evaluate, in_axes=(None, 0, 0))(state.params, tasks, keys[:2])
            target, stage_eval = (jax.tree.map(lambda x, i=i: x[i], both) for i in (0, 1))
        else:
            target = stage_eval = self.evaluate(state.params, run.target, keys[0])
        state = self._track_target(state, run, target)
        state, decision = self._stage_rule(state, run, stage_eval, target.ret, reset_key, may_advance)
        record = UpdateRecord(
            steps=state.steps, stage=decision.stage, stage_return=stage_eval.ret,
            stage_class=stage_eval.homotopy_class, advanced=decision.end_reason != END_NONE,
            end_reason=decision.end_reason, rolled_back=decision.rollback, inserted=decision.inserted,
            target=target, losses=terms, failed=state.failed)
        return state, record

    def _track_target(self, state: TrainState, run: Run, target: EpisodeSummary) -> TrainState:
        """Best target evaluation so far, and the first that meets the success rule (``solved_at``)."""
        improved = target.ret > state.best_return
        in_class = jnp.all((run.target_class == 0) | (target.homotopy_class == run.target_class))
        solved = (state.solved_at < 0) & (target.ret >= run.target_threshold) & in_class
        return state.replace(
            best_params=_select(improved, state.params, state.best_params),
            best_return=jnp.maximum(state.best_return, target.ret),
            solved_at=jnp.where(solved, state.steps, state.solved_at))

    def _stage_rule(self, state: TrainState, run: Run, stage_eval: EpisodeSummary, target_ret, key,
                    may_advance: bool):
        """Apply :func:`~eieo_jax.curriculum.advance` to the stage evaluation; on an end (or an inserted stage)
        move on from the stage-best params with a fresh optimiser and fresh envs; on a collapse roll back."""
        cur, k, rule = state.curriculum, state.stage, run.rule
        last = cur.n_stages - 1
        left_source = jnp.all(run.source_class == 0) | jnp.any(stage_eval.homotopy_class != run.source_class)
        step = advance(state.progress, stage_eval.ret, state.steps, cur.thresholds[k], cur.caps[k], rule,
                       may_end=jnp.asarray(may_advance) & (k < last) & ~state.failed, class_ok=left_source,
                       relaxed=k == 0, in_target=jnp.all((run.target_class == 0)
                                                         | (stage_eval.homotopy_class == run.target_class)),
                       target_ret=target_ret)
        ended = step.end_reason != END_NONE
        stage_best = _select(step.improved, state.params, state.stage_best_params)
        optimizer = self._optimizer(run.hp)
        if self.config.n_stages == 1:  # static: no stage can end and none can be inserted, only a rollback acts
            params = _select(step.rollback, stage_best, state.params)
            state = state.replace(
                params=params,
                opt_state=_select(step.rollback, optimizer.init(params), state.opt_state),
                progress=step.progress,
                stage_best_params=stage_best,
                rollbacks=state.rollbacks + step.rollback.astype(jnp.int32),
            )
            return state, _Decision(stage=k, end_reason=step.end_reason, rollback=step.rollback,
                                    inserted=jnp.zeros((), bool))

        # ---- automatic refinement: a stage over its step budget gets an easier stage inserted before it ----
        stuck = (run.stage_budget > 0) & (state.steps - state.progress.start >= run.stage_budget)
        insert = (jnp.asarray(may_advance) & ~ended & ~state.failed & stuck & (k >= 1)
                  & (cur.n_stages < jnp.minimum(run.max_stages, self.config.n_stages)))
        cur = _select(insert, insert_midpoint(cur, k), cur)
        switched = ended | insert
        new_stage = k + ended.astype(jnp.int32)
        handover = _select(rule.from_best, stage_best, state.params)
        params = _select(switched, handover, _select(step.rollback, stage_best, state.params))
        reset_opt = switched | step.rollback
        progress = _select(switched, StageProgress.fresh(state.steps), step.progress)
        # fresh training envs only where a run switches; under vmap the batch resets only when some run does
        env = cond_any(switched, lambda key, row, old: self._reset_envs(key, row), lambda key, row, old: old,
                       key, cur.row(new_stage), state.env)
        state = state.replace(
            params=params,
            opt_state=_select(reset_opt, optimizer.init(params), state.opt_state),
            env=env,
            stage=new_stage,
            progress=progress,
            stage_best_params=_select(switched, params, stage_best),
            stage_end_params=jax.tree.map(lambda rows, p: rows.at[k].set(jnp.where(ended, p, rows[k])),
                                          state.stage_end_params, handover),
            stage_end_step=state.stage_end_step.at[k].set(jnp.where(ended, state.steps, state.stage_end_step[k])),
            stage_end_reason=state.stage_end_reason.at[k].set(
                jnp.where(ended, step.end_reason, state.stage_end_reason[k])),
            curriculum=cur,
            inserted=state.inserted + insert.astype(jnp.int32),
            rollbacks=state.rollbacks + step.rollback.astype(jnp.int32),
        )
        return state, _Decision(stage=k, end_reason=step.end_reason, rollback=step.rollback, inserted=insert)


@struct.dataclass
class _Decision:
    """What the stage rule did after one evaluation (for the record)."""

    stage: jax.Array
    end_reason: jax.Array
    rollback: jax.Array
    inserted: jax.Array


def _no_losses() -> losses.LossTerms:
    """The loss terms recorded with the evaluation before any training (all zero)."""
    zero = jnp.zeros((), jnp.float32)
    return losses.LossTerms(*(zero,) * len(dataclasses.fields(losses.LossTerms)))


def _select(pred: jax.Array, new: Any, old: Any) -> Any:
    """``new`` where ``pred`` else ``old``, leaf by leaf (``pred`` a traced scalar)."""
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), new, old)


def make_train(env: Environment, config: PPOConfig = PPOConfig()) -> Trainer:
    """Bind a static env and config; see :class:`Trainer` for ``train(key, run)``."""
    if not isinstance(env, Environment):
        raise TypeError(f"make_train expects an envs.core.Environment, got {type(env).__name__}")
    dist = distributions.for_space(env.action_space, config.policy)
    net = dataclasses.replace(config.network, normalize_obs=config.network.normalize_obs or config.normalize_obs)
    init_log_std = 0.0
    if config.init_std == "reference" and distributions.is_continuous(dist):
        init_log_std = -dist.log_unit()  # σ = 1 env unit, in the policy's units
    return Trainer(env=env, config=config, network=make_network(net, dist, init_log_std))
