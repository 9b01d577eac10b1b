"""The sweep's runners with a tracker (``eieo_jax.tracking``): the group runner and the run pool hand over every
evaluation of every run, under its run id, at its env steps, equal to the run's record. The group is
``test_pool.py``'s (the same programs: one compile for both files in a test run)."""

import jax
import numpy as np
import pytest

import eieo_jax as ej
import envs
from experiments.pipeline.pool import run_pool
from experiments.pipeline.runner import Group, RunSpec, run_group

ENV = envs.Navigation1()
CFG = ej.PPOConfig(n_steps=32, n_minibatches=2, n_epochs=1, total_steps=32 * 8, with_bss=False)


class ListTracker:
    def __init__(self):
        self.rows = []

    def log(self, step, metrics):
        self.rows.append((step, metrics))

    def close(self):
        pass

    def curves(self) -> dict:
        """run id -> [(step, target_return)] in the order written."""
        out = {}
        for step, metrics in self.rows:
            for tag, value in metrics.items():
                run, _, name = tag.partition("/")
                if name == "target_return":
                    out.setdefault(run, []).append((step, value))
        return out


@pytest.fixture(scope="module")
def group():
    trainer = ej.make_train(ENV, CFG)
    target = ENV.make_params(barrier_size=1.0)
    thresholds = [-np.inf, np.inf, -np.inf, np.inf, np.inf]  # runs 0 and 2 leave the pool after their first chunk
    specs = [RunSpec(f"r{i}", {"seed": i}, jax.random.key(i),
                     ej.make_run(trainer, jax.random.key(i), "random", target, t)) for i, t in enumerate(thresholds)]
    return Group("pool", trainer, specs)


@pytest.mark.parametrize("runner", ["group", "pool"])
def test_the_runners_track_every_evaluation_of_every_run(group, runner):
    tracker = ListTracker()
    if runner == "group":
        result = run_group(group, chunk_updates=2, log=lambda s: None, record_trajectories=False, tracker=tracker)
    else:
        result = run_pool(group, slots=2, shrink="never", chunk_updates=2, log=lambda s: None,
                          record_trajectories=False, tracker=tracker)
    curves = tracker.curves()
    assert sorted(curves) == [s.run_id for s in group.specs]
    for rec in result.records:
        h = rec["history"]
        assert [s for s, _ in curves[rec["run_id"]]] == h["steps"]
        np.testing.assert_allclose([v for _, v in curves[rec["run_id"]]], h["target_return"], rtol=1e-6)
    if runner == "pool":
        assert [len(curves[r]) for r in ("r0", "r2")] == [3, 3]  # the first evaluation and one chunk of 2


def test_a_runner_refuses_a_tracker_without_log_and_close(group):
    with pytest.raises(TypeError, match="log\\(step, metrics\\) and close\\(\\)"):
        run_group(group, tracker="tensorboard:runs")
