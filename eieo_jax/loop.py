"""The Ease-In-Ease-Out training loop: plain PPO periods, evaluations, and the curriculum's stage rule around them.

    trainer = make_train(env, PPOConfig(...))           # static: shapes, code, architecture
    out = trainer.train(key, run)                       # run: Run, a pytree of traced per-run settings
    outs = jax.jit(jax.vmap(trainer.train))(keys, runs) # a grid of runs, one program

:class:`Run` (traced, every leaf an array) holds what a sweep varies: initial parameters, L²-SP anchor, the
curriculum table (``K`` stages of ``EnvParams`` plus thresholds and caps), the target task and its threshold and
class, the :class:`~eieo_jax.ppo.Hyperparams` and the :class:`~eieo_jax.curriculum.StageRule`. Any mix of runs that
share a ``PPOConfig`` compiles once.

The loop (:class:`CurriculumTrainer`): evaluate the policy on the target (and, when ``K > 1``, on the current
stage); record the best target evaluation and the first that meets the success rule; let the run's
:class:`~eieo_jax.curriculum.StageRule` decide from the stage evaluation (:func:`~eieo_jax.curriculum.advance`:
threshold, plateau or step cap) whether the stage ends; on an end start the next stage from the stage-best
parameters with a fresh optimiser state and freshly reset training envs (as a new ``learn()`` call did); on a
collapse roll back to the stage best; then train ``eval_every`` PPO updates on the current stage
(:meth:`eieo_jax.ppo.Trainer.train_period`). PPO itself (:mod:`eieo_jax.ppo`) knows nothing of stages.

Counting (DESIGN §4): ``steps`` counts exactly the env steps consumed by training, from the initial parameters
on, across all stages; evaluation steps are not counted. Per-update records are reduced scalars, so memory is
flat in the budget; there is one record per evaluation.

Cost under ``vmap``: a batched ``cond`` runs both branches, so the rare work of a stage switch (fresh training envs)
goes through :func:`eieo_jax.batching.cond_any`, which the batch runs only when one of its runs switches; a
program with one stage (``n_stages = 1``) traces no switch at all.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import jax
import jax.numpy as jnp
from flax import struct

from eieo_jax import losses
from eieo_jax.batching import batched_like, cond_any
from eieo_jax.curriculum import (END_NONE, Curriculum, StageEval, StageProgress, StageRule, StageSpot, StageStep,
                                 advance, insert_midpoint)
from eieo_jax.ppo import (MAJORITY, Evaluation, Hyperparams, PPOConfig, PPOState, class_fraction, left_fraction,
                          make_ppo, no_losses)
from envs.core import Environment

# ---- inputs, state and outputs --------------------------------------------------------------------------------


@struct.dataclass
class Run:
    """Traced per-run settings (vmap over a batch of these).

    init_params: network params to start from (source policy or fresh).
    anchor_params: θ⁰ of L²-SP (the source; same structure as ``init_params``).
    curriculum: the training tasks (:class:`Curriculum`).
    target: ``EnvParams`` of the target task, evaluated after every update.
    target_threshold: f[] — the first update whose target return (the mean over the evaluation's episodes)
        reaches it, with at least ``class_quorum`` of those episodes in ``target_class``, is recorded in
        ``solved_at``.
    target_class: i32[N_BARRIERS] — homotopy class (``envs.core`` codes) the target evaluation's episodes must be
        in to count as solved; 0 (``NOT_REACHED``) per barrier = no requirement (the reference's return-only rule).
    source_class: i32[N_BARRIERS] — a curriculum stage is converged only when its evaluation is *not* in this
        class (at least ``class_quorum`` of its episodes differ on at least one barrier: the policy has left the
        source class); all 0 = no requirement.
    class_quorum: f[] — the fraction of an evaluation's episodes that a class rule needs (success, the relaxed
        stage's target-class gate, leaving the source); default :data:`~eieo_jax.ppo.MAJORITY`, more than half.
        (Before 2026-12-22 the rules read the class of the evaluation's last episode only.)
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
    class_quorum: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(MAJORITY, jnp.float32))


@struct.dataclass
class TrainState:
    """The carry of the loop (one run): PPO's state and the curriculum's bookkeeping.

    learner: :class:`~eieo_jax.ppo.PPOState` (params, optimiser, training envs, key, steps, failed; read through
    as ``state.params``, ``state.steps`` …). stage: i32[] current curriculum stage. best_params, best_return: the
    best target evaluation so far and its params. solved_at: i32[] env steps at the first target evaluation ≥
    threshold in the target class (−1: not yet). progress: :class:`~eieo_jax.curriculum.StageProgress` of the
    current stage; stage_best_params: the params of its best evaluation (where the next stage starts, and where a
    rollback returns to). stage_end_params: params with a leading ``[K]`` axis: row k holds the policy stage k
    handed over (the initial params until then), e.g. the relaxed policy in row 0 — for trajectory plots.
    stage_end_step: i32[K] env steps at which stage k ended (−1: not ended); stage_end_reason: i32[K] why
    (``END_*`` of :mod:`eieo_jax.curriculum`). curriculum: the run's stage table as trained (``run.curriculum``
    plus any stage inserted by automatic refinement). inserted: i32[] stages inserted. rollbacks: i32[].
    """

    learner: PPOState
    stage: jax.Array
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

    params = property(lambda self: self.learner.params)
    opt_state = property(lambda self: self.learner.opt_state)
    steps = property(lambda self: self.learner.steps)
    failed = property(lambda self: self.learner.failed)
    reward_norm = property(lambda self: self.learner.reward_norm)


@struct.dataclass
class UpdateRecord:
    """Reduced metrics of one update (entry 0: the evaluation before any training).

    steps: env steps consumed after the update. stage: the stage trained on. stage_return: deterministic return
    under that stage (equals ``target.ret`` when ``K = 1``). stage_class: i32[N_BARRIERS] its class.
    advanced: the run moved to the next stage after this update; end_reason: why (``END_*``; 0 = it did not).
    rolled_back: the params were restored to the stage best. inserted: a midpoint stage was inserted after this
    update (automatic refinement). target: :class:`~eieo_jax.ppo.Evaluation` of the target-task evaluation
    (mean over episodes for floats, any/last for flags, every episode's class). target_in_class: f[] the fraction
    of its episodes in the run's target class; stage_in_class: f[] the same for the stage evaluation.
    losses: :class:`~eieo_jax.losses.LossTerms`. failed: the run has failed.
    """

    steps: jax.Array
    stage: jax.Array
    stage_return: jax.Array
    stage_class: jax.Array
    advanced: jax.Array
    end_reason: jax.Array
    rolled_back: jax.Array
    inserted: jax.Array
    target: Evaluation
    target_in_class: jax.Array
    stage_in_class: jax.Array
    losses: losses.LossTerms
    failed: jax.Array


@struct.dataclass
class TrainOutput:
    """history: ``UpdateRecord`` with a leading ``[n_evals + 1]`` axis; final: the last ``TrainState``."""

    history: UpdateRecord
    final: TrainState


# ---- the loop -------------------------------------------------------------------------------------------------


class Learner(Protocol):
    """What the loop asks of its learner (:class:`eieo_jax.ppo.Trainer`; the loop's tests use a stand-in)."""

    config: PPOConfig  # the loop reads n_stages, eval_every and n_updates

    def init_state(self, key, env_key, params, env_params, hp: Hyperparams) -> PPOState: ...

    def train_period(self, state: PPOState, env_params, hp: Hyperparams,
                     anchor_params) -> tuple[PPOState, jax.Array, Any]: ...

    def evaluate(self, params, env_params, key) -> Evaluation: ...

    def optimizer(self, hp: Hyperparams) -> Any: ...  # its .init(params) is a fresh optimiser state

    def reset_envs(self, key, env_params) -> Any: ...


@dataclasses.dataclass(frozen=True)
class CurriculumTrainer:
    """``make_train``'s result: the loop around a learner (``ppo``: a PPO :class:`~eieo_jax.ppo.Trainer`, or
    anything that keeps the :class:`Learner` contract), whose attributes (``config``, ``env``, ``network``,
    ``evaluate``, the policies …) it forwards.

    ``train(key, run)`` runs the whole budget; ``init`` and ``updates`` split it into chunks (the sweep's runner,
    for progress reporting) without changing the result. All three are steps of :meth:`_step`.
    """

    ppo: Learner

    def __getattr__(self, name: str):
        if name == "ppo":  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.ppo, name)

    def init(self, key: jax.Array, run: Run) -> tuple[TrainState, UpdateRecord]:
        """Initial state and the record of the evaluation before any training (``steps = 0``)."""
        (state, _, _), record = self._step(run, self._fresh(key, run), train=False)
        return state, record

    def updates(self, state: TrainState, run: Run, n: int) -> tuple[TrainState, UpdateRecord]:
        """``n`` (static, a multiple of ``eval_every``) PPO updates; one record per evaluation, ``[n // E]``."""
        e = self.ppo.config.eval_every
        if n % e:
            raise ValueError(f"updates: n = {n} is not a multiple of eval_every = {e}")
        return jax.lax.scan(lambda s, _: self.period(s, run), state, None, length=n // e)

    def period(self, state: TrainState, run: Run) -> tuple[TrainState, UpdateRecord]:
        """``eval_every`` training updates on the current stage, then one evaluation and the stage rule."""
        (state, _, _), record = self._step(run, (state, None, None), train=True)
        return state, record

    def train(self, key: jax.Array, run: Run) -> TrainOutput:
        """The whole budget, history ``[n_evals + 1]``: the same steps as ``init`` then ``updates(…, n_updates)``
        (:meth:`_step`), as one scan whose first step skips its training by a ``cond`` on the scan index (the same
        for every run, so under ``vmap`` it stays a branch): the program holds one copy of the evaluation and the
        stage rule, not two (half the episode code to compile)."""
        state, eval_key, terms = self._fresh(key, run)
        carry = (state, eval_key, batched_like(terms, key))
        (state, _, _), history = jax.lax.scan(lambda c, i: self._step(run, c, train=i > 0), carry,
                                              jnp.arange(self.ppo.config.n_evals + 1))
        return TrainOutput(history=history, final=state)

    def _fresh(self, key: jax.Array, run: Run) -> tuple[TrainState, jax.Array, losses.LossTerms]:
        """The state before any training, the key of the first evaluation, and its (zero) loss terms."""
        key, env_key, eval_key = jax.random.split(key, 3)
        k = self.ppo.config.n_stages
        state = TrainState(
            learner=self.ppo.init_state(key, env_key, run.init_params, run.curriculum.row(0), run.hp),
            stage=jnp.zeros((), jnp.int32),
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
        )
        return batched_like(state, key), eval_key, no_losses()

    def _step(self, run: Run, carry, train) -> tuple[tuple, UpdateRecord]:
        """One step of the loop: ``eval_every`` PPO updates on the current stage, then an evaluation and the stage
        rule. ``carry``: (state, the key of the evaluation, its loss terms), the last two read only where nothing
        is trained. ``train``: a Python bool (static: ``init`` trains nothing, ``period`` always trains) or a traced
        flag (``train``'s scan: a ``cond``)."""
        state, eval_key, terms = carry

        def trained(_):
            return self.ppo.train_period(state.learner, state.curriculum.row(state.stage), run.hp, run.anchor_params)

        if train is True or train is False:  # static
            learner, eval_key, terms = trained(None) if train else (state.learner, eval_key, terms)
        else:
            learner, eval_key, terms = jax.lax.cond(train, trained, lambda _: (state.learner, eval_key, terms), None)
        state, record = self._evaluate_and_advance(state.replace(learner=learner), run, eval_key, terms,
                                                   may_advance=train)
        return (state, eval_key, terms), record

    # -- one evaluation --
    def _evaluate_and_advance(self, state: TrainState, run: Run, key, terms, may_advance: bool):
        """Evaluate on the target (and the current stage), record, then apply the stage rule."""
        keys = jax.random.split(key, 3)  # target, stage, reset
        params = state.learner.params
        if self.ppo.config.n_stages > 1:  # both tasks in one vmapped episode: one scan of the policy, not two
            tasks = jax.tree.map(lambda a, b: jnp.stack([a, b]), run.target, state.curriculum.row(state.stage))
            both = jax.vmap(self.ppo.evaluate, in_axes=(None, 0, 0))(params, tasks, keys[:2])
            target, stage_eval = (jax.tree.map(lambda x, i=i: x[i], both) for i in (0, 1))
        else:
            target = stage_eval = self.ppo.evaluate(params, run.target, keys[0])
        state = _track_target(state, run, target)
        step = _rule_step(state, run, stage_eval, target.ret, may_advance)
        if self.ppo.config.n_stages == 1:  # static: no stage can end and none can be inserted, only a rollback acts
            state, decision = self._roll_back(state, run, step)
        else:
            state, decision = self._move_on(state, run, step, keys[2], may_advance)
        record = UpdateRecord(
            steps=state.learner.steps, stage=decision.stage, stage_return=stage_eval.ret,
            stage_class=stage_eval.homotopy_class, advanced=decision.end_reason != END_NONE,
            end_reason=decision.end_reason, rolled_back=decision.rollback, inserted=decision.inserted,
            target=target, target_in_class=class_fraction(target.classes, run.target_class),
            stage_in_class=class_fraction(stage_eval.classes, run.target_class), losses=terms,
            failed=state.learner.failed)
        return state, record

    def _roll_back(self, state: TrainState, run: Run, step: StageStep) -> tuple[TrainState, _Decision]:
        """One stage: the rule can only roll back (to the stage best, with a fresh optimiser)."""
        learner = state.learner
        stage_best = _select(step.improved, learner.params, state.stage_best_params)
        params = _select(step.rollback, stage_best, learner.params)
        learner = learner.replace(
            params=params, opt_state=_select(step.rollback, self.ppo.optimizer(run.hp).init(params), learner.opt_state))
        state = state.replace(learner=learner, progress=step.progress, stage_best_params=stage_best,
                              rollbacks=state.rollbacks + step.rollback.astype(jnp.int32))
        return state, _Decision(stage=state.stage, end_reason=step.end_reason, rollback=step.rollback,
                                inserted=jnp.zeros((), bool))

    def _move_on(self, state: TrainState, run: Run, step: StageStep, key: jax.Array,
                 may_advance: bool) -> tuple[TrainState, _Decision]:
        """Apply the rule's decision: on an end (or an inserted stage) move on from the stage-best params with a
        fresh optimiser and fresh envs; on a collapse roll back. Automatic refinement: a stage ``k ≥ 1`` over its
        step budget gets an easier stage inserted before it (:func:`~eieo_jax.curriculum.insert_midpoint`)."""
        learner, cur, k = state.learner, state.curriculum, state.stage
        ended = step.end_reason != END_NONE
        stage_best = _select(step.improved, learner.params, state.stage_best_params)
        stuck = (run.stage_budget > 0) & (learner.steps - state.progress.start >= run.stage_budget)
        insert = (jnp.asarray(may_advance) & ~ended & ~learner.failed & stuck & (k >= 1)
                  & (cur.n_stages < jnp.minimum(run.max_stages, self.ppo.config.n_stages)))
        cur = _select(insert, insert_midpoint(cur, k), cur)
        switched = ended | insert
        new_stage = k + ended.astype(jnp.int32)
        handover = _select(run.rule.from_best, stage_best, learner.params)
        params = _select(switched, handover, _select(step.rollback, stage_best, learner.params))
        # fresh training envs only where a run switches; under vmap the batch resets only when some run does
        env = cond_any(switched, lambda key, row, old: self.ppo.reset_envs(key, row), lambda key, row, old: old,
                       key, cur.row(new_stage), learner.env)
        learner = learner.replace(
            params=params, env=env,
            opt_state=_select(switched | step.rollback, self.ppo.optimizer(run.hp).init(params), learner.opt_state))
        ended_at = lambda rows, value: rows.at[k].set(jnp.where(ended, value, rows[k]))  # noqa: E731
        state = state.replace(
            learner=learner,
            stage=new_stage,
            progress=_select(switched, StageProgress.fresh(learner.steps), step.progress),
            stage_best_params=_select(switched, params, stage_best),
            stage_end_params=jax.tree.map(ended_at, state.stage_end_params, handover),
            stage_end_step=ended_at(state.stage_end_step, learner.steps),
            stage_end_reason=ended_at(state.stage_end_reason, step.end_reason),
            curriculum=cur,
            inserted=state.inserted + insert.astype(jnp.int32),
            rollbacks=state.rollbacks + step.rollback.astype(jnp.int32),
        )
        return state, _Decision(stage=k, end_reason=step.end_reason, rollback=step.rollback, inserted=insert)


def _track_target(state: TrainState, run: Run, target: Evaluation) -> TrainState:
    """Best target evaluation so far, and the first that meets the success rule (``solved_at``): the mean return
    at the threshold and at least ``run.class_quorum`` of the episodes in the target class."""
    improved = target.ret > state.best_return
    in_class = class_fraction(target.classes, run.target_class) >= run.class_quorum
    solved = (state.solved_at < 0) & (target.ret >= run.target_threshold) & in_class
    return state.replace(
        best_params=_select(improved, state.learner.params, state.best_params),
        best_return=jnp.maximum(state.best_return, target.ret),
        solved_at=jnp.where(solved, state.learner.steps, state.solved_at))


def _rule_step(state: TrainState, run: Run, stage_eval: Evaluation, target_ret: jax.Array,
               may_advance: bool) -> StageStep:
    """The stage rule (:func:`~eieo_jax.curriculum.advance`) on this evaluation of the current stage."""
    cur, k = state.curriculum, state.stage
    seen = StageEval(
        ret=stage_eval.ret, steps=state.learner.steps,
        left_source=left_fraction(stage_eval.classes, run.source_class) >= run.class_quorum,
        in_target=class_fraction(stage_eval.classes, run.target_class) >= run.class_quorum,
        target_ret=target_ret)
    spot = StageSpot(threshold=cur.thresholds[k], cap=cur.caps[k], relaxed=k == 0,
                     may_end=jnp.asarray(may_advance) & (k < cur.n_stages - 1) & ~state.learner.failed)
    return advance(state.progress, seen, spot, run.rule)


@struct.dataclass
class _Decision:
    """What the stage rule did after one evaluation (for the record)."""

    stage: jax.Array
    end_reason: jax.Array
    rollback: jax.Array
    inserted: jax.Array


def _select(pred: jax.Array, new: Any, old: Any) -> Any:
    """``new`` where ``pred`` else ``old``, leaf by leaf (``pred`` a traced scalar)."""
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), new, old)


def make_train(env: Environment, config: PPOConfig = PPOConfig()) -> CurriculumTrainer:
    """Bind a static env and config; see :class:`CurriculumTrainer` for ``train(key, run)``."""
    if not isinstance(env, Environment):
        raise TypeError(f"make_train expects an envs.core.Environment, got {type(env).__name__}")
    return CurriculumTrainer(ppo=make_ppo(env, config))
