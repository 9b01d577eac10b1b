"""The minibatch shuffle: ``jax.random.permutation(key, n)``, the same values for the same key, 2.6–3.5× faster on
CPU (1,024 entries: 177 → 69 µs for one, 5.6 → 1.6 ms for 32 vmapped; ``/tmp`` microbenchmark, 2-core EPYC).

``jax.random.permutation`` sorts ``(random u32 key, index)`` pairs with a stable two-operand sort, and XLA:CPU runs a
two-operand sort through its generic comparator (~180 µs for 1,024 entries, the peers' batch: about 8 % of a
1-run PPO update). A single-operand ``u32`` sort takes XLA:CPU's native path instead. So :func:`stable_argsort`
sorts one packed word per entry (the key's high bits above the entry's index), which orders the entries by
``(key, index)`` except inside runs whose keys share those high bits; a few odd–even transposition passes (a
``while_loop`` that stops when the order is right, usually at once) restore the exact ``(key, index)`` order.
Results are therefore bit-identical to JAX's (``tests/eieo_jax/test_shuffle.py`` checks thousands of keys and
forced ties).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

#: above this size the packed word keeps too few key bits (long tie runs): defer to jax.random.permutation
MAX_PACKED = 2**14


def stable_argsort(keys: jax.Array) -> jax.Array:
    """The stable ascending argsort of ``keys: u32[n]`` (``i32[n]``; ``n`` static, ≤ :data:`MAX_PACKED`): equal
    keys keep their index order, as ``lax.sort_key_val(keys, arange(n))`` orders them."""
    n = keys.shape[-1]
    bits = max(1, (n - 1).bit_length())  # static: index bits in the packed word
    low = np.uint32((1 << bits) - 1)
    idx = jnp.arange(n, dtype=jnp.uint32)
    order = (lax.sort((keys & ~low) | idx) & low).astype(jnp.int32)
    positions = jnp.arange(n)

    def before(key_a, idx_a, key_b, idx_b):  # (key, index)_a < (key, index)_b
        return (key_a < key_b) | ((key_a == key_b) & (idx_a < idx_b))

    def out_of_order(order):
        k = keys[order]
        return jnp.any(before(k[1:], order[1:], k[:-1], order[:-1]))

    def transpose_pairs(order, parity: int):  # compare-and-swap the pairs (p, p + 1), p ≡ parity (mod 2)
        partner = positions + 1 - 2 * ((positions - parity) % 2)
        valid = (partner >= 0) & (partner < n)
        partner = jnp.clip(partner, 0, n - 1)
        mine, theirs = order, order[partner]
        theirs_first = before(keys[theirs], theirs, keys[mine], mine)
        swap = valid & jnp.where(positions < partner, theirs_first, ~theirs_first)
        return jnp.where(swap, theirs, mine)

    return lax.while_loop(out_of_order, lambda o: transpose_pairs(transpose_pairs(o, 0), 1), order)


def permutation(key: jax.Array, n: int) -> jax.Array:
    """``jax.random.permutation(key, n)`` (``i32[n]``, ``n`` static): the same rounds, keys and order as JAX's
    ``_shuffle``, with :func:`stable_argsort` in place of the two-operand sort."""
    if n > MAX_PACKED:
        return jax.random.permutation(key, n)
    rounds = int(np.ceil(3 * np.log(max(1, n)) / np.log(np.iinfo(np.uint32).max)))  # JAX's static rule
    x = None  # jnp.arange(n): the first round's result is its order itself
    for _ in range(rounds):
        key, subkey = jax.random.split(key)
        order = stable_argsort(jax.random.bits(subkey, (n,), jnp.uint32))
        x = order if x is None else x[order]
    return jnp.arange(n) if x is None else x
