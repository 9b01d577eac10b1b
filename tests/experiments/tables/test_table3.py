"""Table 3 (Lunar Lander) and the regulariser table as the sweep sees them: columns, schedules, tasks, CLI errors,
the merged appendix table. Host-side only (no training; the lander's jitted paths are tested in tests/envs)."""

import numpy as np
import pytest

from envs.core import LEFT, RIGHT
from experiments.pipeline import execute, plan
from experiments.tables import regularisers, table3
from experiments import sweep
from experiments.tables.table3 import TABLE
from experiments.tables.tabledef import TaskKey


def test_pairs_classes_and_tasks():
    assert sweep.parse_args(["lunar"]).columns == [("L", "R"), ("R", "L")]
    assert sweep.parse_args(["lunar", "--pairs", "R-L"]).columns == [("R", "L")]
    for bad in (["lunar", "--pairs", "L-L"], ["lunar", "--sizes", "7"], ["lunar", "--methods", "ours-forward"]):
        with pytest.raises(SystemExit):
            sweep.parse_args(bad)
    assert TABLE.class_codes(("L", "R")) == ([RIGHT], [LEFT])
    assert [t.name for t in TABLE.threshold_tasks(TABLE.columns, TABLE.methods)] == ["L", "R", "relaxed-L", "relaxed-R"]
    assert all(TABLE.paper_threshold(k) == 250.0 for k in (TaskKey(target="L"), TaskKey("relaxed", "R")))


def test_the_curricula_relax_then_grow_the_obstacle_with_the_walls_on():
    env = TABLE.make_env()
    target = TABLE.target_task(env, ("L", "R"))
    assert float(target.homotopy) == -1.0 and bool(np.all(target.barrier_mask))
    relaxed = TABLE.task_of(env, TaskKey("relaxed", "R"))
    assert not np.any(relaxed.barrier_mask)  # no obstacle and no walls (the reference's HomotopyLunarLanderR)
    size_plan = TABLE.plan(("L", "R"), "paper", TABLE.budget)
    cur = plan._curriculum(size_plan, target, [250.0] * size_plan.rows)
    np.testing.assert_allclose(cur.stages.barrier_scale[1:], table3.SIZES)
    assert not np.any(cur.stages.barrier_mask[0]) and np.all(cur.stages.barrier_mask[1:])
    reward_plan = TABLE.plan(("R", "L"), "reward", TABLE.budget)
    cur = plan._curriculum(reward_plan, TABLE.target_task(env, ("R", "L")), [250.0] * reward_plan.rows)
    np.testing.assert_allclose(cur.stages.barrier_alpha[1:], table3.REWARD_WEIGHTS)
    np.testing.assert_allclose(cur.stages.barrier_scale, 1.0)
    with pytest.raises(ValueError, match="no 'forward' schedule"):
        TABLE.plan(("L", "R"), "forward", TABLE.budget)


def test_settings_follow_the_reference_learner():
    s = plan.resolve(sweep.parse_args(["lunar"]), TABLE)
    assert (s.seeds, s.budget, s.src_budget) == (10, 300_000, 300_000)
    assert TABLE.ppo_options == {"eval_episodes": 2, "eval_every": 20}
    quick = plan.resolve(sweep.parse_args(["lunar", "--quick"]), TABLE)
    assert quick.budget >= 128 * 20  # at least one evaluation period


def test_regulariser_table_merges_its_parts():
    summaries = {
        "lunar": {"columns": ["L-R", "R-L"], "cells": {"deeper": {"L-R": {"text": "100.0 ± 5.0"}}}},
        "nav1": {"columns": ["7"], "cells": {"deeper": {"7": {"text": "> 256 (0/5)"}}}},
    }
    md = regularisers.merged_markdown(summaries, ["deeper", "dropout"])
    assert "| deeper | 100.0 ± 5.0 | – | > 256 (0/5) |" in md
    assert "| dropout | – | – | – |" in md
    args, rest = regularisers.parse_args(["--seeds", "2", "--budget", "1000"])
    assert args.seeds == 2 and rest == ["--budget", "1000"]
    with pytest.raises(SystemExit):
        regularisers.parse_args(["--seeds", "0"])


def test_reuse_copies_only_wanted_unrecorded_runs(tmp_path):
    from experiments.pipeline.store import ResultStore

    other = ResultStore(tmp_path / "a" / "results.jsonl")
    other.append([{"run_id": "x", "v": 1}, {"run_id": "y", "v": 2}, {"run_id": "z", "v": 3}])
    mine = ResultStore(tmp_path / "b" / "results.jsonl")
    mine.append([{"run_id": "y", "v": 20}])
    logs = []
    n = execute.reuse_records(mine, [tmp_path / "a"], ["x", "y"], logs.append)
    assert n == 1 and {r["run_id"]: r["v"] for r in mine.load()} == {"y": 20, "x": 1}
    assert mine.load()[-1]["reused_from"] == str(tmp_path / "a") and logs


def test_schema_1_names_the_stage_rule_in_its_first_form():
    """The one-time migration rebuilds schema-1 run ids, which carried the stage rule as it first was (four booleans
    where the rule now has three named gates; ``relax_left`` and ``relax_streak`` left out at their older
    behaviour). The texts below are those the code made before the gates were renamed (fad2ef2)."""
    from eieo_jax.curriculum import StageRule
    from experiments.pipeline import runkey_v1

    assert runkey_v1.rule_text(StageRule.online(scale=50.0)) == (
        '{"from_best": true, "plateau_delta": 0.009999999776482582, "plateau_window": 20, "relax_class": true, '
        '"rollback_drop": 0.25, "rollback_window": 0, "scale": 50.0, "stage_class": false, "watch_target": false}')
    assert runkey_v1.rule_text(StageRule.threshold_only(scale=3000.0, plateau_watch="stage+target")) == (
        '{"from_best": false, "plateau_delta": 0.0, "plateau_window": 0, "relax_class": false, "rollback_drop": 0.0, '
        '"rollback_window": 0, "scale": 3000.0, "stage_class": true, "watch_target": true}')
    assert runkey_v1.rule_text(StageRule.reference(scale=60.0, relax_gate="left", relax_streak=3)) == (
        '{"from_best": true, "plateau_delta": 0.0, "plateau_window": 0, "relax_class": true, "relax_left": true, '
        '"relax_streak": 3, "rollback_drop": 0.0, "rollback_window": 0, "scale": 60.0, "stage_class": false, '
        '"watch_target": false}')
