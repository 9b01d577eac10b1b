"""The record store under faults: a torn last line, a record written twice, two sweeps on one output directory."""

import json
import subprocess
import sys

import pytest

from experiments import sweep
from experiments.store import Locked, OutLock, ResultStore


def test_a_torn_last_line_does_not_swallow_the_next_record(tmp_path):
    store = ResultStore(tmp_path / "results.jsonl")
    store.append([{"run_id": "a", "x": 1}])
    with store.path.open("a") as fh:  # a crash mid-write: half a record, no newline
        fh.write('{"run_id": "b", "x"')
    assert [r["run_id"] for r in store.load()] == ["a"] and store.torn == [2]
    store.append([{"run_id": "b", "x": 2}, {"run_id": "c", "x": 3}])  # the rerun's records
    assert [r["run_id"] for r in store.load()] == ["a", "b", "c"] and store.torn == [2]
    assert store.path.read_text().splitlines()[2] == json.dumps({"run_id": "b", "x": 2})


def test_a_run_recorded_twice_counts_once(tmp_path):
    store = ResultStore(tmp_path / "results.jsonl")
    store.append([{"run_id": "a", "x": 1}, {"run_id": "b", "x": 2}])
    store.append([{"run_id": "a", "x": 9}])  # e.g. two sweeps that both finished run a
    assert [(r["run_id"], r["x"]) for r in store.load()] == [("a", 1), ("b", 2)]
    assert store.finished() == {"a", "b"}


def test_a_second_sweep_on_the_same_out_is_refused_with_the_holders_pid(tmp_path, capsys):
    held = OutLock(tmp_path).acquire()
    try:
        # another process: the lock is per open file, so a child process sees it held
        code = ("import sys; from experiments.store import OutLock, Locked\n"
                f"try:\n    OutLock({str(tmp_path)!r}).acquire()\nexcept Locked as e:\n    print(e); sys.exit(3)")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert out.returncode == 3 and f"pid {held.path.read_text()}" in out.stdout
        with pytest.raises(SystemExit) as exc:  # the sweep itself: exit 2 and one line, before any work
            sweep.main(["nav1", "--quick", "--methods", "random", "--sizes", "1", "--out", str(tmp_path),
                        "--cache-dir", str(tmp_path / "cache")])
        assert exc.value.code == 2
        assert "is in use by another sweep (pid" in capsys.readouterr().err
    finally:
        held.release()
    OutLock(tmp_path).acquire().release()  # free again once the holder lets go
    with pytest.raises(Locked):
        a = OutLock(tmp_path).acquire()
        try:
            OutLock(tmp_path).acquire()
        finally:
            a.release()


def test_duplicate_methods_run_once():
    args = sweep.parse_args(["nav1", "--methods", "random", "random", "finetune"])
    assert sweep.resolve(args, sweep.table_def("nav1")).methods == ["random", "finetune"]
