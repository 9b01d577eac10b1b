"""Table 2's definition and `python -m experiments.sweep nav2 --quick` with every method (jit smoke)."""

import json
from pathlib import Path

import numpy as np
import pytest

from experiments import sweep

from experiments.tables import table2

NAV2_METHODS = ["ours", "ours-forward", "ours-backward", "ours-reward", "ours-auto-reward", "pnn", "l2sp", "bss",
                "finetune", "random"]


def test_pairs_and_reference_schedules():
    assert len(table2.PAIRS) == 12 and len(table2.REFERENCE_SCHEDULE) == 12
    assert set(table2.REFERENCE_SCHEDULE) == set(table2.PAIRS)
    assert table2.TABLE.parse_column("LL-RL") == ("LL", "RL")
    assert table2.TABLE.parse_column("LL→RR") == ("LL", "RR")
    for bad in ("LL-LL", "LL", "XX-LR"):
        with pytest.raises(ValueError, match="SOURCE-TARGET"):
            table2.TABLE.parse_column(bad)
    plan = table2.TABLE.plan(("LL", "RR"), "paper", 300_000)
    assert plan.values == table2.FORWARD and plan.rows == 17  # the reference grew the upper barrier first here
    auto = table2.TABLE.plan(("LL", "RR"), "auto-reward", 300_000)
    assert auto.kind == "reward" and auto.values == (1.0,) and auto.stage_budget == 300_000 // auto.rows


def test_sweep_argument_errors():
    with pytest.raises(SystemExit):
        sweep.parse_args(["nav2", "--pairs", "LL-XX"])
    with pytest.raises(SystemExit):
        sweep.parse_args(["nav2", "--sizes", "7"])
    with pytest.raises(SystemExit):
        sweep.parse_args(["nav1", "--methods", "ours-forward"])  # a Navigation 2 schedule
    with pytest.raises(SystemExit):
        sweep.parse_args(["nav1", "--seeds", "0"])
    assert sweep.parse_args(["nav2", "--pairs", "table2"]).columns == list(table2.TABLE2_PAIRS)


@pytest.mark.slow  # ~1.7 min on 2 cores; every method's jit smoke runs in the Table 1 quick sweep
def test_quick_nav2_sweep_runs_every_method(tmp_path):
    summary = sweep.main(["nav2", "--quick", "--devices", "1", "--pairs", "LL-RR", "--seeds", "1", "--methods",
                          *NAV2_METHODS, "--curriculum", "auto-barrier", "--out", str(tmp_path / "out"),
                          "--cache-dir", str(tmp_path / "cache")])
    rows = [json.loads(line) for line in (tmp_path / "out" / "results.jsonl").read_text().splitlines()]
    assert {r["method"] for r in rows} == set(NAV2_METHODS) | {"ours-auto-barrier"}
    for r in rows:
        assert r["pair"] == "LL-RR" and r["target_class"] == [2, 2]
        assert all(len(c) == 2 for c in r["history"]["target_class"])  # a class per barrier
    ours = {r["method"]: r for r in rows}
    assert len(ours["ours-forward"]["stage_thresholds"]) == 17 and len(ours["ours-reward"]["stage_thresholds"]) == 8
    # with 512 steps the relaxed stage ends at its cap (one update) untrained: Algorithm 2 finds no separating
    # half, and auto-barrier stops after its first phase and says why
    assert "no half of the barrier separates" in ours["ours-auto-barrier"]["stopped"]
    assert ours["ours-auto-barrier"]["stage_end_reasons"][0] == "cap"
    assert ours["ours-auto-barrier"]["budget"] == 512 and ours["ours-auto-barrier"]["failed"] is False
    table = Path(summary["figures"][0]).parent / "table.md"
    text = table.read_text()
    assert "| Ours: barrier (forward) |" in text and "48.1 ± 13.2 ^plbf" in text
    figures = {Path(f).name: Path(f) for f in summary["figures"]}
    assert figures["trajectories.png"].stat().st_size > 10_000
    assert figures["stages.png"].stat().st_size > 10_000  # every Ours run's stages over env steps


def test_cli_rough_edges_are_one_line_errors(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    for argv, words in ((["nav1", "--budget", "10"], "less than one evaluation period"),
                        (["nav1", "--devices", "0"], "--devices must be >= 1"),
                        (["nav1", "--out", str(blocker / "out")], "not a directory"),
                        (["nav1", "--plateau-window", "-1"], "--plateau-window must be >= 0"),
                        (["nav1", "--protocol", "fixed"], "invalid choice")):
        with pytest.raises(SystemExit):
            sweep.parse_args(argv)
        assert words in capsys.readouterr().err


def test_reference_rows_carry_the_reference_bugs_in_reward_stages():
    env = table2.TABLE.make_env()
    target = table2.TABLE.target_task(env, ("LL", "RR"))
    plan = table2.TABLE.plan(("LL", "RR"), "reward", 300_000)
    from eieo_jax import curriculum

    cur = curriculum.reward_weight(target, plan.values, [3000.0] * (len(plan.values) + 1))
    ref = table2.TABLE.stage_rows(cur, ("LL", "RR"), plan, reference=True)
    np.testing.assert_array_equal(ref.stages.wall_penalty, [1000.0] + [0.0] * len(plan.values))
    np.testing.assert_array_equal(ref.stages.goal_bonus, [1000.0] + [0.0] * len(plan.values))
    lr = table2.TABLE.stage_rows(cur, ("LL", "LR"), plan, reference=True)  # LR/RL keep the goal bonus
    np.testing.assert_array_equal(lr.stages.goal_bonus, 1000.0)
    assert table2.TABLE.stage_rows(cur, ("LL", "RR"), plan) is cur  # clean by default
    assert table2.TABLE.reference_steps(4) == [300_000, 100_000, 100_000, 100_000]


def test_every_curriculum_method_names_a_schedule_kind_every_table_reads():
    from eieo_jax.methods import METHODS
    from experiments.sweep import table_def
    from experiments.tables.tabledef import schedule_kind

    kinds = {m.name: schedule_kind(m.name) for m in METHODS.values() if m.curriculum}
    assert kinds["ours"] == kinds["ours-head"] == "paper" and kinds["ours-backward"] == "backward"
    with pytest.raises(ValueError, match="no curriculum schedule"):
        schedule_kind("finetune")
    for name in ("nav1", "nav2", "lunar", "fetch", "feeding", "ant"):  # each table plans every method it lists
        table = table_def(name)
        for method in table.all_methods:
            if METHODS[method].curriculum:
                assert table.plan(table.columns[0], kinds[method], table.budget).rows >= 2, (name, method)
