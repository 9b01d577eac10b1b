"""`python -m experiments.sweep nav1 --quick`: every method end to end, resume after a crash, the notebook."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from experiments import sweep
from experiments.pipeline import runner
from experiments.pipeline.runner import Interrupted
from experiments.report import scoring
from tests.experiments import notebook_runner

ALL_METHODS = ["ours", "pnn", "l2sp", "bss", "finetune", "random", "entropy", "deeper", "dropout", "ours-auto-reward"]
ROOT = Path(__file__).resolve().parents[2]


def _quick(out, cache, methods, sizes=("1", "7"), extra=()):
    return sweep.main(["nav1", "--quick", "--devices", "1", "--methods", *methods, "--sizes", *sizes,
                       "--out", str(out), "--cache-dir", str(cache), *extra])


def _records(out):
    rows = [json.loads(line) for line in (Path(out) / "results.jsonl").read_text().splitlines()]
    for r in rows:
        r.pop("wall_time_s")
    return sorted(rows, key=lambda r: r["run_id"])


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


#: the default suite's end-to-end sweep: every method whose network grows from the source's 64×64 MLP (one source
#: phase); the deeper and dropout networks need their own sources (two more phases and programs, ~1.5 min of
#: compiles on 2 cores), so the sweep runs them only in the slow test below; their trainer-level smoke tests are in
#: test_ppo
FAST_METHODS = [m for m in ALL_METHODS if m not in ("deeper", "dropout")]
#: the sweep's options both end-to-end tests share: the resume test's sources, thresholds and its three groups'
#: programs (Ours and its automatic curriculum, BSS, PNN: each group the same methods and run count as in the
#: every-method sweep) are then the ones the every-method sweep cached and compiled in this process
#: (``runner._programs``), so it compiles nothing when it runs after that test
SHARED = ("--sources", "2", "--source-candidates", "2")


def _check_quick_sweep(tmp_path, cache, methods, sizes):
    # two sources per column (two candidates, one vmapped program): seed i transfers from source i mod 2
    summary = _quick(tmp_path, cache, methods, sizes=sizes, extra=(*SHARED, "--tracking", str(tmp_path / "tb")))
    records = _records(tmp_path)
    _check_tracking(tmp_path / "tb", records)
    assert len(records) == len(methods) * len(sizes) * 2  # methods x sizes x seeds
    assert {r["method"] for r in records} == set(methods)
    for r in records:
        assert len(r["history"]["steps"]) == 5 and r["history"]["steps"][-1] == 512
        assert r["failed"] is False
    ours7 = [r for r in records if r["method"] == "ours" and r["size"] == 7]
    assert ours7 and all(len(r["stage_thresholds"]) == 3 for r in ours7)  # relaxed, size 4, size 7
    table = (tmp_path / "table.md").read_text()
    for m in set(methods) - {"ours-auto-reward"}:
        assert f"| {scoring.LABELS[m]} |" in table
    assert "112.3 ± 111.3" in table  # the paper's numbers beside ours (Ours, size 7)
    assert (tmp_path / "table.tex").exists()
    assert (tmp_path / "learning_curves.png").stat().st_size > 10_000
    assert (tmp_path / "trajectories.png").stat().st_size > 10_000
    assert summary["n_records"] == len(records)
    # the report step above the pipeline (experiments.sweep.report_table): summary.json, wall time, throughput, log
    assert json.loads((tmp_path / "summary.json").read_text()) == json.loads(json.dumps(summary))
    assert summary["wall_time_s"] > 0 and summary["throughput"]["runs_trained"] == len(records)
    log = (tmp_path / "sweep.log").read_text()
    assert "throughput (all-in):" in log and "== done in" in log
    for r in records:
        if r["method"] in ("random", "ours-auto-reward") or r["source"] is None:
            continue
        assert r["source_index"] == r["seed"] % 2 and r["source"].endswith(f"/s{r['seed'] % 2}")
    assert "**Per source**" in table and "source 1" in table
    assert all(len(v) == 2 for v in summary["sources"].values())  # both sources, with their checks
    assert all("pinned" in src["check"] for v in summary["sources"].values() for src in v)
    # a rerun of the same command skips every finished run
    again = _quick(tmp_path, cache, methods, sizes=sizes, extra=SHARED)
    assert again["n_records"] == len(records) and _records(tmp_path) == records
    assert again["throughput"]["runs_trained"] == 0


def _check_tracking(logdir, records):
    """``--tracking DIR``: every run's evaluations in TensorBoard's event files, read back by TensorBoard's own
    reader, at the record's steps and with its returns."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (events,) = list(logdir.glob("events.out.tfevents.*"))
    acc = EventAccumulator(str(events), size_guidance={"scalars": 0})
    acc.Reload()
    for r in records:
        got = acc.Scalars(f"{r['run_id']}/target_return")
        assert [e.step for e in got] == r["history"]["steps"]
        assert [e.value for e in got] == pytest.approx(r["history"]["target_return"], rel=1e-5)


def test_quick_sweep_runs_every_mlp_method(tmp_path, cache):
    _check_quick_sweep(tmp_path, cache, FAST_METHODS, sizes=("7",))


@pytest.mark.slow  # ~4.5 min on 2 cores: two sizes and the deeper / dropout sources and programs
def test_quick_sweep_runs_every_method(tmp_path, cache):
    _check_quick_sweep(tmp_path, cache, ALL_METHODS, sizes=("1", "7"))


def test_resume_after_a_crash_gives_the_same_records(tmp_path, cache):
    methods = ["ours", "ours-auto-reward", "bss", "pnn"]
    _quick(tmp_path / "whole", cache, methods, sizes=("7",), extra=SHARED)
    # crash in the third group (pnn), after the first two (ours and its automatic curriculum; bss) were recorded
    with pytest.raises(Interrupted):
        _quick(tmp_path / "crashed", cache, methods, sizes=("7",), extra=[*SHARED, "--crash-after-chunks", "4"])
    partial = _records(tmp_path / "crashed")
    assert {r["method"] for r in partial} == {"ours", "ours-auto-reward", "bss"}
    assert [p for p in (tmp_path / "crashed" / "checkpoints").glob("pnn-*") if p.is_dir()]  # mid-group checkpoint kept
    _quick(tmp_path / "crashed", cache, methods, sizes=("7",), extra=SHARED)
    assert _records(tmp_path / "crashed") == _records(tmp_path / "whole")
    assert "resumed from" in (tmp_path / "crashed" / "sweep.log").read_text()


def test_help_lists_tables_and_methods():
    out = subprocess.run([sys.executable, "-m", "experiments.sweep", "--help"], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout
    assert "nav1" in out and "Table 1" in out
    for m in ALL_METHODS:
        assert m in out


def test_bad_method_is_a_clear_error():
    with pytest.raises(SystemExit):
        sweep.parse_args(["nav1", "--methods", "magic"])


def test_quickstart_notebook_executes():
    nb = notebook_runner.execute("quickstart.ipynb", {"EIEO_QUICKSTART_STEPS": "256"})
    assert "steps to threshold" in notebook_runner.text_of(nb)
    assert notebook_runner.has_figure(nb)


def test_split_batches_share_one_padded_size():
    batches, size = runner.split_batches(list(range(160)), 64, 2)
    assert size == 54 and [len(b) for b in batches] == [54, 54, 52]
    assert sum(batches, []) == list(range(160))
    batches, size = runner.split_batches(list(range(5)), 64, 2)
    assert size == 6 and [len(b) for b in batches] == [5]
    assert runner.split_batches([], 64, 2) == ([], 0)


@pytest.mark.slow  # two more quick sweeps; the pool itself is tested by default in test_pool.py
def test_stop_at_success_pools_give_the_same_steps_to_threshold(tmp_path, cache):
    plain = _records_by_id(_quick_dir(tmp_path / "plain", cache, []))
    # as many slots as runs: the plain batch's compiled program is reused (the queue itself is tested in test_pool)
    pooled = _records_by_id(_quick_dir(tmp_path / "pool", cache, ["--stop-at-success", "--max-batch", "6"]))
    assert plain.keys() == pooled.keys()
    for rid, r in pooled.items():
        assert r["solved_at"] == plain[rid]["solved_at"] and "stopped_early" in r
        n = len(r["history"]["steps"])
        assert r["history"]["steps"] == plain[rid]["history"]["steps"][:n]


def _quick_dir(out, cache, extra):
    _quick(out, cache, ["finetune", "random"], sizes=("1",), extra=["--seeds", "3", "--no-plots", *extra])
    return out


def _records_by_id(out):
    return {r["run_id"]: r for r in _records(out)}
