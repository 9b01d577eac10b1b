"""Loss terms against small hand-computed values."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eieo_jax import losses
from eieo_jax.distributions import Gaussian


def test_gae_hand_computed():
    # T = 3, one env; the episode ends at t = 1, so t = 0..1 and t = 2 are separate chains.
    rewards = jnp.array([1.0, 2.0, 3.0])
    values = jnp.array([0.5, 0.5, 0.5])
    next_values = jnp.array([0.5, 0.0, 1.0])  # V(s1), terminal, V(s_last)
    dones = jnp.array([0.0, 1.0, 0.0])
    adv, ret = losses.gae(rewards, values, next_values, dones, 0.9, 0.8)
    # deltas: 0.95, 1.5, 3.4; adv2 = 3.4; adv1 = 1.5 (chain cut); adv0 = 0.95 + 0.72 * 1.5
    np.testing.assert_allclose(adv, [2.03, 1.5, 3.4], rtol=1e-6)
    np.testing.assert_allclose(ret, adv + values, rtol=1e-6)


def test_ppo_terms_hand_computed():
    mean, log_std = jnp.zeros((2, 1)), jnp.zeros(1)
    action = jnp.array([[0.3], [-0.7]])
    new_lp = Gaussian(1, -1.0, 1.0).log_prob(mean, log_std, action)
    batch = losses.PPOBatch(
        obs=jnp.zeros((2, 7)), action=action,
        log_prob=new_lp - jnp.log(jnp.array([1.5, 0.5])),  # ratios 1.5 and 0.5
        value=jnp.array([0.5, 0.5]), advantage=jnp.array([3.0, 1.0]),  # normalised to [1, -1]
        ret=jnp.array([2.0, 0.0]))
    policy, value, approx_kl, clip_frac = losses.ppo_terms(
        new_lp, jnp.array([1.0, 0.0]), batch, clip_eps=0.2, vf_clip=0.2)
    # sample 0: A=1, ρ=1.5 -> max(-1.5, -1.2) = -1.2; sample 1: A=-1, ρ=0.5 -> max(0.5, 0.8) = 0.8
    assert float(policy) == pytest.approx(-0.2, abs=1e-6)
    # clipped values 0.7, 0.3: max((1-2)², (0.7-2)²) = 1.69, max(0, 0.09) = 0.09 -> 0.5 * mean = 0.445
    assert float(value) == pytest.approx(0.445, abs=1e-6)
    assert float(clip_frac) == 1.0
    assert float(approx_kl) == pytest.approx(0.5 * (math.log(1.5) ** 2 + math.log(0.5) ** 2) / 2, rel=1e-5)


def test_l2sp_hand_computed():
    params = {"a": jnp.array([1.0, 2.0]), "b": jnp.array([[3.0]])}
    anchor = {"a": jnp.array([0.0, 0.0]), "b": jnp.array([[1.0]])}
    # distance: mean(1, 4) + 4 = 6.5; decay: mean(1, 4) + 9 = 11.5
    assert float(losses.l2sp_penalty(params, anchor, 0.1, 0.01)) == pytest.approx(0.765, rel=1e-6)


def test_l2sp_at_source_is_exactly_weight_decay():
    params = {"w": jax.random.normal(jax.random.key(0), (7, 64)), "b": jnp.arange(3.0)}
    decay = sum(float(jnp.mean(p**2)) for p in jax.tree.leaves(params))
    assert float(losses.l2sp_penalty(params, params, 0.01, 5e-4)) == pytest.approx(5e-4 * decay, rel=1e-6)
    # and the distance part's gradient vanishes there: only the decay gradient remains
    g = jax.grad(lambda p: losses.l2sp_penalty(p, params, 0.01, 0.0))(params)
    assert all(float(jnp.max(jnp.abs(x))) == 0.0 for x in jax.tree.leaves(g))


def _with_singular_values(s, n, h, key):
    ku, kv = jax.random.split(key)
    u, _ = jnp.linalg.qr(jax.random.normal(ku, (n, len(s))))
    v, _ = jnp.linalg.qr(jax.random.normal(kv, (h, len(s))))
    return u @ jnp.diag(jnp.asarray(s)) @ v.T


@pytest.mark.parametrize("n,h", [(32, 64), (80, 16)])
def test_bss_known_singular_values(n, h):
    s = np.linspace(3.0, 0.5, min(n, h))
    f = _with_singular_values(s, n, h, jax.random.key(1))
    np.testing.assert_allclose(losses.smallest_singular_values_sq(f, 1), [0.25], rtol=1e-4)
    np.testing.assert_allclose(losses.smallest_singular_values_sq(f, 2), [0.25, s[-2] ** 2], rtol=1e-4)
    assert float(losses.bss_penalty((f, 2 * f), 1e-3)) == pytest.approx(1e-3 * (0.25 + 1.0), rel=1e-4)
    # gradient of σ_min² is 2σ u vᵀ: compare with the SVD's
    g = jax.grad(lambda x: losses.smallest_singular_values_sq(x, 1)[0])(f)
    g_svd = jax.grad(lambda x: jnp.linalg.svd(x, compute_uv=False)[-1] ** 2)(f)
    np.testing.assert_allclose(g, g_svd, atol=1e-4)


def test_bss_smallest_singular_value_against_float64_svd():
    """The k = 1 path (tridiagonal bisection + inverse iteration) on feature-like matrices: well conditioned,
    tall, and rank-deficient (duplicate rows, as states repeated in a minibatch), all vmapped at once."""
    rng = np.random.default_rng(0)
    cases = {"wide": np.tanh(rng.normal(size=(64, 32, 64))), "tall": np.tanh(rng.normal(size=(16, 128, 64)))}
    dup = np.tanh(rng.normal(size=(64, 32, 64)))
    dup[:, 16:] = dup[:, :16]
    cases["duplicate rows"] = dup
    for name, m in cases.items():
        s = np.linalg.svd(m, compute_uv=False)
        got = np.asarray(jax.jit(jax.vmap(lambda f: losses.smallest_singular_values_sq(f, 1)))(
            jnp.asarray(m, jnp.float32)))[:, 0]
        # absolute error at the float32 Gram matrix's rounding (~ε·λ_max), like a float32 eigh
        np.testing.assert_array_less(np.abs(got - s[:, -1] ** 2), 1e-6 * s[:, 0] ** 2, err_msg=name)
        if name != "duplicate rows":
            np.testing.assert_allclose(got, s[:, -1] ** 2, rtol=2e-5, err_msg=name)
    zero = jnp.zeros((32, 64))
    assert float(losses.smallest_singular_values_sq(zero, 1)[0]) == 0.0
    assert bool(jnp.all(jnp.isfinite(jax.grad(lambda x: losses.bss_penalty((x,), 1e-3))(zero))))


def test_bss_gradient_finite_for_repeated_singular_values():
    f = _with_singular_values(np.ones(32), 32, 64, jax.random.key(2))
    g = jax.grad(lambda x: losses.bss_penalty((x,), 1e-3))(f)
    assert bool(jnp.all(jnp.isfinite(g)))


def test_l2sp_grad_is_the_penalty_gradient_and_skips_the_statistics():
    keys = jax.random.split(jax.random.key(3), 4)
    params = {"pi": {"w": jax.random.normal(keys[0], (7, 5)), "b": jax.random.normal(keys[1], (5,))},
              "obs_norm": {"mean": jnp.ones(7), "var": jnp.full(7, 2.0), "count": jnp.asarray(3.0)}}
    anchor = jax.tree.map(lambda x: x + jax.random.normal(keys[2], x.shape), params)
    want = jax.grad(losses.l2sp_penalty)(params, anchor, 0.3, 0.02)
    got = losses.l2sp_grad(params, anchor, 0.3, 0.02)
    assert jax.tree.structure(got) == jax.tree.structure(params)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(g, w, rtol=1e-6, atol=1e-7)
    assert all(float(jnp.max(jnp.abs(x))) == 0.0 for x in jax.tree.leaves(got["obs_norm"]))
