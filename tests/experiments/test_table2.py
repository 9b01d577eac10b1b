"""Table 2's definition and `python -m experiments.sweep nav2 --quick` with every method (jit smoke)."""

import json
from pathlib import Path

import pytest

from experiments import sweep, table2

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
    plan = table2.TABLE.plan(("LL", "RR"), "ours", 300_000, 0)
    assert plan.values == table2.FORWARD and plan.rows == 17  # the reference grew the upper barrier first here
    auto = table2.TABLE.plan(("LL", "RR"), "ours-auto-reward", 300_000, 0)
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
    # with 512 steps the relaxed stage cannot converge: auto-barrier stops in its first phase and says why
    assert "relaxed stage did not converge" in ours["ours-auto-barrier"]["stopped"]
    assert ours["ours-auto-barrier"]["budget"] == 512 and ours["ours-auto-barrier"]["failed"] is False
    table = Path(summary["figures"][0]).parent / "table.md"
    text = table.read_text()
    assert "| Ours: barrier (forward) |" in text and "48.1 ± 13.2 ^plbf" in text
    assert Path(summary["figures"][1]).stat().st_size > 10_000  # the trajectories figure
