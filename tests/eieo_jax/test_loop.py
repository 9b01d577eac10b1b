"""The curriculum loop without PPO: a stand-in learner whose policy is one number, so that every stage switch,
handover, rollback and insertion can be read off by hand."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import struct

import eieo_jax as ej
from eieo_jax import curriculum
from eieo_jax.curriculum import END_CAP, END_PLATEAU, END_THRESHOLD, Curriculum, StageRule
from eieo_jax.loop import CurriculumTrainer, Run
from eieo_jax.ppo import Evaluation, PPOState, no_losses
from envs.core import LEFT, RIGHT, THROUGH


@struct.dataclass
class Task:
    """A stand-in ``EnvParams``: ``barrier_alpha`` (what refinement interpolates) and the rate the policy learns at
    on this task. ``barrier_mask`` only so that ``curriculum.relaxed`` applies."""

    barrier_alpha: jax.Array
    rate: jax.Array
    barrier_mask: jax.Array = dataclasses.field(default_factory=lambda: jnp.ones(1, bool))


@dataclasses.dataclass(frozen=True)
class CountingLearner:
    """The policy is a number θ; each update adds the task's ``rate`` to it and 1 to the optimiser's counter; the
    evaluation returns ``θ − 10·α`` (the barrier costs 10 at full weight; nothing on the relaxed task, whose mask
    is off), class LEFT once θ ≥ 2, else RIGHT; a
    reset of the training envs stores ``rate`` (so a test can see which task the envs were reset on)."""

    config: ej.PPOConfig

    def optimizer(self, hp):
        return optax.GradientTransformation(lambda params: jnp.zeros((), jnp.int32), None)

    def reset_envs(self, key, task):
        return task.rate

    def init_state(self, key, env_key, params, task, hp):
        return PPOState(params=params, opt_state=self.optimizer(hp).init(params), env=self.reset_envs(env_key, task),
                        key=key, steps=jnp.zeros((), jnp.int32), failed=jnp.zeros((), bool), reward_norm=None)

    def train_period(self, state, task, hp, anchor_params):
        state = state.replace(params=state.params + task.rate * self.config.eval_every,
                              opt_state=state.opt_state + 1, key=jax.random.fold_in(state.key, 1),
                              steps=state.steps + self.config.batch_size * self.config.eval_every)
        return state, state.key, no_losses()

    def evaluate(self, params, task, key):
        ret = params - 10.0 * task.barrier_alpha * jnp.any(task.barrier_mask)
        cls = jnp.where(params >= 2.0, LEFT, RIGHT).astype(jnp.int32)[None]
        false = jnp.zeros((), bool)
        return Evaluation(ret=ret, length=jnp.ones(()), collided=false, n_collisions=jnp.zeros(()),
                          homotopy_class=cls, terminated=false, classes=cls[None])


CFG = ej.PPOConfig(n_steps=1, n_minibatches=1, total_steps=8, n_stages=3)
LOOP = CurriculumTrainer(ppo=CountingLearner(CFG))
TARGET = Task(barrier_alpha=jnp.float32(1.0), rate=jnp.float32(1.0))


def _run(table: Curriculum, rule: StageRule, init=0.0, **fields) -> Run:
    params = jnp.float32(init)
    base = dict(init_params=params, anchor_params=params, curriculum=curriculum.pad(table, CFG.n_stages),
                target=TARGET, target_threshold=jnp.float32(5.0 - 10.0), target_class=jnp.asarray([0], jnp.int32),
                source_class=jnp.asarray([0], jnp.int32), hp=ej.Hyperparams.make(), rule=rule)
    return Run(**{**base, **fields})


_train = jax.jit(LOOP.train)


def test_a_stage_ends_at_its_threshold_and_the_next_starts_fresh_from_the_stage_best():
    """θ: 0, 1, 2, 3 on the relaxed task (α = 0, rate 1): its evaluation reaches the threshold 3 after 3 updates;
    the target stage (rate 2) then starts from θ = 3 with a fresh optimiser and envs reset on the target task."""
    table = curriculum.reward_weight(TARGET.replace(rate=jnp.float32(2.0)), [1.0], [3.0, math.inf])
    table = table.replace(stages=table.stages.replace(rate=jnp.asarray([1.0, 2.0])))
    out = _train(jax.random.key(0), _run(table, StageRule.make()))
    np.testing.assert_array_equal(out.history.stage, [0, 0, 0, 0, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(out.history.end_reason[3], END_THRESHOLD)
    assert int(out.final.stage_end_step[0]) == 3 and int(out.final.stage_end_reason[0]) == END_THRESHOLD
    assert float(out.final.stage_end_params[0]) == 3.0  # the relaxed policy it handed over
    assert float(out.final.params) == 3.0 + 2.0 * 5  # five updates at rate 2 after the switch
    assert int(out.final.opt_state) == 5 and float(out.final.learner.env) == 2.0
    # the target evaluation (θ − 10) reaches −5 at θ = 5: steps 4 (θ = 3 + 2·1)
    assert int(out.final.solved_at) == 4 and float(out.final.best_return) == 3.0 + 10.0 - 10.0


def test_a_cap_ends_a_stage_and_the_target_stage_never_ends():
    table = curriculum.reward_weight(TARGET, [1.0], [math.inf, -math.inf]).with_caps([2, 2])
    out = _train(jax.random.key(0), _run(table, StageRule.make()))
    np.testing.assert_array_equal(out.history.stage, [0, 0, 0, 1, 1, 1, 1, 1, 1])
    assert int(out.final.stage_end_reason[0]) == END_CAP and int(out.final.stage_end_step[1]) == -1


def test_handover_from_the_last_params_when_not_from_best():
    """A policy that gets worse (rate −1) ends its relaxed stage by cap; ``from_best`` hands over the best
    (θ = 0), otherwise the last (θ = −2)."""
    table = curriculum.reward_weight(TARGET, [1.0], [math.inf, math.inf]).with_caps([2, 0])
    table = table.replace(stages=table.stages.replace(rate=jnp.asarray([-1.0, 0.0])))
    for from_best, handed in ((True, 0.0), (False, -2.0)):
        out = _train(jax.random.key(0), _run(table, StageRule.make(from_best=from_best)))
        assert float(out.final.stage_end_params[0]) == handed and float(out.final.params) == handed


def test_rollback_restores_the_stage_best_with_a_fresh_optimiser():
    """Rate −1: every update makes the evaluation worse than the stage best, and a rule with N = 1, Δ = 0 rolls
    it back each time, so θ stays at 0 and the optimiser counter at 0."""
    table = curriculum.single(TARGET.replace(rate=jnp.float32(-1.0)))
    out = _train(jax.random.key(0), _run(table, StageRule.make(rollback_window=1, rollback_drop=0.0)))
    assert int(out.final.rollbacks) == CFG.n_updates and float(out.final.params) == 0.0
    assert int(out.final.opt_state) == 0 and bool(np.all(np.asarray(out.history.rolled_back)[1:]))


def test_a_stuck_stage_gets_a_midpoint_stage_inserted_before_it():
    """Stage 1 (α = 1) has an unreachable threshold; after ``stage_budget`` = 2 steps in it a stage at α = 0.5 is
    inserted and trained (it ends at once: θ − 5 ≥ −4), then α = 1 again; the table is then full. (The relaxed
    row keeps the target's α with its mask off; the midpoint counts it as α = 0.)"""
    table = curriculum.reward_weight(TARGET, [1.0], [-math.inf, math.inf])
    inner = table.replace(thresholds=jnp.asarray([-math.inf, math.inf], jnp.float32))
    run = _run(inner, StageRule.make(), stage_budget=jnp.asarray(2, jnp.int32),
               max_stages=jnp.asarray(3, jnp.int32))
    run = run.replace(curriculum=run.curriculum.replace(thresholds=jnp.asarray([-math.inf, -4.0, math.inf])))
    out = _train(jax.random.key(0), run)
    assert int(out.final.inserted) == 1 and int(out.final.curriculum.n_stages) == 3
    np.testing.assert_allclose(out.final.curriculum.stages.barrier_alpha, [1.0, 0.5, 1.0])
    np.testing.assert_array_equal(out.history.stage, [0, 0, 1, 1, 1, 2, 2, 2, 2])


@pytest.mark.parametrize("gate, target_class, ends_at", [("none", LEFT, 1), ("target", THROUGH, None),
                                                         ("target", LEFT, 2), ("left", THROUGH, 2)])
def test_the_relaxed_gate_reads_the_classes_of_the_run(gate, target_class, ends_at):
    """θ = 0, 1, 2, … is RIGHT (the source class) below 2 and LEFT from 2 on. A plateau of one evaluation without
    a gain above δ = 2 comes at every evaluation after the first, so the relaxed stage ends at evaluation 1
    without a gate; with the "target" gate only in the target class (at 2 for LEFT, never for THROUGH); with the
    "left" gate once it has left RIGHT, whatever the target."""
    table = curriculum.reward_weight(TARGET, [1.0], [math.inf, math.inf])
    rule = StageRule.make(plateau_window=1, plateau_delta=2.0, relax_gate=gate)
    run = _run(table, rule, target_class=jnp.asarray([target_class], jnp.int32),
               source_class=jnp.asarray([RIGHT], jnp.int32))
    out = _train(jax.random.key(0), run)
    ends = np.flatnonzero(np.asarray(out.history.end_reason) == END_PLATEAU)
    assert (int(ends[0]) if len(ends) else None) == ends_at


@dataclasses.dataclass(frozen=True)
class ThreeEpisodeLearner(CountingLearner):
    """Like :class:`CountingLearner`, but each evaluation has three episodes, and episode j is LEFT once θ ≥ 2 + j:
    at θ = 2 one of three episodes is LEFT, at θ = 3 two, from θ = 4 all three (and the first is the one that
    turns first, so the last episode's class alone would say RIGHT until θ = 4)."""

    def evaluate(self, params, task, key):
        one = super().evaluate(params, task, key)
        classes = jnp.where(params >= 2.0 + jnp.arange(3.0), LEFT, RIGHT).astype(jnp.int32)[:, None]
        return one.replace(classes=classes, homotopy_class=classes[-1])


@pytest.mark.parametrize("quorum, solved_at", [(None, 3), (1.0, 4), (0.3, 2)])
def test_success_needs_a_quorum_of_the_evaluation_episodes_in_the_target_class(quorum, solved_at):
    """The success rule reads the class of every episode: with the default quorum (more than half) the run is
    solved at θ = 3, when two of three episodes are LEFT; a quorum of 1 waits for all three, 0.3 takes one; and the
    history keeps the fraction."""
    loop = CurriculumTrainer(ppo=ThreeEpisodeLearner(CFG))
    fields = {} if quorum is None else {"class_quorum": jnp.float32(quorum)}
    run = _run(curriculum.single(TARGET), StageRule.make(), target_class=jnp.asarray([LEFT], jnp.int32),
               target_threshold=jnp.float32(-100.0), **fields)  # every return passes: the class decides
    out = jax.jit(loop.train)(jax.random.key(0), run)
    assert int(out.final.solved_at) == solved_at
    np.testing.assert_allclose(out.history.target_in_class[:6], [0, 0, 1 / 3, 2 / 3, 1, 1], atol=1e-6)
