"""The compact per-run file: outcome as time-to-event data by the tables' own rule, deterministic small bytes."""

import gzip
import json

import numpy as np

from experiments.report import runs, scoring


def _record(method="ours", seed=0, rets=(0.0, 10.0, 61.0, 70.0), budget=384, failed=False, classes=None,
            source_index=0, **extra):
    """A record with the keys ``experiments.pipeline.runner._record`` writes (a few of its fields left out)."""
    n = len(rets)
    steps = [budget * i // (n - 1) for i in range(n)]
    return {
        "run_id": f"nav1/1/{method}/s{seed}/{budget}/0123456789abcdef", "table": "nav1", "size": 1.0, "column": "1",
        "method": method, "seed": seed, "threshold": 60.0, "target_class": [2], "success_rule": "return+class",
        "protocol": "online", "source": None if source_index is None else f"feedbeef/s{source_index}",
        "source_index": source_index, "group": "mlp-all", "config": "PPOConfig(...)", "env": "Navigation1()",
        "budget": budget, "solved_at": None, "best_return": max(r for r in rets if r is not None),
        "final_stage": 1, "failed": failed, "failure_reason": "non-finite loss" if failed else None,
        "wall_time_s": 1.0,
        "history": {"steps": steps, "target_return": list(rets), "target_collided": [False] * n,
                    "target_class": list(classes) if classes else [2] * n, "stage": [1] * n,
                    "stage_return": list(rets), "stage_class": [2] * n, "inserted": [], "end_reason": [0] * n,
                    "rolled_back": []},
        "trajectories": {"final": [[1.0, 2.0]] * 50},
        **extra,
    }


def test_compact_outcome_and_censoring():
    ok = runs.compact(_record())
    assert ok["success"] and ok["event"] and ok["time"] == 256 and not ok["diverged"]
    assert ok["source"] == "feedbeef/s0" and ok["source_index"] == 0 and ok["class_fraction"] is None
    never = runs.compact(_record(rets=(0.0, 1.0, 2.0, 3.0)))
    assert not never["event"] and never["time"] == 384  # censored at the budget
    wrong_class = runs.compact(_record(classes=[2, 2, 1, 1]))
    assert not wrong_class["event"]  # the return is reached, but not in the target class
    diverged = runs.compact(_record(failed=True))
    assert diverged["diverged"] and not diverged["event"] and diverged["time"] == 384  # its last evaluation
    stopped = runs.compact(_record(rets=(0.0, 1.0, None), failed=True, stopped_early=True, steps_spent=192))
    assert not stopped["event"] and stopped["time"] == 192 and stopped["stopped_early"]
    assert runs.compact(_record(class_fraction=0.123456))["class_fraction"] == 0.1235


def test_compact_agrees_with_the_tables_scoring():
    recs = [_record(seed=0), _record(seed=1, rets=(0.0, 1.0, 2.0, 3.0)), _record(seed=2, failed=True),
            _record(seed=3, rets=(0.0, 60.0, 1.0, 1.0)), _record(seed=4, classes=[2, 2, 1, 1])]
    cell = scoring.cell(recs, lambda r: r["threshold"])
    rows = [runs.compact(r) for r in recs]
    assert sum(r["event"] for r in rows) == cell.successes == 2
    np.testing.assert_array_equal([r["time"] if r["event"] else r["budget"] for r in rows], cell.scores)


def test_curve_is_subsampled_keeps_the_ends_and_the_first_success():
    rets = [i / 10 for i in range(200)]
    rets[137] = 99.0  # the only success, off the even grid
    rec = _record(rets=rets, budget=200 * 128)
    rec["threshold"] = 90.0
    c = runs.compact(rec)
    steps = rec["history"]["steps"]
    assert len(c["curve"]["steps"]) <= runs.CURVE_POINTS
    assert c["curve"]["steps"][0] == 0 and c["curve"]["steps"][-1] == steps[-1]
    assert steps[137] in c["curve"]["steps"] and c["time"] == steps[137]
    k = c["curve"]["steps"].index(steps[137])
    assert c["curve"]["return"][k] == 99.0 and c["curve"]["best"][k] == 99.0
    assert c["curve"]["best"][-1] == 99.0  # the running best of the full history
    short = runs.compact(_record(rets=(None, 1.23456789, None)))
    assert short["curve"] == {"steps": [0, 192, 384], "return": [None, 1.235, None], "best": [None, 1.235, 1.235]}


def test_write_read_round_trip_deterministic_and_small(tmp_path):
    rets = list(np.linspace(-50, 70, 150))
    recs = [_record(seed=s, rets=rets, budget=300_032, source_index=s % 2) for s in range(10)]
    recs += [_record("random", seed=s, rets=rets[::-1], budget=300_032, source_index=None) for s in range(10)]
    for r, i in zip(recs, range(len(recs))):
        r["run_id"] = r["run_id"].replace("0123456789abcdef", f"{i:016x}")
    a = runs.write_runs(tmp_path / "a" / "runs.jsonl.gz", recs)
    b = runs.write_runs(tmp_path / "b.jsonl.gz", recs[::-1])
    assert a.read_bytes() == b.read_bytes()  # sorted by run id, gzip mtime 0
    back = runs.read_runs(a)
    assert back == sorted((runs.compact(r) for r in recs), key=lambda r: r["run_id"])
    assert list(back[0]) == list(runs.KEYS)
    assert a.stat().st_size / len(recs) < 2048
    assert runs.write_runs(tmp_path / "c.jsonl.gz", back).read_bytes() == a.read_bytes()  # compact passes through
    with gzip.open(a, "rt") as f:
        assert all(json.loads(line)["run_id"] for line in f)
    full = tmp_path / "results.jsonl"
    full.write_text("".join(json.dumps(r) + "\n" for r in recs))
    assert sorted(runs.load(full), key=lambda r: r["run_id"]) == runs.load(a)
