"""The fast minibatch shuffle is jax.random.permutation, value for value."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from eieo_jax import shuffle


@pytest.mark.parametrize("n", [1, 2, 7, 64, 1000, 1024, 2048, 3000])
def test_permutation_matches_jax(n):
    keys = jax.random.split(jax.random.key(n), 300)
    ours = jax.jit(jax.vmap(lambda k: shuffle.permutation(k, n)))(keys)
    theirs = jax.jit(jax.vmap(lambda k: jax.random.permutation(k, n)))(keys)
    assert ours.dtype == theirs.dtype
    np.testing.assert_array_equal(ours, theirs)


def _reference_argsort(keys):
    return lax.sort_key_val(keys, jnp.arange(keys.shape[-1]))[1]


@pytest.mark.parametrize("n", [16, 1024])
def test_stable_argsort_orders_ties_and_shared_high_bits_by_index(n):
    rng = np.random.default_rng(0)
    argsort = jax.jit(jax.vmap(shuffle.stable_argsort))
    # few distinct values: long runs of equal keys, and equal high bits with different low bits (the packed word
    # keeps only the high bits, so these need the transposition passes)
    few = rng.choice(np.array([5, 6, 7, 2**31, 2**31 + 3], np.uint32), size=(50, n))
    low_only = rng.integers(0, 2**12, size=(50, n), dtype=np.uint32)
    full = rng.integers(0, 2**32, size=(50, n), dtype=np.uint32)
    for keys in (few, low_only, full, full[:, ::-1].copy()):
        keys = jnp.asarray(keys)
        np.testing.assert_array_equal(argsort(keys), jax.vmap(_reference_argsort)(keys))


def test_large_sizes_defer_to_jax():
    n = shuffle.MAX_PACKED + 1
    key = jax.random.key(1)
    np.testing.assert_array_equal(shuffle.permutation(key, n), jax.random.permutation(key, n))
