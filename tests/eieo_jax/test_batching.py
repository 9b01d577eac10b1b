"""cond_any: lax.cond's results lane by lane, and a real branch in the vmapped program. (Both sides are jitted:
eager and jitted sampling can differ in the last bit.)"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eieo_jax.batching import batched_like, cond_any


def rare(key, x, y):
    return {"a": jax.random.normal(key, (3,)) + x, "b": y * 2.0}


def common(key, x, y):
    return {"a": jnp.zeros(3) + x, "b": y}


def ours(p, key, x, y):
    return cond_any(p, rare, common, key, x, y)


def plain(p, key, x, y):
    return jax.lax.cond(p, rare, common, key, x, y)


KEYS = jax.random.split(jax.random.key(0), 4)
X = jnp.arange(4.0)
Y = jnp.float32(3.0)
LANES = (0, 0, 0, None)  # y is shared by the batch


def assert_same(a, b):
    jax.tree.map(np.testing.assert_array_equal, a, b)


def test_equals_lax_cond_lane_by_lane():
    for pred in (jnp.array([True, False, False, True]), jnp.zeros(4, bool), jnp.ones(4, bool)):
        assert_same(jax.jit(jax.vmap(ours, in_axes=LANES))(pred, KEYS, X, Y),
                    jax.jit(jax.vmap(plain, in_axes=LANES))(pred, KEYS, X, Y))
    for pred in (True, False):  # one predicate for the batch
        shared = (None, 0, 0, None)
        assert_same(jax.jit(jax.vmap(ours, in_axes=shared))(pred, KEYS, X, Y),
                    jax.jit(jax.vmap(plain, in_axes=shared))(pred, KEYS, X, Y))
    assert_same(jax.jit(ours)(True, KEYS[0], X[0], Y), jax.jit(plain)(True, KEYS[0], X[0], Y))  # unbatched


def test_nested_vmap_and_scan():
    pred = jnp.stack([jnp.array([True, False, False, True]), jnp.array([False, False, False, False])])
    args = (pred, jnp.stack([KEYS, KEYS]), jnp.stack([X, X + 1.0]), Y)
    nest = lambda f: jax.vmap(jax.vmap(f, in_axes=LANES), in_axes=LANES)  # noqa: E731
    assert_same(jax.jit(nest(ours))(*args), jax.jit(nest(plain))(*args))

    def count(c, i):  # the predicate from the (unbatched) scan index, the operand batched
        c = cond_any(i % 2 == 0, lambda c: c + 1.0, lambda c: c, c)
        return c, c

    final, steps = jax.vmap(lambda c: jax.lax.scan(count, c, jnp.arange(4)))(jnp.zeros(2))
    np.testing.assert_array_equal(final, [2.0, 2.0])
    np.testing.assert_array_equal(steps, [[1.0, 1.0, 2.0, 2.0]] * 2)


def test_a_batched_predicate_keeps_the_branch():
    pred = jnp.array([True, False, False, True])
    branches = lambda f: jax.jit(jax.vmap(f, in_axes=LANES)).lower(pred, KEYS, X, Y).as_text().count("stablehlo.case")  # noqa: E731
    assert branches(plain) == 0  # lax.cond under vmap is a select: both branches always run
    assert branches(ours) >= 1


def test_batched_like_is_the_identity_and_batches_every_leaf_under_vmap():
    tree = {"zeros": jnp.zeros(3), "count": jnp.asarray(7, jnp.int32), "flag": jnp.asarray(False)}
    key = jax.random.key(0)
    same = batched_like(tree, key)
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)) and a.dtype == b.dtype, same, tree))
    keys = jax.random.split(key, 4)
    # inside vmap the leaves come out batched: a scan carry started from them needs no second fixpoint pass, and
    # out_axes=None (an unbatched output) is refused for them
    out = jax.vmap(lambda k: batched_like(tree, k))(keys)
    assert out["zeros"].shape == (4, 3) and out["count"].shape == (4,) and out["flag"].dtype == jnp.bool_
    assert np.all(np.asarray(out["count"]) == 7)
    with pytest.raises(ValueError):
        jax.vmap(lambda k: batched_like(tree, k)["count"], out_axes=None)(keys)
    jax.vmap(lambda k: tree["count"], out_axes=None)(keys)  # the same leaf without it stays unbatched
