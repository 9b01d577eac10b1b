"""The committed snapshot index (experiments/results/README.md) is what the snapshots' summaries give."""

import json

from experiments.results import index


def test_the_committed_index_is_current():
    assert index.main(["--check"]) == 0, "run python -m experiments.results.index"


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
