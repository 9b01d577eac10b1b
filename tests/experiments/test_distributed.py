"""A sweep's run axis over two processes (``jax.distributed`` on loopback, one CPU device each) gives the same
records as one process."""

import json
import socket
import subprocess
import sys
from pathlib import Path

import jax

import eieo_jax as ej
import envs
from experiments.pipeline.runner import Group, RunSpec, run_group

ROOT = Path(__file__).resolve().parents[2]


def make_group() -> Group:
    """test_runner's tiny group (same trainer, two runs, chunks of one update: the in-process run here and
    test_runner's share one compiled program when one process runs both); over two processes, one run each."""
    env = envs.Navigation1()
    trainer = ej.make_train(env, ej.PPOConfig(n_steps=32, n_minibatches=2, n_epochs=1, total_steps=96,
                                              with_bss=False))
    target = env.make_params(barrier_size=3.0)
    specs = [RunSpec(f"r{i}", {"seed": i}, jax.random.key(i),
                     ej.make_run(trainer, jax.random.key(i), "random", target, 0.0)) for i in range(2)]
    return Group("distributed", trainer, specs)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_two_loopback_processes_give_the_records_of_one(tmp_path):
    address, out = f"localhost:{_free_port()}", tmp_path / "records.json"
    cmd = [sys.executable, "-m", "tests.experiments.distributed_worker", address]
    procs = [subprocess.Popen(cmd + [str(i), str(out)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True) for i in (0, 1)]
    for p in procs:
        log, _ = p.communicate(timeout=600)
        assert p.returncode == 0, log[-3000:]
    multi = json.loads(out.read_text())
    single = run_group(make_group(), chunk_updates=1, log=lambda s: None, record_trajectories=False).records
    assert [r["run_id"] for r in multi] == [r["run_id"] for r in single]
    for a, b in zip(multi, single):
        assert a["history"] == b["history"] and a["solved_at"] == b["solved_at"]
