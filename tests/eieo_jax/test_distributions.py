"""Policy distributions against hand-computed values, and the static choice from the action space."""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eieo_jax import distributions as D
from envs.spaces import Box, Discrete


def test_gaussian_log_prob_entropy_mode_and_clipping():
    g = D.Gaussian(2, -0.5, 0.5)
    mean, log_std = jnp.array([[0.0, 1.0]]), jnp.array([0.0, math.log(2.0)])
    a = jnp.array([[1.0, 1.0]])
    expected = (-0.5 - 0.5 * math.log(2 * math.pi)) + (-math.log(2.0) - 0.5 * math.log(2 * math.pi))
    assert float(g.log_prob(mean, log_std, a)[0]) == pytest.approx(expected, rel=1e-6)
    ent = g.entropy(mean, jnp.zeros(2))
    chex.assert_shape(ent, (1,))
    assert float(ent[0]) == pytest.approx(2 * 1.4189385, rel=1e-6)
    np.testing.assert_allclose(g.mode(mean), [[0.0, 0.5]])  # the clipped mean
    np.testing.assert_allclose(g.to_env(jnp.array([-3.0, 0.2])), [-0.5, 0.2])


def test_gaussian_samples_are_unclipped_with_the_right_spread():
    g = D.Gaussian(1, -0.1, 0.1)
    x = g.sample(jax.random.key(0), jnp.zeros((20000, 1)), jnp.log(jnp.array([2.0])))
    assert float(jnp.max(jnp.abs(x))) > 1.0  # stored unclipped
    assert float(jnp.std(x)) == pytest.approx(2.0, rel=0.03)


def test_categorical_log_prob_entropy_mode_sample():
    c = D.Categorical(4)
    logits = jnp.log(jnp.array([[0.1, 0.2, 0.3, 0.4]]))
    np.testing.assert_allclose(c.log_prob(logits, None, jnp.array([2])), [math.log(0.3)], rtol=1e-6)
    p = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(c.entropy(logits), [-(p * np.log(p)).sum()], rtol=1e-6)
    assert int(c.mode(logits)[0]) == 3
    draws = c.sample(jax.random.key(1), jnp.broadcast_to(logits, (40000, 4)))
    chex.assert_type(draws, jnp.int32)
    np.testing.assert_allclose(np.bincount(np.asarray(draws), minlength=4) / 40000, p, atol=0.01)


def test_distribution_is_chosen_from_the_space():
    assert D.for_space(Box(-1.0, 1.0, 3)) == D.Gaussian(3, -1.0, 1.0)
    assert D.for_space(Discrete(4)) == D.Categorical(4)
    with pytest.raises(TypeError):
        D.for_space("box")
    with pytest.raises(ValueError):
        Discrete(1)
    with pytest.raises(ValueError):
        Box(1.0, -1.0, 2)
