"""``eieo_jax.tracking``: a fake history written with the TensorBoard tracker reads back (TensorBoard's own
``EventAccumulator``, no TensorFlow) with its exact values and steps; the ``tracking`` argument's forms and errors
(the missing extra named); and one tiny ``transfer`` with tracking on writes one scalar per evaluation of every
run, equal to its records."""

import dataclasses
import sys

import jax
import numpy as np
import pytest

import eieo_jax as ej
import envs
from eieo_jax import tracking
from eieo_jax.losses import LossTerms
from eieo_jax.ppo import Evaluation
from envs import regions
from tests.envs.walk_env import Walk, WalkParams

event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")


def read_scalars(directory) -> dict[str, list[tuple[int, float]]]:
    """Every scalar in ``directory``'s event files: tag -> [(step, value)] in file order."""
    acc = event_accumulator.EventAccumulator(str(directory), size_guidance={event_accumulator.SCALARS: 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def fake_history(n_runs: int, n_evals: int) -> ej.UpdateRecord:
    """An ``UpdateRecord`` of host arrays ``[R, T]``: steps 0, 128, …; every other field a distinct value exact in
    float32 (``v + r + t / 4``, ``v`` the field's index)."""
    r, t = np.meshgrid(np.arange(n_runs), np.arange(n_evals), indexing="ij")

    def fill(cls, start):
        fields = dataclasses.fields(cls)
        return cls(**{f.name: (start + i + r + t / 4).astype(np.float32) for i, f in enumerate(fields)})

    record = fill(ej.UpdateRecord, 0).replace(steps=(128 * t).astype(np.int32), target=fill(Evaluation, 100),
                                              losses=fill(LossTerms, 200))
    return record.replace(failed=(t == n_evals - 1) & (r == 0))


def test_the_tensorboard_tracker_writes_every_evaluation_at_its_steps(tmp_path):
    history = fake_history(n_runs=2, n_evals=3)
    with tracking.open_tracker(f"tensorboard:{tmp_path}") as tracker:
        assert isinstance(tracker, ej.TensorBoardTracker) and isinstance(tracker, ej.Tracker)
        tracking.log_history(tracker, ["ours/seed0", "ours/seed1"], history)
    scalars = read_scalars(tmp_path)  # closed (flushed) at the end of the block
    assert sorted(scalars) == sorted(f"ours/seed{r}/{m}" for r in (0, 1) for m in tracking.METRICS)
    assert scalars["ours/seed1/target_return"] == [(0, 101.0), (128, 101.25), (256, 101.5)]  # target.ret: field 0
    assert scalars["ours/seed0/target_class_fraction"] == [(0, 9.0), (128, 9.25), (256, 9.5)]
    assert scalars["ours/seed0/stage"] == [(0, 1.0), (128, 1.25), (256, 1.5)]
    assert scalars["ours/seed1/loss/policy"] == [(0, 202.0), (128, 202.25), (256, 202.5)]
    assert scalars["ours/seed0/failed"] == [(0, 0.0), (128, 0.0), (256, 1.0)]
    assert scalars["ours/seed1/failed"] == [(0, 0.0), (128, 0.0), (256, 0.0)]


class ListTracker:
    def __init__(self):
        self.rows, self.closed = [], False

    def log(self, step, metrics):
        self.rows.append((step, metrics))

    def close(self):
        self.closed = True


def test_the_tracking_argument_and_its_errors(monkeypatch, tmp_path):
    assert tracking.make_tracker(None) is None
    mine = ListTracker()
    with tracking.open_tracker(mine) as tracker:
        assert tracker is mine
        tracking.log_history(tracker, ["a", "b"], fake_history(2, 2))
    assert not mine.closed  # the caller's tracker stays open
    assert [step for step, _ in mine.rows] == [0, 128, 0, 128]
    assert mine.rows[3][1]["b/target_return"] == 101.25 and len(mine.rows[0][1]) == len(tracking.METRICS)
    with pytest.raises(ValueError, match="one label per run"):
        tracking.log_history(mine, ["a"], fake_history(2, 2))
    for bad in ("tensorboard:", "wandb:project", str(tmp_path)):
        with pytest.raises(ValueError, match="'tensorboard:DIR'"):
            tracking.make_tracker(bad)
    with pytest.raises(TypeError, match="log\\(step, metrics\\) and close\\(\\)"):
        tracking.make_tracker(42)
    monkeypatch.setitem(sys.modules, "tensorboardX", None)  # as if not installed
    with pytest.raises(ImportError, match=r"pip install 'eieo-jax\[tracking\]'"):
        tracking.make_tracker(f"tensorboard:{tmp_path}")


def test_transfer_with_tracking_writes_one_scalar_per_evaluation_of_every_run(tmp_path):
    env = envs.from_gymnax(Walk(), feature=lambda s: s.pos, region=regions.ball([0.0, 2.0], 0.8), penalty=3.0,
                           classes=regions.SideAtCrossing(along=1, at=2.0, side=0))
    config = ej.PPOConfig(total_steps=1024, n_envs=2, n_steps=64, with_bss=False)  # test_transfers.py's
    source = ej.make_train(env, config).network.init(jax.random.key(0), env.obs_size)
    res = ej.transfer(env, source, env.make_params(inner=WalkParams(side=1.0)), threshold=8.0,
                      target_class=envs.RIGHT, source_class=envs.LEFT, methods=("finetune", "random"), seeds=2,
                      config=config, progress=False, tracking=f"tensorboard:{tmp_path}")
    scalars = read_scalars(tmp_path)
    assert len(scalars) == 4 * len(tracking.METRICS)
    for rec in res.records:
        label, h = f"{rec['method']}/seed{rec['seed']}", rec["history"]
        assert len(h["steps"]) == config.n_evals + 1
        assert [s for s, _ in scalars[f"{label}/target_return"]] == h["steps"]
        np.testing.assert_allclose([v for _, v in scalars[f"{label}/target_return"]], h["target_return"], rtol=1e-6)
        assert [v for _, v in scalars[f"{label}/stage"]] == h["stage"]
