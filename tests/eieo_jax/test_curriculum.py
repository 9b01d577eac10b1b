"""Curriculum tables: builders, validation before tracing, padding."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import eieo_jax as ej
import envs
from eieo_jax import curriculum

ENV = envs.Navigation1(cells_per_side=2)
TARGET = ENV.make_params(barrier_size=7.0, homotopy="left")


def test_reward_weight_table():
    c = curriculum.reward_weight(TARGET, [0.1, 0.4, 1.0], [50.0, 51.0, 52.0, 53.0])
    assert int(c.n_stages) == 4
    np.testing.assert_allclose(c.stages.barrier_alpha[1:], [0.1, 0.4, 1.0], rtol=1e-6)
    assert not bool(c.stages.barrier_mask[0].any())  # stage 0 relaxed: penalty off, geometry kept
    assert float(c.stages.barrier_size[0]) == 7.0
    assert bool(c.stages.barrier_mask[1:].all())


def test_barrier_scale_table_nav1_size7():
    c = curriculum.barrier_scale(TARGET, [4.0, 7.0], [60.0, 58.0, 51.74])
    np.testing.assert_allclose(c.stages.barrier_size, [7.0, 4.0, 7.0])
    np.testing.assert_array_equal(c.stages.barrier_mask.any(axis=1), [False, True, True])
    np.testing.assert_allclose(c.thresholds, [60.0, 58.0, 51.74], rtol=1e-6)


def test_barrier_set_table():
    c = curriculum.barrier_set(TARGET, [[True, False, False, False], [True, True, False, False], [True] * 4],
                               [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(c.stages.barrier_mask.sum(axis=1), [0, 1, 2, 4])


def test_padding_repeats_the_last_row_and_keeps_n_stages():
    c = curriculum.pad(curriculum.barrier_scale(TARGET, [4.0, 7.0], [1.0, 2.0, 3.0]), 5)
    assert c.thresholds.shape == (5,) and int(c.n_stages) == 3
    np.testing.assert_allclose(c.stages.barrier_size, [7.0, 4.0, 7.0, 7.0, 7.0])
    with pytest.raises(ValueError, match="more than the 2 rows"):
        curriculum.pad(c, 2)


@pytest.mark.parametrize("alphas,match", [
    ([0.5, 0.3, 1.0], r"strictly increasing.*alpha\[1\] = 0.3"),
    ([0.1, 0.5], "must end at the target value 1.0"),
    ([0.0, 1.0], r"alpha\[0\] = 0.0"),
    ([], "empty"),
])
def test_reward_weight_validation(alphas, match):
    with pytest.raises(ValueError, match=match):
        curriculum.reward_weight(TARGET, alphas, [0.0] * (len(alphas) + 1))


def test_threshold_count_validation():
    with pytest.raises(ValueError, match="one threshold per stage: 3 stages"):
        curriculum.barrier_scale(TARGET, [4.0, 7.0], [1.0, 2.0])


def test_barrier_scale_validation():
    with pytest.raises(ValueError, match="end at the target value 7.0"):
        curriculum.barrier_scale(TARGET, [4.0, 5.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="strictly increasing"):
        curriculum.barrier_scale(TARGET, [8.0, 7.0], [1.0, 2.0, 3.0])


def test_barrier_set_validation():
    with pytest.raises(ValueError, match="nested: mask 0 is not a subset of mask 1"):
        curriculum.barrier_set(TARGET, [[True, False, False, False], [False, True, True, True], [True] * 4],
                               [0.0] * 4)
    with pytest.raises(ValueError, match="full barrier set"):
        curriculum.barrier_set(TARGET, [[True, False, False, False]], [0.0] * 2)
    with pytest.raises(ValueError, match="shape"):
        curriculum.barrier_set(TARGET, [[True, True]], [0.0] * 2)
    with pytest.raises(ValueError, match="empty"):
        curriculum.barrier_set(TARGET, [[False] * 4, [True] * 4], [0.0] * 3)


def test_relaxed_never_shrinks_the_geometry():
    r = curriculum.relaxed(TARGET)
    assert float(r.barrier_size) == 7.0 and not bool(jnp.any(r.barrier_mask))


def test_navigation2_forward_and_backward_schedules():
    """SPEC §3.5 lists [upper, lower]; our barrier_scale is (lower, upper). Forward grows the upper first."""
    from experiments.tables import table2

    env = envs.Navigation2()
    target = env.make_params(homotopy="LR")
    assert table2.FORWARD[0] == (0.0, 0.2) and table2.FORWARD[5] == (0.0, 9.0) and len(table2.FORWARD) == 16
    assert table2.BACKWARD[0] == (0.2, 0.0) and table2.BACKWARD[6] == (9.0, 0.01) and len(table2.BACKWARD) == 15
    for sched in (table2.FORWARD, table2.BACKWARD):
        table = curriculum.barrier_widths(target, sched, [3000.0] * (len(sched) + 1))
        assert int(table.n_stages) == len(sched) + 1
        assert not bool(table.stages.barrier_mask[0].any())  # relaxed: central barriers off (walls stay)
        np.testing.assert_allclose(table.stages.barrier_scale[1:], np.asarray(sched))


def test_barrier_widths_validation():
    target = envs.Navigation2().make_params()
    with pytest.raises(ValueError, match="must grow"):
        curriculum.barrier_widths(target, [(1, 0), (0.5, 1), (9, 9)], [0.0] * 4)
    with pytest.raises(ValueError, match="must end at the target"):
        curriculum.barrier_widths(target, [(1, 0), (9, 1)], [0.0] * 3)
    with pytest.raises(ValueError, match="has shape"):
        curriculum.barrier_widths(target, [(9,)], [0.0] * 2)
    with pytest.raises(ValueError, match="between 0 and the target"):
        curriculum.barrier_widths(target, [(10, 9), (9, 9)], [0.0] * 3)


# ---- the stage rule: advance() on hand-made evaluation sequences ----------------------------------------------

from eieo_jax.curriculum import (END_CAP, END_NONE, END_PLATEAU, END_THRESHOLD, StageEval, StageProgress,  # noqa: E402
                                 STAGE_GATES, StageRule, StageSpot, advance)

_advance = jax.jit(advance)


def _play(returns, rule, threshold=np.inf, cap=0, may_end=True, class_ok=True, relaxed=False, in_target=True,
          steps_per_eval=128):
    """Feed evaluations one by one (``in_target`` one flag or one per evaluation; ``class_ok``: left the source
    class); returns (end reasons, rollback flags, final progress)."""
    prog = StageProgress.fresh(jnp.int32(0))
    reasons, rollbacks = [], []
    targets = in_target if isinstance(in_target, list) else [in_target] * len(returns)
    spot = StageSpot(threshold=jnp.float32(threshold), cap=jnp.int32(cap), relaxed=jnp.asarray(relaxed),
                     may_end=jnp.asarray(may_end))
    for i, (r, tgt) in enumerate(zip(returns, targets)):
        seen = StageEval(ret=jnp.float32(r), steps=jnp.int32(i * steps_per_eval), left_source=jnp.asarray(class_ok),
                         in_target=jnp.asarray(tgt), target_ret=jnp.float32(-np.inf))
        out = _advance(prog, seen, spot, rule)
        prog = out.progress
        reasons.append(int(out.end_reason))
        rollbacks.append(bool(out.rollback))
    return reasons, rollbacks, prog


def test_plateau_ends_after_w_evaluations_without_a_gain_above_delta():
    rule = StageRule.make(plateau_window=3, plateau_delta=0.01, scale=100.0)  # δ = 1
    # gains of 5 then three evaluations within +1 of the best at the last gain -> plateau at the 3rd of them
    reasons, _, prog = _play([0.0, 5.0, 5.5, 5.9, 5.2, 9.0], rule)
    assert reasons == [END_NONE, END_NONE, END_NONE, END_NONE, END_PLATEAU, END_NONE]
    assert float(prog.best_return) == 9.0 and int(prog.best_step) == 5 * 128
    # a gain above δ resets the count
    reasons, _, _ = _play([0.0, 0.5, 2.0, 2.5, 2.9, 2.95], rule)
    assert reasons.index(END_PLATEAU) == 5


def test_threshold_cap_and_may_end():
    rule = StageRule.make(plateau_window=0)
    assert _play([0.0, 1.0, 2.0], rule, threshold=2.0)[0] == [END_NONE, END_NONE, END_THRESHOLD]
    assert _play([0.0, 1.0, 2.0], rule, cap=256)[0] == [END_NONE, END_NONE, END_CAP]  # steps 0, 128, 256
    # threshold wins over cap; nothing ends where the stage may not (target stage, first evaluation)
    assert _play([0.0, 3.0, 3.0], rule, threshold=2.0, cap=128)[0] == [END_NONE, END_THRESHOLD, END_THRESHOLD]
    assert _play([0.0, 3.0, 3.0], rule, threshold=2.0, cap=128, may_end=False)[0] == [END_NONE] * 3


def test_class_test_on_stages_is_an_option():
    off, on = StageRule.make(), StageRule.make(stage_gate="left", plateau_window=1)
    assert _play([5.0], off, threshold=1.0, class_ok=False)[0] == [END_THRESHOLD]
    assert _play([5.0, 5.0], on, threshold=1.0, class_ok=False, cap=128)[0] == [END_NONE, END_CAP]  # cap only
    # the default's class test: the relaxed stage only, and it must be in the target class
    relax = StageRule.make(relax_gate="target", plateau_window=1)
    assert _play([5.0, 5.0], relax, in_target=False, relaxed=True)[0] == [END_NONE, END_NONE]
    assert _play([5.0, 5.0], relax, in_target=True, class_ok=False, relaxed=True)[0] == [END_NONE, END_PLATEAU]
    assert _play([5.0, 5.0], relax, in_target=False, relaxed=False)[0] == [END_NONE, END_PLATEAU]
    # ... and its threshold gates the plateau instead of ending the stage
    assert _play([5.0, 5.0, 5.0], relax, threshold=4.0, relaxed=True)[0] == [END_NONE, END_PLATEAU, END_PLATEAU]
    assert _play([5.0, 5.0], relax, threshold=6.0, relaxed=True, cap=128)[0] == [END_NONE, END_CAP]
    assert _play([5.0], relax, threshold=4.0, relaxed=False, may_end=True)[0] == [END_THRESHOLD]
    # the "left" gate asks only that the relaxed evaluation left the source class (THROUGH counts)
    left = StageRule.make(relax_gate="left", plateau_window=1)
    assert _play([5.0, 5.0], left, in_target=False, class_ok=True, relaxed=True)[0] == [END_NONE, END_PLATEAU]
    assert _play([5.0, 5.0], left, in_target=True, class_ok=False, relaxed=True)[0] == [END_NONE, END_NONE]


def test_relax_return_off_gates_the_relaxed_plateau_by_the_class_alone():
    both = StageRule.make(relax_gate="target", plateau_window=1)
    class_only = StageRule.make(relax_gate="target", plateau_window=1, relax_return=False)
    assert bool(both.relax_return) and not bool(class_only.relax_return)
    # best 5 below the relaxed threshold 6: the default waits (here for the cap), the class-only gate does not
    assert _play([5.0, 5.0], both, threshold=6.0, relaxed=True, cap=128)[0] == [END_NONE, END_CAP]
    assert _play([5.0, 5.0], class_only, threshold=6.0, relaxed=True, cap=128)[0] == [END_NONE, END_PLATEAU]
    # it is still a gate, never an end by threshold, and the class still counts
    assert _play([7.0, 7.0], class_only, threshold=6.0, relaxed=True)[0] == [END_NONE, END_PLATEAU]
    assert _play([5.0, 5.0], class_only, threshold=6.0, relaxed=True, in_target=False)[0] == [END_NONE, END_NONE]
    with pytest.raises(TypeError, match="relax_return"):
        StageRule.make(relax_return="off")


def test_relax_streak_asks_for_evaluations_in_a_row_in_the_target_class():
    seq = [True, False, True, True, True]
    touch = StageRule.make(relax_gate="target", plateau_window=1)
    held = StageRule.make(relax_gate="target", plateau_window=1, relax_streak=3)
    assert _play([5.0] * 5, touch, in_target=seq, relaxed=True)[0] == [END_NONE, END_NONE] + [END_PLATEAU] * 3
    reasons, _, prog = _play([5.0] * 5, held, in_target=seq, relaxed=True)
    assert reasons == [END_NONE] * 4 + [END_PLATEAU] and int(prog.in_target_streak) == 3
    assert _play([5.0] * 5, held, in_target=seq, relaxed=False)[0][1:] == [END_PLATEAU] * 4  # relaxed stage only
    with pytest.raises(ValueError, match="relax_streak"):
        StageRule.make(relax_streak=-1)


def test_rollback_after_n_evaluations_below_best_minus_drop():
    rule = StageRule.make(rollback_window=2, rollback_drop=0.1, scale=100.0)  # Δ = 10
    _, rb, prog = _play([50.0, 45.0, 39.0, 30.0, 20.0, 10.0], rule)
    assert rb == [False, False, False, True, False, True]  # 2 in a row below 40, counter restarts after one
    assert float(prog.best_return) == 50.0
    assert not any(_play([50.0, 30.0, 20.0], StageRule.make(rollback_drop=0.1, scale=100.0))[1])  # N = 0: off


def test_rule_validation_and_presets():
    with pytest.raises(ValueError, match="plateau_window"):
        StageRule.make(plateau_window=-1)
    with pytest.raises(ValueError, match="plateau_delta"):
        StageRule.make(plateau_delta=-0.1)
    with pytest.raises(ValueError, match="relax_gate must be one of"):
        StageRule.make(relax_gate="through")
    with pytest.raises(ValueError, match="plateau_watch must be one of"):
        StageRule.make(plateau_watch="target")
    old = StageRule.threshold_only()
    assert int(old.plateau_window) == 0 and not bool(old.from_best) and int(old.stage_gate) == STAGE_GATES["left"]
    assert int(StageRule.online().plateau_window) > 0 and bool(StageRule.online().from_best)
    with pytest.raises(ValueError, match="caps"):
        ej.curriculum.single(ENV.default_params()).with_caps([-1])
