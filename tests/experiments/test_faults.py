"""Faults that end in one line, a cache the sweep can trust, and its trust boundaries (issue 45, items 3-5): a
results line that is JSON but not a record, cache files of the wrong shape, a full disk, a coordinator that never
answers; cached sources of a quick sweep or that failed the class check; suspect calibrated thresholds; the XLA
cache's permissions, ``--reuse``'s check of each record and the coordinator's bind address."""

import errno
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import pytest

import eieo_jax as ej
from experiments import sweep
from experiments.pipeline import execute, plan, runkey, sources
from experiments.pipeline.store import Checkpoint, NoSpace, ResultStore, no_space

ROOT = Path(__file__).resolve().parents[2]


def _full_disk(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


# ---- item 3: faults end in one line ------------------------------------------------------------------------------

def test_a_json_line_that_is_not_a_record_is_skipped_like_a_torn_one(tmp_path):
    store = ResultStore(tmp_path / "results.jsonl")
    store.append([{"run_id": "a", "x": 1}])
    with store.path.open("a") as fh:
        fh.write("{}\nnull\n[1, 2]\n{\"run_id\": 7}\n")
    store.append([{"run_id": "b", "x": 2}])
    assert [r["run_id"] for r in store.load()] == ["a", "b"] and store.torn == [2, 3, 4, 5]
    assert store.finished() == {"a", "b"}


def test_cache_files_of_the_wrong_shape_name_the_file_and_its_rm(tmp_path):
    for text in ("[]", '{"size1": "x"}', '{"size1": NaN}', '{"size1": true}'):
        (tmp_path / "t.json").write_text(text)
        with pytest.raises(sources.CacheDamaged, match=f"rm {tmp_path / 't.json'}"):
            sources.load_thresholds(tmp_path / "t.json")
    (tmp_path / "t.json").write_text('{"size1": 61.5, "relaxed": 63}')
    assert sources.load_thresholds(tmp_path / "t.json") == {"size1": 61.5, "relaxed": 63}

    net = ej.make_network(ej.NetworkConfig(), 1)
    params = net.init(jax.random.key(0), 7)
    sources.save_sources(tmp_path / "d", [sources.Source(params, {"seed": 0, "check": {}})])
    damaged = rf"its digest is None\); delete that directory \(rm -r {tmp_path / 'd'}"
    with pytest.raises(sources.CacheDamaged, match=damaged):
        sources.check_sweep_sources(tmp_path / "d", sources.load_sources(tmp_path / "d", params))
    for index in ("null", '{"n": "one"}', "[1]"):
        (tmp_path / "d" / "sources.json").write_text(index)
        with pytest.raises(sources.CacheDamaged, match=f"rm -r {tmp_path / 'd'}"):
            sources.load_sources(tmp_path / "d", params)


def test_a_full_disk_at_a_results_append_keeps_the_records_and_names_the_path(tmp_path, monkeypatch):
    store = ResultStore(tmp_path / "results.jsonl")
    store.append([{"run_id": "a", "x": 1}])
    before = store.path.read_bytes()
    monkeypatch.setattr(os, "fsync", _full_disk)
    with pytest.raises(NoSpace) as exc:
        store.append([{"run_id": "b", "x": 2}])
    monkeypatch.undo()
    assert str(store.path) in str(exc.value) and "no space" in str(exc.value)
    assert store.path.read_bytes() == before and store.torn == []  # the half-written line is taken back
    with pytest.raises(NoSpace):
        monkeypatch.setattr(os, "fsync", _full_disk)
        store.rewrite([{"run_id": "c"}])
    monkeypatch.undo()
    assert store.path.read_bytes() == before and not store.path.with_name("results.jsonl.tmp").exists()


def test_a_full_disk_at_a_checkpoint_is_one_exception_naming_the_directory(tmp_path, monkeypatch):
    import orbax.checkpoint as ocp

    ckpt = Checkpoint(tmp_path / "ckpt")
    ckpt.save(1, {"x": jax.numpy.zeros(3)})
    monkeypatch.setattr(ocp.CheckpointManager, "save", _full_disk)
    with pytest.raises(NoSpace, match=f"no space left on device writing {tmp_path / 'ckpt'}"):
        ckpt.save(2, {"x": jax.numpy.ones(3)})
    monkeypatch.undo()
    assert Checkpoint(tmp_path / "ckpt").latest_step() == 1  # the last complete checkpoint is still there
    wrapped = RuntimeError("orbax failed")
    wrapped.__cause__ = OSError(errno.ENOSPC, "No space left on device")
    assert no_space(wrapped) and not no_space(RuntimeError("other"))


def test_the_sweep_ends_a_full_disk_in_one_line(tmp_path, monkeypatch, capsys):
    """The whole sweep (phase 1's first checkpoint finds the disk full): exit 1, one line naming the checkpoint's
    directory, no traceback."""
    import orbax.checkpoint as ocp

    monkeypatch.setattr(ocp.CheckpointManager, "save", _full_disk)
    argv = ["nav1", "--quick", "--devices", "1", "--methods", "random", "--sizes", "1", "--checkpoint-every", "0",
            "--out", str(tmp_path / "out"), "--cache-dir", str(tmp_path / "cache"), "--no-plots"]
    with pytest.raises(SystemExit) as exc:
        sweep.main(argv)
    assert exc.value.code == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(err) == 1 and "no space left on device writing" in err[0] and str(tmp_path / "out") in err[0]


def test_run_table_names_a_full_disk_anywhere(tmp_path, monkeypatch, capsys):
    args = sweep.parse_args(["nav1", "--quick", "--out", str(tmp_path / "out"), "--cache-dir", str(tmp_path / "c")])

    def fails(*a):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "out" / "sweep.log"))

    monkeypatch.setattr(execute, "_run_table", fails)
    with pytest.raises(SystemExit) as exc:
        execute.run_table(args, sweep.table_def("nav1"))
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert err.startswith(f"error: no space left on device writing {tmp_path / 'out' / 'sweep.log'}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_coordinator_that_never_answers_ends_in_one_line_naming_host_and_port():
    port = _free_port()
    code = ("from experiments.pipeline.hostdevices import init_distributed; "
            f"init_distributed('localhost:{port},2,1', timeout_s=2)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and f"no coordinator answers at localhost:{port} within 2 s (process 1 of 2)" in lines[0]


# ---- item 5: trust boundaries ------------------------------------------------------------------------------------

@pytest.mark.skipif(not Path("/proc/net/tcp6").exists(), reason="reads the listening sockets from /proc/net")
def test_the_coordinator_binds_the_loopback_host_it_is_given():
    """Process 0 of a one-process 'cluster' on 127.0.0.1: its coordinator listens on loopback only (JAX's default,
    without ``coordinator_bind_address``, is every interface)."""
    code = f"""
import sys
from experiments.pipeline.hostdevices import init_distributed
port = {_free_port()}
init_distributed(f"127.0.0.1:{{port}},1,0", timeout_s=30)
found = []
for f in ("/proc/net/tcp", "/proc/net/tcp6"):
    for line in open(f).read().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        if state == "0A" and int(local.rsplit(":", 1)[1], 16) == port:
            found.append(local.rsplit(":", 1)[0])
print(found)
import jax
jax.distributed.shutdown()
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    found = eval(out.stdout.strip().splitlines()[-1])
    # 127.0.0.1 as IPv4 or as the IPv4-mapped IPv6 address, never 0.0.0.0 / ::
    assert found and all(a in ("0100007F", "0000000000000000FFFF00000100007F") for a in found), found


def test_the_xla_cache_is_private_to_the_user(tmp_path, monkeypatch):
    updates = {}
    monkeypatch.setattr(jax.config, "update", lambda name, value: updates.__setitem__(name, value))
    sweep.use_compilation_cache(str(tmp_path / "new" / "xla"))
    assert (tmp_path / "new" / "xla").stat().st_mode & 0o777 == 0o700
    assert updates["jax_compilation_cache_dir"] == str(tmp_path / "new" / "xla")
    (tmp_path / "old").mkdir(mode=0o777)
    (tmp_path / "old").chmod(0o777)
    sweep.use_compilation_cache(str(tmp_path / "old"))
    assert (tmp_path / "old").stat().st_mode & 0o777 == 0o700  # narrowed


def _grid(tmp_path, methods, extra=()):
    from tests.experiments.pipeline.test_store import _grid as grid

    return grid(tmp_path, methods, extra)


def test_reuse_refuses_a_record_that_is_not_the_run_its_id_names(tmp_path):
    grid = _grid(tmp_path, ["finetune", "ours"])
    metas = grid.metas()
    good, forged_key, forged_field, old = grid.wanted[:4]
    records = [{"run_id": rid, **metas[rid], "steps": 1000} for rid in (good, forged_key, forged_field, old)]
    records[1]["run_key"] = {**records[1]["run_key"], "protocol": "threshold"}  # its key no longer names its id
    records[2]["threshold"] = 19.8  # a different threshold under the same id
    del records[3]["run_key"]  # an older record: checked by its fields alone
    done = ResultStore(tmp_path / "done" / "results.jsonl")
    done.append(records)
    mine, logs = ResultStore(tmp_path / "mine" / "results.jsonl"), []
    assert execute.reuse_records(mine, [done.path.parent], grid.wanted, logs.append, expected=metas) == 2
    assert {r["run_id"] for r in mine.load()} == {good, old}
    refused = "\n".join(logs)
    assert "its stored run key does not digest to its id" in refused and "its threshold 19.8 is not" in refused
    # seed 0's record under seed 1's id: the key (which names no seed: the id's head does) digests to the id, the
    # record's own seed does not match
    other = dict(records[0], run_id=forged_key)
    assert execute.reuse_mismatch(other, metas[forged_key]) == "its seed 0 is not this sweep's 1"


def test_every_planned_run_carries_the_key_its_id_names(tmp_path):
    grid = _grid(tmp_path, ["finetune", "ours"])
    for rid, meta in grid.metas().items():
        back = json.loads(json.dumps(meta["run_key"]))  # as a record holds it
        assert runkey.digest(back) == rid.rsplit("/", 1)[1]
        assert execute.reuse_mismatch({"run_id": rid, **json.loads(json.dumps(meta))}, meta) is None


# ---- item 4: a cache the sweep can trust -------------------------------------------------------------------------

def test_a_full_sweep_trains_again_a_cached_source_of_a_quick_sweep_or_one_that_failed(tmp_path):
    tdef = sweep.table_def("nav1")
    argv = ["nav1", "--methods", "finetune", "--sizes", "1", "--cache-dir", str(tmp_path / "cache"),
            "--source-budget", "512", "--source-candidates", "1", "--sources", "1", "--source-rounds", "1"]
    env = tdef.make_env()

    def phase(quick):
        s = plan.resolve(sweep.parse_args(argv + (["--quick"] if quick else [])), tdef)
        net = ej.NetworkConfig()
        trainer = ej.make_train(env, ej.PPOConfig(total_steps=s.src_budget, with_bss=False, **tdef.ppo_options))
        logs = []
        p = plan._Phase1(s=s, tdef=tdef, env=env, archs={repr(net): net}, log=logs.append, crash=None,
                         src_trainer={repr(net): trainer}, cal_trainer=trainer)
        p.find_cached_sources()
        return p, logs, trainer

    p, _, trainer = phase(quick=False)
    (arch, skey), (d, _) = next(iter(p.todo.items()))
    params = trainer.network.init(jax.random.key(0), env.obs_size)
    check = {"return": 1.0, "collided": False, "class": "left"}
    for meta, usable in (({"class_ok": False, "quick": True}, False), ({"class_ok": True, "quick": True}, False),
                         ({"class_ok": True, "quick": False}, True), ({"class_ok": True}, True)):
        sources.save_sources(tmp_path / "cache" / "sources" / d, [sources.Source(params, {
            "seed": 0, "best_return": 1.0, "check": check, "digest": f"{d}/s0", **meta})])
        full, logs, _ = phase(quick=False)
        assert ((arch, skey) in full.source_of) == usable and ((arch, skey) in full.todo) != usable, meta
        assert usable or "training them again for this full sweep" in logs[0]
        assert (arch, skey) in phase(quick=True)[0].source_of  # a quick sweep takes any


def test_suspect_calibrated_thresholds_are_reported(tmp_path):
    tdef = sweep.table_def("nav1")
    env = tdef.make_env()
    trainer = ej.make_train(env, ej.PPOConfig(total_steps=512, with_bss=False, **tdef.ppo_options))
    src = sources.Source(trainer.network.init(jax.random.key(0), env.obs_size), {})
    tasks = {t.name: t for t in tdef.threshold_tasks([1], ["ours"])}
    near = {name: tdef.paper_threshold(t) for name, t in tasks.items()}
    got = plan.threshold_warnings(tdef, env, {**near, "size1": 19.8}, tasks, [1], {})
    assert got == ["the calibrated threshold of size1 (19.80) is 68% below the paper's 61.89: check the calibration "
                   "runs (--hp, --budget) or use --paper-thresholds"]
    low = plan.threshold_warnings(tdef, env, {**near, "size1": -1e6}, tasks, [1], {("mlp", 1): (trainer, [src])})
    assert any(w.startswith("source 1 #0 ((64, 64)) already reaches the success threshold of size 1 on its target "
                            "task") for w in low), low
    assert plan.threshold_warnings(tdef, env, near, tasks, [1], {("mlp", 1): (trainer, [src])}) == []
