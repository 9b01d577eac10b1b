"""run_episodes (a queue of episodes over a few workers) runs the episodes run_episode runs, lane by lane: the same
lengths, classes and flags, and the same returns up to float rounding."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.core import run_episode, run_episodes

LANES = 12
ENV = envs.Navigation1()


def policy_of(weights):
    """A linear policy with noise: episodes of different lengths (63–96 steps here)."""
    return lambda obs, key: obs @ weights + jax.random.normal(key, (ENV.action_size,))


@pytest.fixture(scope="module")
def lanes():
    keys = jax.random.split(jax.random.key(3), LANES)
    weights = jax.random.normal(jax.random.key(1), (LANES, ENV.obs_size, ENV.action_size)) * 0.3
    sizes = jnp.linspace(1.0, 7.0, LANES)
    params = jax.vmap(lambda b: ENV.make_params(homotopy="left").replace(barrier_size=b))(sizes)
    ref = jax.jit(jax.vmap(lambda w, k, p: run_episode(ENV, policy_of(w), k, p)[0]))(weights, keys, params)
    return weights, keys, params, ref


@pytest.mark.parametrize("workers", [1, 5, 2 * LANES])  # one worker, a queue, more workers than episodes
def test_queued_episodes_equal_run_episode_lane_by_lane(lanes, workers):
    weights, keys, params, ref = lanes
    assert len(set(np.asarray(ref.length).tolist())) > 1  # the queue has something to reorder
    out = jax.jit(lambda w, k, p: run_episodes(ENV, policy_of, w, k, p, workers))(weights, keys, params)
    for name in ("length", "collided", "n_collisions", "homotopy_class", "terminated"):
        np.testing.assert_array_equal(getattr(out, name), getattr(ref, name), err_msg=name)
    np.testing.assert_allclose(out.ret, ref.ret, rtol=1e-5)


def test_the_queue_steps_its_workers_not_every_lane(lanes):
    weights, keys, params, _ = lanes
    jaxpr = jax.make_jaxpr(lambda w, k, p: run_episodes(ENV, policy_of, w, k, p, 5))(weights, keys, params)
    (loop,) = [e for e in jaxpr.jaxpr.eqns if e.primitive.name == "while"]
    assert loop.outvars[-1].aval.shape == (LANES,)  # the summaries of every episode …
    assert any(v.aval.shape == (5,) for v in loop.outvars)  # … stepped by 5 workers
