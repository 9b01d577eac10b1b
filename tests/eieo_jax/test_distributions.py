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


def test_distribution_is_chosen_from_the_space_and_the_policy_name():
    assert D.for_space(Box(-1.0, 1.0, 3)) == D.ClippedGaussian(3, -1.0, 1.0)  # the default
    assert D.for_space(Box(-1.0, 1.0, 3), "gaussian") == D.Gaussian(3, -1.0, 1.0)
    assert D.for_space(Box(-2.0, 2.0, 1), "bounded") == D.BoundedGaussian(1, -2.0, 2.0)
    assert D.for_space(Box(-2.0, 2.0, 1), "capg") == D.ClippedGaussian(1, -2.0, 2.0)
    assert D.for_space(Discrete(4), "gaussian") == D.Categorical(4)
    with pytest.raises(TypeError):
        D.for_space("box")
    with pytest.raises(ValueError, match="unknown policy 'beta'"):
        D.for_space(Box(-1.0, 1.0, 3), "beta")
    with pytest.raises(ValueError, match="finite box"):
        D.TanhGaussian(1, -float("inf"), float("inf"))
    with pytest.raises(ValueError):
        Discrete(1)
    with pytest.raises(ValueError):
        Box(1.0, -1.0, 2)


BOUNDED = [D.TanhGaussian(2, -0.04, 0.04), D.BoundedGaussian(2, -0.04, 0.04), D.ClippedGaussian(2, -0.04, 0.04)]


@pytest.mark.parametrize("dist", BOUNDED, ids=lambda d: d.name)
def test_bounded_policies_keep_env_actions_and_modes_in_the_box(dist):
    pi = jnp.broadcast_to(jnp.array([8.0, -0.3]), (4000, 2))  # dim 0 deep past the bound
    a = dist.to_env(dist.sample(jax.random.key(0), pi, jnp.zeros(2)))
    assert float(jnp.max(jnp.abs(a))) <= 0.04 + 1e-7
    assert np.all(np.abs(np.asarray(dist.mode(pi))) <= 0.04 + 1e-7)
    # the box's normalised units: log_std = 0 explores about half the box, not 25x the bound
    assert 0.005 < float(jnp.std(a[:, 1])) < 0.04


def test_tanh_log_prob_is_the_density_of_the_squashed_action():
    d = D.TanhGaussian(1, -0.5, 0.5)
    u = jnp.linspace(-9.0, 9.0, 200_001)[:, None]
    density = jnp.exp(d.log_prob(jnp.full_like(u, 0.7), jnp.array([math.log(0.6)]), u))
    assert float(jnp.trapezoid(density, d.to_env(u)[:, 0])) == pytest.approx(1.0, abs=1e-4)
    # a single value by hand: N(u; μ, σ) / (h (1 − tanh² u)) at u = 0.2, μ = 0.7, σ = 0.6, h = 0.5
    ref = (math.exp(-0.5 * (0.5 / 0.6) ** 2) / (0.6 * math.sqrt(2 * math.pi))) / (0.5 * (1 - math.tanh(0.2) ** 2))
    got = float(jnp.exp(d.log_prob(jnp.array([[0.7]]), jnp.array([math.log(0.6)]), jnp.array([[0.2]])))[0])
    assert got == pytest.approx(ref, rel=1e-5)
    # the entropy's Jacobian term (at the mode) falls as the mean saturates: the bonus pulls it back
    ent = d.entropy(jnp.array([[4.0], [0.0]]), jnp.zeros(1))
    assert float(ent[0]) < float(ent[1]) - 5


def test_capg_log_prob_is_tail_mass_at_the_bounds_and_density_inside():
    d = D.ClippedGaussian(1, -1.0, 1.0)
    pi, log_std = jnp.array([[0.3]]), jnp.array([math.log(0.5)])
    from scipy.stats import norm

    at_high = float(jnp.exp(d.log_prob(pi, log_std, jnp.array([[1.0]])))[0])
    at_low = float(jnp.exp(d.log_prob(pi, log_std, jnp.array([[-1.0]])))[0])
    inside = float(jnp.exp(d.log_prob(pi, log_std, jnp.array([[0.1]])))[0])
    assert at_high == pytest.approx(norm.sf(1.0, 0.3, 0.5), rel=1e-5)
    assert at_low == pytest.approx(norm.cdf(-1.0, 0.3, 0.5), rel=1e-5)
    assert inside == pytest.approx(norm.pdf(0.1, 0.3, 0.5), rel=1e-5)
    samples = d.sample(jax.random.key(2), jnp.broadcast_to(pi, (20000, 1)), log_std)
    assert float(jnp.mean(samples == 1.0)) == pytest.approx(norm.sf(1.0, 0.3, 0.5), abs=0.01)


def test_saturation_flags_a_mean_past_the_bound_in_sigmas():
    g = D.Gaussian(2, -1.0, 1.0)
    sat = g.saturation(jnp.array([[5.91, 0.2]]), jnp.log(jnp.array([0.96, 1.0])))
    np.testing.assert_array_equal(np.asarray(sat.pinned), [[True, False]])
    assert float(sat.excess[0, 0]) == pytest.approx((5.91 - 1.0) / 0.96, rel=1e-5)  # the measured Fetch source
    assert float(sat.excess[0, 1]) < 0
    t = D.TanhGaussian(1, -1.0, 1.0).saturation(jnp.array([[3.0], [0.5]]), jnp.zeros(1))
    np.testing.assert_array_equal(np.asarray(t.pinned)[:, 0], [True, False])  # tanh(3) = 0.995 > 0.98
