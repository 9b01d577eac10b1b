"""Control flow that stays control flow under ``vmap``.

``lax.cond`` with a batched predicate becomes a ``select``: both branches run for every lane, every time. For
work that a run needs rarely (resetting its training envs at a curriculum stage switch), :func:`cond_any` keeps
the branch: the batch computes the rare branch only when at least one of its lanes takes it, and then selects
lane by lane. A per-run function stays per-run (no axis names, no knowledge of the batch); the choice is made in
the batching rule (:func:`jax.custom_batching.custom_vmap`).
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

from envs.core import batched_like  # noqa: F401 - lives with the episode loop, which needs it (envs imports no eieo_jax)


def cond_any(pred: jax.Array, true_fn: Callable, false_fn: Callable, *operands: Any) -> Any:
    """``lax.cond(pred, true_fn, false_fn, *operands)``; under ``vmap`` with a batched ``pred`` (b[B]), the batch
    runs ``true_fn`` (vmapped) only when ``any(pred)``, and takes each lane's output from the branch its own
    ``pred`` picks. Results equal ``lax.cond``'s lane by lane.

    ``true_fn`` and ``false_fn`` must be pure functions of ``operands`` (no closure over traced values: the
    batching rule vmaps them over the operands it is given) with outputs of the same structure, shapes and dtypes.
    """

    @jax.custom_batching.custom_vmap
    def branch(pred, *ops):
        return jax.lax.cond(pred, true_fn, false_fn, *ops)

    @branch.def_vmap
    def _batched(axis_size, in_batched, pred, *ops):
        pred_batched, *ops_batched = in_batched
        in_axes = tuple(jax.tree.map(lambda b: 0 if b else None, tree) for tree in ops_batched)
        on_true = jax.vmap(true_fn, in_axes=in_axes, axis_size=axis_size)
        on_false = jax.vmap(false_fn, in_axes=in_axes, axis_size=axis_size)
        if not pred_batched:  # one decision for the whole batch: an ordinary branch
            out = jax.lax.cond(pred, on_true, on_false, *ops)
        else:
            def some_lanes(*ops):
                new, old = on_true(*ops), on_false(*ops)
                return jax.tree.map(lambda a, b: jnp.where(pred.reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
                                    new, old)

            out = jax.lax.cond(jnp.any(pred), some_lanes, on_false, *ops)
        return out, jax.tree.map(lambda _: True, out)

    return branch(pred, *operands)


def fold_lanes(lanes: Callable, *operands: Any) -> Any:
    """``lanes`` applied to ``operands`` as one lane; under ``vmap`` (any number of levels), the lanes of every
    enclosing ``vmap`` folded into one leading axis of ``L`` lanes: ``lanes(*ops)`` receives every leaf with a
    leading ``[L]`` (unbatched operands broadcast) and returns outputs with a leading ``[L]``.

    For a function that needs the whole batch at once to schedule its work (:func:`envs.core.run_episodes`
    queues a device's evaluation episodes over a few workers) but is called per run, per task and per episode,
    from code that knows nothing of the batch. ``lanes`` must be a pure function of its operands (no closure over
    traced values)."""

    @jax.custom_batching.custom_vmap
    def call(*ops):  # every leaf with a leading lane axis
        return lanes(*ops)

    @call.def_vmap
    def _fold(axis_size, in_batched, *ops):  # [B, L, ...] → [B·L, ...] → call → [B, L, ...]
        leaves, treedef = jax.tree.flatten(ops)
        batched = jax.tree.leaves(tuple(in_batched))
        leaves = [x if b else jnp.broadcast_to(x, (axis_size,) + x.shape) for x, b in zip(leaves, batched)]
        n = leaves[0].shape[1]
        out = call(*jax.tree.unflatten(treedef, [x.reshape((axis_size * n,) + x.shape[2:]) for x in leaves]))
        out = jax.tree.map(lambda x: x.reshape((axis_size, n) + x.shape[1:]), out)
        return out, jax.tree.map(lambda _: True, out)

    out = call(*jax.tree.map(lambda x: jnp.asarray(x)[None], operands))
    return jax.tree.map(lambda x: x[0], out)
