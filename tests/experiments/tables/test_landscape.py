"""Figure 2's toy landscape on a coarse grid."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import ToyNavigation
from experiments.tables import landscape

ENV = ToyNavigation()
BARRIER = ENV.default_params()
NONE = BARRIER.replace(barrier_mask=jnp.zeros_like(BARRIER.barrier_mask))


@pytest.fixture(scope="module")
def coarse():
    axis = np.asarray([-1.0, -0.45, 0.0, 0.65, 1.2], np.float32)
    wx, wy = np.meshgrid(axis, axis, indexing="xy")
    ws = jnp.asarray(np.stack([wx.ravel(), wy.ravel()], -1))
    stacked = jax.tree.map(lambda a, b: jnp.stack([a, b]), NONE, BARRIER)
    surf = jax.jit(jax.vmap(lambda p: landscape.surface(ENV, p, ws, jax.random.key(0), samples=2)))(stacked)
    return axis, np.asarray(surf).reshape(2, 5, 5)


def test_toy_env_observation_and_reward():
    state = ENV.reset(jax.random.key(0), BARRIER)
    assert state.obs.shape == (2,)
    nxt = ENV.step(state, jnp.asarray([0.07]), BARRIER)
    # (y/50)(1 - 0.99) + 2·Δθ, Δθ = speed·u·dt/2 = 5·0.07·0.05
    assert float(nxt.reward) == pytest.approx(float(nxt.obs[1]) / 50 * 0.01 + 2 * 5 * 0.07 * 0.05, rel=1e-4)


def test_coarse_surface_is_finite_with_the_right_shape(coarse):
    _, surf = coarse
    assert surf.shape == (2, 5, 5) and np.all(np.isfinite(surf))


def test_barrier_raises_the_loss_on_the_straight_path(coarse):
    axis, surf = coarse
    centre = int(np.argmin(np.abs(axis)))  # w = (0, 0): drive straight through the 7 x 7 barrier
    assert surf[1, centre, centre] > surf[0, centre, centre] + 100


def test_batches_collect_just_over_steps_per_epoch():
    obs, act, mask, ret = landscape.sample_batch(ENV, jnp.asarray([0.0, 0.0]), NONE, jax.random.key(0), 100)
    assert 100 < float(mask.sum()) <= 100 + ENV.max_steps
    assert obs.shape == (landscape.max_episodes(100), ENV.max_steps, 2)


def test_finetune_path_shape():
    path = jax.jit(lambda: landscape.finetune_path(ENV, NONE, jax.random.key(0), epochs=20, log_every=10))()
    assert path.shape == (3, 2) and np.allclose(path[0], landscape.W0)
    assert not np.allclose(path[-1], path[0])
