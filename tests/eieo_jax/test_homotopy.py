"""Algorithm 2 on hand-made Navigation 1 trajectories with known answers."""

import jax.numpy as jnp
import numpy as np
import pytest

import envs
from eieo_jax import curriculum, homotopy
from envs import LEFT, RIGHT, Trajectory

ENV = envs.Navigation1(cells_per_side=8)
PARAMS = ENV.make_params(barrier_size=7.0, homotopy="left")
CENTERS = np.asarray(ENV.cell_centers(PARAMS))


def _path(x_of_y):
    ys = np.linspace(5.0, 49.0, 89)
    xs = x_of_y(ys)
    pose = np.stack([xs, ys, np.full_like(xs, np.pi / 2)], -1)
    return Trajectory(feature=jnp.asarray(pose, jnp.float32), valid=jnp.ones(len(xs), bool))


def _swerve(x_mid, width=6.0):
    return _path(lambda y: 25.0 + (x_mid - 25.0) * np.exp(-(((y - 25.0) / width) ** 2)))


SOURCE_RIGHT = _swerve(40.0)  # passes right of the whole barrier
STRAIGHT = _path(lambda y: np.full_like(y, 25.0))  # the relaxed policy drives straight through


def test_straight_relaxed_and_right_source():
    res = homotopy.find_first_barrier_set(ENV, PARAMS, SOURCE_RIGHT, STRAIGHT)
    half, first = res.separating_half, res.first_set
    # the separating half lies between the two trajectories: on the right of the relaxed path, untouched by it
    assert half.any() and np.all(CENTERS[half, 0] > 25.0)
    assert not bool(ENV.trajectory_collides(STRAIGHT, PARAMS, jnp.asarray(half)))
    assert int(ENV.homotopy_class(SOURCE_RIGHT, PARAMS, jnp.asarray(half))[0]) == RIGHT
    assert int(ENV.homotopy_class(STRAIGHT, PARAMS, jnp.asarray(half))[0]) == LEFT
    # inflated until the relaxed trajectory touches it, staying a connected subset of S_b
    assert np.all(half <= first) and first.sum() > half.sum()
    assert bool(ENV.trajectory_collides(STRAIGHT, PARAMS, jnp.asarray(first)))
    assert first.sum() < PARAMS.barrier_mask.sum()
    assert res.levels <= int(np.ceil(np.log2(ENV.n_cells)))


def test_relaxed_through_left_part_gives_a_right_side_set():
    relaxed = _swerve(22.5)  # car centre at x = 22.5 around y = 25: through the left part of the barrier
    res = homotopy.find_first_barrier_set(ENV, PARAMS, SOURCE_RIGHT, relaxed)
    assert np.all(CENTERS[res.separating_half, 0] > 22.5)
    assert int(ENV.homotopy_class(relaxed, PARAMS, jnp.asarray(res.separating_half))[0]) == LEFT


def test_full_set_is_returned_when_it_already_separates():
    around_left = _swerve(10.0)
    res = homotopy.find_first_barrier_set(ENV, PARAMS, SOURCE_RIGHT, around_left)
    assert res.levels == 0 and res.separating_half.all()


def test_no_separation_is_a_clear_error():
    with pytest.raises(ValueError, match="no half of the barrier separates"):
        homotopy.find_first_barrier_set(ENV, PARAMS, SOURCE_RIGHT, _swerve(38.0))


def test_nested_schedule_grows_to_the_full_set():
    first = homotopy.find_first_barrier_set(ENV, PARAMS, SOURCE_RIGHT, STRAIGHT).first_set
    masks = homotopy.nested_schedule(ENV, PARAMS, first, 4)
    assert len(masks) == 4 and np.array_equal(masks[0], first) and masks[-1].all()
    assert all(np.all(a <= b) for a, b in zip(masks, masks[1:]))
    sizes = [m.sum() for m in masks]
    assert sizes == sorted(sizes) and len(set(sizes)) == 4
    table = curriculum.barrier_set(PARAMS, masks, [0.0] * 5)  # a valid curriculum table
    assert int(table.n_stages) == 5


def test_navigation2_each_barrier():
    """Source LL (left of both barriers), relaxed straight up: a separating set on the left of each barrier."""
    env = envs.Navigation2(cells_per_barrier=8)
    params = env.make_params(homotopy="RR")
    ys = np.linspace(5.0, 99.0, 189)
    left_of_both = 25.0 - 12.0 * (np.exp(-(((ys - 30.0) / 5.0) ** 2)) + np.exp(-(((ys - 60.0) / 5.0) ** 2)))

    def traj(xs):
        pose = np.stack([xs, ys, np.full_like(ys, np.pi / 2)], -1)
        return Trajectory(feature=jnp.asarray(pose, jnp.float32), valid=jnp.ones(len(ys), bool))

    source, relaxed = traj(left_of_both), traj(np.full_like(ys, 25.0))
    centers = np.asarray(env.cell_centers(params))
    for barrier in (0, 1):
        own = np.zeros(env.n_cells, bool)
        own[barrier * 8:(barrier + 1) * 8] = True
        sub = params.replace(barrier_mask=jnp.asarray(own))
        res = homotopy.find_first_barrier_set(env, sub, source, relaxed, barrier=barrier)
        half = res.separating_half
        assert half.any() and np.all(half <= own) and np.all(centers[half, 0] < 25.0)
        assert bool(env.trajectory_collides(relaxed, sub, jnp.asarray(res.first_set)))
        cls = env.homotopy_class
        assert int(cls(source, sub, jnp.asarray(half))[barrier]) == LEFT
        assert int(cls(relaxed, sub, jnp.asarray(half))[barrier]) == RIGHT
