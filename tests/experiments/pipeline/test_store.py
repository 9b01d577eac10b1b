"""The record store under faults: a torn last line, a record written twice, two sweeps on one output directory; and
no record served under an id whose method has changed."""

import dataclasses
import json
import os
import subprocess
import sys

import jax
import pytest

import eieo_jax as ej
from experiments.pipeline import execute, plan, sources

from experiments import sweep
from experiments.pipeline.store import Locked, OutLock, ResultStore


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
    import jax

    jax.devices()  # as in the whole suite: JAX is up (with one device) before the sweep starts
    held = OutLock(tmp_path).acquire()
    try:
        # another process: the lock is per open file, so a child process sees it held
        code = ("import sys; from experiments.pipeline.store import OutLock, Locked\n"
                f"try:\n    OutLock({str(tmp_path)!r}).acquire()\nexcept Locked as e:\n    print(e); sys.exit(3)")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert out.returncode == 3 and f"pid {held.path.read_text()}" in out.stdout
        with pytest.raises(SystemExit) as exc:  # the sweep itself: exit 2 and one line, before any work
            sweep.main(["nav1", "--quick", "--devices", "1", "--methods", "random", "--sizes", "1",
                        "--out", str(tmp_path), "--cache-dir", str(tmp_path / "cache")])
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
    assert plan.resolve(args, sweep.table_def("nav1")).methods == ["random", "finetune"]


BAD_INPUTS = [(["nav1", *extra], message) for extra, message in [
    (["--hp", "learning_rate=nan"], "learning_rate=nan is out of range"),
    (["--hp", "learning_rate=-1"], "learning_rate=-1 is out of range"),
    (["--hp", "gamma=2"], "gamma=2 is out of range"),
    (["--hp", "ent_coef=inf"], "ent_coef=inf is out of range"),
    (["--hp", "reward_scale=0"], "reward_scale=0 is out of range"),
    (["--budget", "100000000000000"], "exceeds the step counters' range"),
    (["--sizes", "inf"], "a barrier size must be in (0, 50)"),
    (["--sizes", "seven"], "a barrier size is a number"),
    (["--reuse", "/nonexistent"], "no results.jsonl there"),
    (["--distributed", "localhost:notaport,2,0"], "HOST:PORT,N,I"),
    (["--distributed", "foo"], "HOST:PORT,N,I"),
    (["--distributed", "localhost:12355,2,2"], "process index I = 2 must be in [0, N = 2)"),
    (["--sources", "0"], "--sources must be >= 1"),
    (["--relax-streak", "-1"], "--relax-streak must be >= 0"),
]] + [
    (["fetch", "--env-option", "nonsense=1"], "fetch has no such option; it takes"),
    (["fetch", "--env-option", "wall_blocks=bogus"], "wall_blocks must be one of"),
    (["lunar", "--budget", "256"], "less than one evaluation period of table lunar's PPO (2560 env steps)"),
    (["--quick", "regularisers"], "give its name first"),
]


@pytest.mark.parametrize("argv,message", BAD_INPUTS, ids=[" ".join(b[0]) for b in BAD_INPUTS])
def test_bad_input_is_one_line_and_exit_2_before_any_work(argv, message, capsys, monkeypatch):
    monkeypatch.delenv("SLURM_JOB_ID", raising=False)
    with pytest.raises(SystemExit) as exc:
        sweep.parse_args(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_a_results_file_that_cannot_be_appended_to_is_refused_before_any_training(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    if os.geteuid() == 0:  # root writes read-only files: a directory in the file's place cannot be appended to
        (out / "results.jsonl").mkdir()
    else:
        (out / "results.jsonl").write_text("")
        (out / "results.jsonl").chmod(0o444)
    argv = ["nav1", "--quick", "--devices", "1", "--methods", "random", "--sizes", "1", "--out", str(out),
            "--cache-dir", str(tmp_path / "cache")]
    with pytest.raises(SystemExit) as exc:
        sweep.main(argv)
    assert exc.value.code == 2
    assert "cannot append to" in capsys.readouterr().err and not (tmp_path / "cache").exists()


def test_unappendable_names_the_reason(tmp_path):
    assert execute._unappendable(tmp_path / "results.jsonl") == ""
    assert "cannot append to" in execute._unappendable(tmp_path / "no-such-dir" / "results.jsonl")


def test_distributed_auto_outside_a_cluster_is_refused(capsys, monkeypatch, tmp_path):
    for var in ("SLURM_JOB_ID", "OMPI_COMM_WORLD_SIZE"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(SystemExit):
        sweep.parse_args(["nav1", "--distributed", "auto"])
    assert "needs SLURM or Open MPI" in capsys.readouterr().err
    (tmp_path / "f").write_text("")
    with pytest.raises(SystemExit):
        sweep.parse_args(["nav1", "--xla-cache", str(tmp_path / "f")])
    assert "is not a directory" in capsys.readouterr().err


def test_sigterm_stops_the_sweep_with_one_line_saying_it_resumes(tmp_path):
    import os
    import signal
    import time

    cmd = [sys.executable, "-m", "experiments.sweep", "nav1", "--quick", "--devices", "1", "--methods", "random",
           "--sizes", "1", "--out", str(tmp_path / "out"), "--cache-dir", str(tmp_path / "cache"), "--no-xla-cache"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, cwd=os.path.dirname(os.path.dirname(
        os.path.dirname(os.path.dirname(os.path.abspath(__file__))))))
    deadline = time.time() + 120
    while time.time() < deadline and not (tmp_path / "out" / "sweep.log").exists():
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert "the same command resumes" in err and "Traceback" not in err


def _grid(tmp_path, methods, extra=()):
    """The nav1 / size 1 grid of ``methods`` as the sweep plans it (phase 1 faked: one untrained source, the
    paper's thresholds; nothing is trained); ``extra``: more command-line flags."""
    tdef = sweep.table_def("nav1")
    s = plan.resolve(sweep.parse_args(["nav1", "--quick", "--methods", *methods, "--sizes", "1", "--out",
                                       str(tmp_path / "out"), "--cache-dir", str(tmp_path / "cache"), *extra]), tdef)
    env = tdef.make_env()
    base = ej.PPOConfig(total_steps=s.budget, with_bss=False, **tdef.ppo_options)
    params = ej.make_train(env, base).network.init(jax.random.key(0), env.obs_size)
    src = sources.Source(params, {"digest": "0123456789abcdef/s0", "index": 0})
    tasks = {t.name: t for t in tdef.threshold_tasks(s.columns, s.methods)}
    prep = plan.Prepared(env=env, base=base, source_of={(repr(ej.NetworkConfig()), tdef.source_key(c)): [src]
                                                        for c in s.columns},
                         missing={}, threshold={n: tdef.paper_threshold(t) for n, t in tasks.items()}, tasks=tasks)
    return plan.plan_grid(s, tdef, prep)


def test_no_record_is_served_under_an_id_whose_method_changed(tmp_path, monkeypatch):
    """A store holding records of L2-SP as it was defined (under their schema-3 ids and under their schema-2 ids,
    which did not name the method): once L2-SP's hyperparameters change, neither a resume (``finished``), the
    migration (``migrate_store``) nor ``--reuse`` (``reuse_records``) serves any of them; fine-tuning's still are."""
    methods = ["l2sp", "finetune"]
    old = _grid(tmp_path, methods)
    v2 = {new: was for was, new in old.renames.items() if "/l2sp/" in new}  # schema-3 id -> schema-2 id
    assert len(old.wanted) == 4 and len(v2) == 2
    assert len({rid.rsplit("/", 1)[1] for rid in old.wanted}) == 2  # the digests name the method: l2sp's differ
    done = tmp_path / "done"
    ResultStore(done / "results.jsonl").append([{"run_id": rid, "x": 1} for rid in old.wanted])
    store = ResultStore(tmp_path / "v2" / "results.jsonl")
    store.append([{"run_id": v2[rid], "x": 2} for rid in old.wanted if rid in v2])

    l2sp = ej.METHODS["l2sp"]
    monkeypatch.setitem(ej.METHODS, "l2sp", dataclasses.replace(l2sp, hp={**l2sp.hp, "l2sp_alpha": 0.02}))
    new = _grid(tmp_path, methods)
    changed = [rid for rid in new.wanted if "/l2sp/" in rid]
    assert len(changed) == 2 and not set(changed) & set(old.wanted)  # new ids: a resume finds nothing of l2sp
    assert not set(changed) & ResultStore(done / "results.jsonl").finished()
    assert not any("/l2sp/" in rid for rid in new.renames.values())  # nor is a schema-2 record renamed to them
    assert execute.migrate_store(store, new.renames, print) == 0 and not set(changed) & store.finished()
    fresh = ResultStore(tmp_path / "fresh" / "results.jsonl")
    assert execute.reuse_records(fresh, [done, store.path.parent], new.wanted, print, new.renames) == 2
    assert {r["run_id"] for r in fresh.load()} == {rid for rid in new.wanted if "/finetune/" in rid}

    monkeypatch.setitem(ej.METHODS, "l2sp", l2sp)  # the method as it was: its schema-2 records are renamed once
    assert execute.migrate_store(store, _grid(tmp_path, methods).renames, print) == 2
    assert store.finished() == set(v2)


def test_a_budget_of_partial_evaluation_periods_is_recorded_as_asked_and_as_trained(tmp_path):
    grid = _grid(tmp_path, ["finetune"], ["--budget", "1000"])
    (trainer, specs), = grid.groups.values()
    assert trainer.config.n_updates * trainer.config.batch_size == 896  # what the record's "budget" says
    assert all(sp.meta["requested_budget"] == 1000 and "/1000/" in sp.run_id for sp in specs)
    assert "requested_budget" not in next(iter(_grid(tmp_path, ["finetune"]).metas().values()))


def test_throughput_counts_only_the_runs_trained_here_and_the_sources():
    records = [{"run_id": "a", "budget": 1000, "steps_spent": 300, "history": {"steps": [100, 200, 300]}},
               {"run_id": "b", "budget": 1000, "history": {"steps": [500, 1000]}},
               {"run_id": "c", "budget": 1000, "history": {"steps": []}},
               {"run_id": "old", "budget": 1000, "history": {"steps": [1000]}}]
    t = execute.throughput(records, {"old"}, source_steps=700, wall_s=10.0)
    assert (t["runs_trained"], t["run_steps"], t["env_steps"], t["steps_per_s"]) == (3, 2300, 3000, 300.0)
    assert "300 env steps/s" in execute.throughput_line(t)
    assert execute.throughput([], set(), 0, 0.0)["steps_per_s"] is None
