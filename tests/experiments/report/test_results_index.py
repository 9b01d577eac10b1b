"""The committed snapshot index (experiments/results/README.md) is what the snapshots' summaries give."""

import json

from experiments.report import index


def test_the_committed_index_is_current():
    assert index.main(["--check"]) == 0, "run python -m experiments.report.index"


def test_the_index_shows_every_cell_and_sanity_verdict(tmp_path):
    summary = {"table": "fetch", "protocol": "online", "seeds": 2, "budget": 1000, "columns": ["L-R"],
               "methods": ["ours", "random"], "command": "python -m experiments.sweep fetch", "commit": "abc1234",
               "wall_time_s": 120.0, "cells": {"ours": {"L-R": {"text": "> 1 (0/2)"}}},
               "sanity": {"L-R": {"zero": {"return": -3.9, "success": False},
                                  "uniform": {"return": 11.0, "success": True}}}}
    (tmp_path / "t4_summary.json").write_text(json.dumps(summary))
    (tmp_path / "t4.md").write_text("> **Stale (labelled today):** the learner changed.\n\n<!-- generated -->\n")
    text = index.render(tmp_path)
    assert "## [t4](t4.md)" in text and "`python -m experiments.sweep fetch`" in text and "2.0 min" in text
    assert "| ours | > 1 (0/2) |" in text and "| random | – |" in text  # a missing cell is a dash
    assert "zero -3.90 (fails)" in text and "uniform 11.00 (PASSES)" in text
    assert "*Stale (labelled today)*" in text


def test_the_benchmark_page_is_current_and_shows_each_file(tmp_path, monkeypatch):
    from experiments.report import bench_index

    assert bench_index.main(["--check"]) == 0, "run python -m experiments.report.bench_index"
    (tmp_path / "bench_x_abc1234.json").write_text(json.dumps(
        {"benchmark": "ppo", "argv": {"runs": [8], "out": "x.json"}, "table": "| a |\n|---|\n| 1 |",
         "machine": {"backend": "cpu", "devices": ["d0", "d1"], "cpu_count": 2, "jax": "0.9.2"}}))
    monkeypatch.setattr(bench_index, "BENCH", tmp_path)
    page = bench_index.render("# Benchmarks\n\nprose\n")
    assert page.startswith("# Benchmarks\n\nprose\n") and "#### bench_x_abc1234.json" in page
    assert "commit abc1234" in page and "`runs=[8]`" in page and "out=" not in page and "| 1 |" in page
    assert bench_index.render(page) == page  # the section is replaced, not appended again
