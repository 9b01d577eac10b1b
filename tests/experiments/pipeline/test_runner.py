"""The group runner: chunking, padding over devices, failure records."""

import math

import jax
import jax.numpy as jnp
import pytest

import eieo_jax as ej
import envs
from experiments.pipeline.runner import Group, RunSpec, _chunk_size, run_group
from experiments.pipeline.store import Checkpoint, ResultStore

ENV = envs.Navigation1()
TINY = ej.PPOConfig(n_steps=32, n_minibatches=2, n_epochs=1, total_steps=96, with_bss=False)


def test_chunk_size_divides_the_updates():
    assert _chunk_size(2000, 100) == 100
    assert _chunk_size(7, 3) == 1
    assert _chunk_size(12, 5) == 4
    assert _chunk_size(3, 100) == 3


def test_non_finite_run_is_recorded_as_failed_with_reason():
    trainer = ej.make_train(ENV, TINY)
    target = ENV.make_params(barrier_size=3.0)
    runs = [ej.make_run(trainer, jax.random.key(i), "random", target, 0.0, learning_rate=1e-3) for i in range(2)]
    # a NaN learning rate is refused by make_run; set on the built run, it makes the run diverge in training
    runs[0] = runs[0].replace(hp=runs[0].hp.replace(learning_rate=jnp.float32(math.nan)))
    specs = [RunSpec(f"r{i}", {"method": "random", "seed": i}, jax.random.key(i), run) for i, run in enumerate(runs)]
    # two runs, as the checkpoint test below and test_distributed's group: one compiled program for them
    result = run_group(Group("tiny", trainer, specs), chunk_updates=1, log=lambda s: None)
    failed = [r["failed"] for r in result.records]
    assert failed == [True, False]  # the diverged run does not take its vmapped neighbour with it
    assert "non-finite" in result.records[0]["failure_reason"]
    assert result.records[1]["failure_reason"] is None
    assert len(result.records[1]["history"]["steps"]) == TINY.n_updates + 1
    assert set(result.records[1]["trajectories"]) == {"initial", "final"}


def test_store_survives_a_torn_last_line(tmp_path):
    store = ResultStore(tmp_path / "r.jsonl")
    store.append([{"run_id": "a", "x": 1}, {"run_id": "b", "x": 2}])
    with (tmp_path / "r.jsonl").open("a") as fh:
        fh.write('{"run_id": "c", "x": ')  # a crash mid-write
    assert store.finished() == {"a", "b"}


def test_orbax_checkpoint_roundtrip_with_keys_keeps_only_the_latest_step(tmp_path):
    tree = {"k": jax.random.split(jax.random.key(3), 4), "x": jax.numpy.arange(5.0)}
    ckpt = Checkpoint(tmp_path / "c")
    assert not ckpt.exists()
    ckpt.save(1, tree)
    ckpt.save(2, {"k": tree["k"], "x": tree["x"] + 1})
    step, back = Checkpoint(tmp_path / "c").restore(tree)  # a fresh process sees the same
    assert step == 2 and [p.name for p in (tmp_path / "c").iterdir() if p.name.isdigit()] == ["2"]
    assert bool((jax.random.key_data(back["k"]) == jax.random.key_data(tree["k"])).all())
    assert bool((back["x"] == tree["x"] + 1).all())
    with pytest.raises(ValueError):
        ckpt.restore({"k": tree["k"], "x": jax.numpy.arange(4.0)})
    ckpt.delete()
    assert not (tmp_path / "c").exists()


PROBE = """
from experiments.pipeline.hostdevices import use_host_devices
use_host_devices(2)
import re, jax, jax.numpy as jnp
from jax.sharding import NamedSharding, PartitionSpec as P
import eieo_jax as ej, envs
from experiments.pipeline.runner import per_device, run_mesh
env = envs.Navigation1()
trainer = ej.make_train(env, ej.PPOConfig(n_steps=32, n_minibatches=2, n_epochs=1, total_steps=96, with_bss=False))
target = env.make_params(barrier_size=3.0)
keys = jax.random.split(jax.random.key(0), 2)
runs = ej.stack_runs([ej.make_run(trainer, k, "random", target, 0.0) for k in keys])
sharded = lambda x: jax.device_put(x, NamedSharding(run_mesh(), P("runs")))
count = lambda f, *a: len(re.findall(r"all-reduce|all-gather|collective-permute|all-to-all",
                                     f.lower(*a).compile().as_text()))
ours = count(per_device(lambda k, r: trainer.train(k, r).history.target.ret), *sharded((keys, runs)))
# the pattern the trainer's evaluation has, a vmapped while_loop that ends when every element has ended
loop = lambda n: jax.lax.while_loop(lambda c: c[0] < n, lambda c: (c[0] + 1, c[1] * 2.0), (0, 1.0))[1]
plain = count(jax.jit(jax.vmap(loop)), sharded(jnp.arange(2)))
print("COLLECTIVES", ours, plain)
"""


def test_per_device_programs_have_no_cross_device_collective():
    """The sweep's programs run each device's shard of runs on its own. Under a plain jit(vmap) of a sharded batch,
    a vmapped while_loop (the evaluation episode's) all-reduces its predicate over the devices at every step: the
    probe shows that the check sees it."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    ours, plain = map(int, out.stdout.split("COLLECTIVES")[1].split())
    assert ours == 0
    assert plain > 0


def test_a_damaged_chunk_checkpoint_is_discarded_and_the_batch_restarts(tmp_path):
    trainer = ej.make_train(ENV, TINY)
    target = ENV.make_params(barrier_size=3.0)
    specs = [RunSpec(f"r{i}", {"method": "random", "seed": i}, jax.random.key(i),
                     ej.make_run(trainer, jax.random.key(i), "random", target, 0.0)) for i in range(2)]
    group = Group("tiny", trainer, specs)
    clean = run_group(group, chunk_updates=1, log=lambda s: None, record_trajectories=False)
    Checkpoint(tmp_path / f"tiny-{group.digest}").save(1, {"x": jax.numpy.zeros(3)})  # another structure
    (tmp_path / f"tiny-{group.digest}" / "1" / "garbage").write_text("not orbax")
    lines = []
    again = run_group(group, ckpt_dir=tmp_path, chunk_updates=1, log=lines.append, record_trajectories=False)
    assert any("cannot be read" in line and "restarts" in line for line in lines)
    strip = lambda recs: [{k: v for k, v in r.items() if k != "wall_time_s"} for r in recs]  # noqa: E731
    assert strip(again.records) == strip(clean.records)


def test_a_damaged_cached_source_names_the_directory_to_delete(tmp_path):
    from experiments.pipeline import sources

    net = ej.make_network(ej.NetworkConfig(), 1)
    params = net.init(jax.random.key(0), 7)
    sources.save_source(tmp_path / "src", params, {"check": {}})
    for f in (tmp_path / "src" / "params").rglob("*"):
        if f.is_file():
            f.write_bytes(b"\0")
    with pytest.raises(sources.CacheDamaged, match=f"rm -r {tmp_path / 'src'}"):
        sources.load_source(tmp_path / "src", params)
    (tmp_path / "t.json").write_text("{torn")
    with pytest.raises(sources.CacheDamaged, match="calibrates them again"):
        sources.load_thresholds(tmp_path / "t.json")
