"""The README's "Results at a glance" is generated from the committed summaries, verdicts included."""

import json

from experiments.report import glance


def test_the_readme_results_block_is_current():
    assert glance.main(["--check"]) == 0, "run python -m experiments.report.glance"


def test_a_row_shows_the_computed_verdict_or_says_there_is_none(tmp_path):
    summary = {"table": "nav1", "protocol": "online", "seeds": 10, "commit": "abc1234", "columns": ["7"],
               "methods": ["ours", "finetune"],
               "cells": {"ours": {"7": {"n": 10, "successes": 7, "mean_k": 50.0}},
                         "finetune": {"7": {"n": 10, "successes": 4, "mean_k": 150.0}}}}
    (tmp_path / "t_summary.json").write_text(json.dumps(summary))
    block = glance.render(tmp_path)
    assert "ours 7/10 [0.40–0.89]" in block and "finetune 4/10 [0.17–0.69]" in block  # Wilson 95 %
    assert "none computed" in block and "report.check t" in block
    summary["verdict"] = {"verdict_lines": ["7: Ours faster than Fine-tune (log-rank p = 0.01)"]}
    (tmp_path / "t_summary.json").write_text(json.dumps(summary))
    assert "Ours faster than Fine-tune" in glance.render(tmp_path) and "none computed" not in glance.render(tmp_path)
    try:
        glance.updated("no markers here", block)
    except ValueError as e:
        assert "results block" in str(e)
    else:
        raise AssertionError("a README without markers must be refused")
