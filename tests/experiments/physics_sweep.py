"""The end-to-end check of an MJX table's smallest sweep, shared by ``test_sweep_lunar.py`` and
``test_sweep_ant.py`` (two files, so that pytest-xdist's ``--dist loadfile`` can give them to two workers).

The sweep runs in this process like a user's (``sweep.main``): one Random run on one device at ``--quick``'s budget
(Random needs no source, so no source phase compiles), through its table, its sanity rows, the trajectories of its
initial and final policies, its verdict and its figures. The MJX lander and Ant crashed there while the default
suite passed (``envs/mjx_base.py``'s substep replay served a program traced inside ``shard_map`` to the plain-jit
trajectory program, d26a74a..22b7fd6); these tests are the guard: with that fix reverted the lander's fails with
the crash's ``ValueError: Mesh for all inputs should be equal`` (checked 2026-12-25).

They are marked ``sweeps``, out of the default suite: their compiles (about 1.5 min for the lander, 3.5 min for
the Ant on the 2-core CPU) do not fit in its 10 minutes; ``make test-sweeps`` runs them and CI runs it after
``make test``."""

import json
from pathlib import Path

import numpy as np

from experiments import sweep


def run_smallest_sweep(tmp_path: Path, table: str, *extra: str) -> tuple[dict, list[dict]]:
    """``sweep <table> --quick --methods random --seeds 1 --devices 1 <extra>`` into ``tmp_path``: its summary and
    records."""
    out = tmp_path / "out"
    summary = sweep.main([table, "--quick", "--devices", "1", "--methods", "random", "--seeds", "1", *extra,
                          "--out", str(out), "--cache-dir", str(tmp_path / "cache")])
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    return summary, records


def check_smallest_sweep(tmp_path: Path, summary: dict, records: list[dict], column: str, classes,
                         figures=("learning_curves.png", "survival.png")):
    """What every table's sweep must give: one finished record with its trajectories (``[T, d]`` per policy: the
    lander's x, y; the Ant's hip angle), a table with the run's cell, sanity rows, a verdict line, and ``figures``
    on disk."""
    out = tmp_path / "out"
    (record,) = records
    assert record["method"] == "random" and record["column"] == column and record["failed"] is False
    history = record["history"]
    assert history["steps"][0] == 0 and history["steps"][-1] == record["budget"] > 0
    assert np.all(np.isfinite(history["target_return"]))
    assert all(0.0 <= f <= 1.0 for f in history["target_class_fraction"])
    for name in ("initial", "final"):  # the step that crashed: the plain-jit trajectory program
        xy = np.asarray(record["trajectories"][name], dtype=float)
        assert xy.ndim == 2 and xy.shape[0] > 1 and np.isfinite(xy[0]).all()

    table = (out / "table.md").read_text()
    assert "Random" in table and "**Sanity**" in table and "Verdict (log-rank" in table
    assert summary["n_records"] == 1 and summary["cells"]["random"][column]["n"] == 1
    assert {"zero", "uniform"} <= set(summary["sanity"][column])  # the Ant adds its PD stand
    assert all(row["class"] in classes for row in summary["sanity"][column].values())
    (line,) = summary["verdict"]["verdict_lines"]
    assert line.endswith("1 seeds: no difference can be shown")
    for name in figures:
        figure = out / name
        assert str(figure) in summary["figures"] and figure.stat().st_size > 5_000
