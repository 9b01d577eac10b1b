"""ours-auto-barrier's host step (Algorithm 2 per differing barrier) and its record joining, on hand-made data."""

import jax.numpy as jnp
import numpy as np

import envs
from envs import Trajectory
from experiments.pipeline import autobarrier

ENV = envs.Navigation2(cells_per_barrier=8)
YS = np.linspace(5.0, 99.0, 189)


def _traj(xs):
    pose = np.stack([xs, YS, np.full_like(YS, np.pi / 2)], -1)
    return Trajectory(feature=jnp.asarray(pose, jnp.float32), valid=jnp.ones(len(YS), bool))


def _bump(y0, dx):
    return dx * np.exp(-(((YS - y0) / 5.0) ** 2))


def test_schedule_only_splits_the_barrier_whose_side_changes():
    """LL → LR: the sides differ at the upper barrier only, so S_b1 lies in the upper barrier, left of the
    relaxed (straight) path, and the schedule grows from it to both full barriers."""
    target = ENV.make_params(homotopy="LR")
    source = _traj(25.0 - _bump(30.0, 12.0) - _bump(60.0, 12.0))  # LL
    relaxed = _traj(np.full_like(YS, 25.0))
    masks, first = autobarrier.schedule_for(ENV, target, source, relaxed, target_class=[1, 2],
                                            source_class=[1, 1], n_stages=4)
    centers = np.asarray(ENV.cell_centers(target))
    assert first.any() and not first[:8].any()  # nothing in the lower barrier
    assert np.all(centers[first, 0] < 25.0 + 9.0 / 8)  # left part of the upper barrier (plus inflation)
    assert bool(ENV.trajectory_collides(relaxed, target, jnp.asarray(first)))  # inflated until it is touched
    assert len(masks) == 4 and np.array_equal(masks[0], first) and masks[-1].all()
    assert all(np.all(a <= b) for a, b in zip(masks, masks[1:]))


def test_join_counts_the_relax_phase_and_cuts_at_the_budget():
    rec_a = {"history": {"steps": [0, 128, 256, 384], "target_return": [1.0, 2.0, 3.0, 4.0],
                         "target_collided": [False] * 4, "target_class": [[1, 1]] * 4, "stage": [0, 0, 0, 1],
                         "stage_return": [0.0] * 4, "inserted": []},
             "trajectories": {"initial": [[25, 5]], "stage_0_end": [[25, 6]]}}
    rec_b = {"run_id": "x", "threshold": 3500.0, "target_class": [1, 2], "budget": 640,
             "history": {"steps": [0, 128, 256, 384, 512, 640], "target_return": [9.0, 10.0, 3600.0, 3700.0,
                                                                                   3800.0, 3900.0],
                         "target_collided": [False] * 6, "target_class": [[1, 2]] * 6,
                         "stage": [0, 1, 2, 2, 2, 2], "stage_return": [0.0] * 6, "inserted": []},
             "trajectories": {"initial": [[0, 0]], "final": [[25, 99]]}}
    out = autobarrier._join(rec_a, rec_b, j=2, r=256, budget=640)
    h = out["history"]
    assert h["steps"] == [0, 128, 256, 384, 512, 640]  # phase A to the relaxed policy, then phase B + 256
    assert h["target_return"] == [1.0, 2.0, 3.0, 10.0, 3600.0, 3700.0]
    assert out["solved_at"] == 512 and out["budget"] == 640
    assert out["trajectories"]["initial"] == [[25, 5]] and out["trajectories"]["final"] == [[25, 99]]
