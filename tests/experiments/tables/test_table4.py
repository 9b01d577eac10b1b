"""Table 4 (Fetch Reach) and Table 5's Feeding column as the sweep sees them: the pairs, the classes, the per-direction
Ours schedules (L→R one
step, R→L α 0.1 / 0.5 / 1), the threshold 10 on every task and the table's learner settings. Host-side only."""

import numpy as np
import pytest

from envs.core import LEFT, RIGHT
from experiments.pipeline import plan
from experiments import sweep
from experiments.tables import table4
from experiments.tables.table4 import TABLE
from experiments.tables.tabledef import TaskKey


def test_pairs_classes_and_thresholds():
    assert sweep.parse_args(["fetch"]).columns == [("L", "R"), ("R", "L")]
    assert TABLE.class_codes(("L", "R")) == ([RIGHT], [LEFT])
    names = sorted(t.name for t in TABLE.threshold_tasks(TABLE.columns, TABLE.methods))
    assert names == ["L", "R", "relaxed-L", "relaxed-R", "stage-L", "stage-R"]
    keys = (TaskKey(target="L"), TaskKey("relaxed", "R"), TaskKey("stage", "L"))
    assert {TABLE.paper_threshold(k) for k in keys} == {10.0}
    s = plan.resolve(sweep.parse_args(["fetch"]), TABLE)
    assert s.budget == 512_000 and s.seeds == 5
    with pytest.raises(ValueError, match="no fixed steps"):
        TABLE.reference_steps(2)


def test_ours_follows_the_papers_schedule_per_direction():
    env = TABLE.make_env()
    lr = TABLE.plan(("L", "R"), "paper", TABLE.budget)
    rl = TABLE.plan(("R", "L"), "paper", TABLE.budget)
    assert lr.threshold_names == ("relaxed-R", "R") and lr.rows == 2
    assert rl.threshold_names == ("relaxed-L", "stage-L", "stage-L", "L") and rl.rows == 4
    target = TABLE.target_task(env, ("R", "L"))
    assert float(target.homotopy) == 1.0  # L = +y
    cur = plan._curriculum(rl, target, [10.0] * 4)
    assert not np.any(cur.stages.barrier_mask[0]) and np.all(cur.stages.barrier_mask[1:])
    np.testing.assert_allclose(cur.stages.barrier_alpha[1:], table4.SCHEDULES[("R", "L")])
    assert not np.any(TABLE.task_of(env, TaskKey("relaxed", "L")).barrier_mask)
    assert TABLE.ppo_options["normalize_obs"] and TABLE.ppo_options["eval_every"] == table4.EVAL_EVERY


def test_feeding_column_one_stage_and_calibrated_threshold():
    from experiments.tables.table5_feeding import TABLE as FEEDING

    assert sweep.parse_args(["feeding"]).columns == [("Up", "Down")]
    assert FEEDING.class_codes(("Up", "Down")) == ([LEFT], [RIGHT])
    feeding_plan = FEEDING.plan(("Up", "Down"), "paper", FEEDING.budget)
    assert feeding_plan.threshold_names == ("relaxed-Down", "Down") and feeding_plan.rows == 2
    s = plan.resolve(sweep.parse_args(["feeding"]), FEEDING)
    assert s.calibrate and FEEDING.margin == 5.0
    env = FEEDING.make_env()
    assert not np.any(FEEDING.task_of(env, TaskKey("relaxed", "Down")).barrier_mask)
    assert float(FEEDING.target_task(env, ("Up", "Down")).homotopy) == -1.0


def test_fetch_observes_its_time_limit_and_does_not_bootstrap_it():
    assert TABLE.make_env().time_obs and TABLE.make_env().obs_size == 17
    assert TABLE.ppo_options["bootstrap_truncation"] is False
    try:
        sweep.parse_args(["fetch", "--env-option", "time_obs=False"])
        assert not TABLE.make_env().time_obs  # the reference's 16-dim observation, on request
    finally:
        TABLE.env_options = {}


def test_feeding_uses_its_reference_learner_and_the_flags_turn_it_off():
    from experiments.tables.table5_feeding import TABLE as FEEDING

    assert FEEDING.ppo_options["lr_decay"] and not FEEDING.ppo_options.get("normalize_reward", False)
    s = plan.resolve(sweep.parse_args(["feeding", "--lr-decay", "off", "--reward-norm", "off"]), FEEDING)
    assert s.learner == {"lr_decay": False, "normalize_reward": False}
    assert plan.resolve(sweep.parse_args(["feeding", "--eval-group", "8"]), FEEDING).learner == {"eval_group": 8}
    with pytest.raises(SystemExit):
        sweep.parse_args(["feeding", "--eval-group", "-1"])
    assert plan.resolve(sweep.parse_args(["nav1", "--reward-norm", "on"]), sweep.table_def("nav1")).learner == {
        "normalize_reward": True}
