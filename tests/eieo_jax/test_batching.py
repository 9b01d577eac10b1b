"""cond_any: lax.cond's results lane by lane, and a real branch in the vmapped program; fold_lanes: the plain
vmap's results lane by lane, every enclosing vmap's lanes in one call. (Both sides are
jitted: eager and jitted sampling can differ in the last bit.)"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eieo_jax.batching import batched_like, cond_any, fold_lanes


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



def countdown(n, w, key):
    """A while_loop of ``n`` steps (an episode of length ``n``): its steps, a sum and a draw."""
    def body(c):
        i, total, k = c
        k, sub = jax.random.split(k)
        return i + 1, total + w * jax.random.uniform(sub), k
    i, total, _ = jax.lax.while_loop(lambda c: c[0] < n, body, (jnp.int32(0), jnp.float32(0.0), key))
    return {"steps": i, "total": total}


def test_fold_lanes_sees_every_enclosing_lane_at_once_and_equals_vmap():
    n = (jnp.arange(24).reshape(2, 3, 4) * 5) % 7  # lanes: 2 × 3 × 4 = 24
    w = jnp.arange(3.0) + 1.0  # batched over the middle level only
    keys = jax.random.split(jax.random.key(1), 4)  # over the innermost level only
    seen = []

    def lanes(n, w, k):
        seen.append((n.shape, w.shape, k.shape))
        return jax.vmap(countdown)(n, w, k)

    nest = lambda f: jax.vmap(jax.vmap(jax.vmap(f, in_axes=(0, None, 0)), in_axes=(0, 0, None)),  # noqa: E731
                              in_axes=(0, None, None))
    folded = nest(lambda n, w, k: fold_lanes(lanes, n, w, k))
    assert_same(jax.jit(folded)(n, w, keys), jax.jit(nest(countdown))(n, w, keys))
    assert ((24,), (24,), (24,)) in seen, seen  # one call with all 24 lanes, unbatched operands broadcast
    seen.clear()
    one = jax.jit(lambda n, w, k: fold_lanes(lanes, n, w, k))(n[0, 0, 0], w[0], keys[0])  # unbatched: one lane
    assert_same(one, jax.jit(countdown)(n[0, 0, 0], w[0], keys[0]))
    assert seen == [((1,), (1,), (1,))]
