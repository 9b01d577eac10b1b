"""Ease-In-Ease-Out curricula as tables of stages (DESIGN §4, PAPER "Method").

A curriculum is a :class:`~eieo_jax.ppo.Curriculum`: ``K`` rows of ``EnvParams`` — row 0 the relaxed task
(barrier penalty removed, the barrier states kept), the last row the target task — and a convergence threshold
per row. The trainer keeps the stage index in its state and gathers the row by traced indexing, so one compiled
program serves every schedule with the same number of rows (pad shorter ones with :func:`pad`).

Builders validate the schedule on the host, before anything is traced, and raise ``ValueError`` naming the bad
value:

* :func:`reward_weight` — penalty ``α_k·M`` with ``0 < α_1 < … < α_K = 1``;
* :func:`barrier_scale` — the barrier grows continuously (Nav1 sizes ``[4, 7]``), ending at the target size;
* :func:`barrier_widths` — several barriers grow (Nav2 ``(lower, upper)`` widths, SPEC §3.5 forward/backward);
* :func:`barrier_set` — nested barrier-cell masks ``S_b1 ⊂ … ⊂ S_bK = S_b``.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from eieo_jax.ppo import Curriculum


def relaxed(target: Any) -> Any:
    """The relaxed task: the target with every barrier cell's penalty off (never a zero-size barrier)."""
    return target.replace(barrier_mask=jnp.zeros_like(target.barrier_mask))


def _table(rows: Sequence[Any], thresholds: Sequence[float]) -> Curriculum:
    if len(thresholds) != len(rows):
        raise ValueError(f"need one threshold per stage: {len(rows)} stages (relaxed stage included), "
                         f"got {len(thresholds)} thresholds")
    return Curriculum(
        stages=jax.tree.map(lambda *x: jnp.stack(x), *rows),
        thresholds=jnp.asarray(thresholds, jnp.float32),
        n_stages=jnp.asarray(len(rows), jnp.int32),
    )


def _increasing(values: Sequence[float], name: str, last: float, lower: float = 0.0) -> list[float]:
    values = [float(v) for v in values]
    if not values:
        raise ValueError(f"{name} schedule is empty; it must end at the target value {last}")
    for i, v in enumerate(values):
        prev = lower if i == 0 else values[i - 1]
        if not v > prev:
            raise ValueError(f"{name} schedule must be strictly increasing from {lower}: "
                             f"{name}[{i}] = {v} after {prev} in {values}")
    if not np.isclose(values[-1], last):
        raise ValueError(f"{name} schedule must end at the target value {last}, got {values[-1]} in {values}")
    return values


def reward_weight(target: Any, alphas: Sequence[float], thresholds: Sequence[float]) -> Curriculum:
    """Relaxed stage, then the target with penalty weights ``alphas`` (increasing, ending at 1).

    ``thresholds``: one per stage including the relaxed one (``len(alphas) + 1``)."""
    alphas = _increasing(alphas, "alpha", 1.0)
    rows = [relaxed(target)] + [target.replace(barrier_alpha=jnp.asarray(a, target.barrier_alpha.dtype))
                                for a in alphas]
    return _table(rows, thresholds)


def barrier_scale(target: Any, values: Sequence[float], thresholds: Sequence[float],
                  field: str = "barrier_size") -> Curriculum:
    """Relaxed stage, then the full penalty on a barrier grown through ``values`` of ``field`` (increasing,
    ending at the target's value). Nav1 size 7: ``barrier_scale(target, [4, 7], ...)``."""
    full = np.asarray(getattr(target, field))
    if full.ndim != 0:
        raise ValueError(f"barrier_scale needs a scalar field; {field!r} has shape {full.shape}")
    values = _increasing(values, field, float(full))
    dtype = getattr(target, field).dtype
    rows = [relaxed(target)] + [target.replace(**{field: jnp.asarray(v, dtype)}) for v in values]
    return _table(rows, thresholds)


def barrier_widths(target: Any, widths: Sequence[Sequence[float]], thresholds: Sequence[float],
                   field: str = "barrier_scale") -> Curriculum:
    """Relaxed stage, then the full penalty on barriers of widths ``widths[k]`` (one vector per stage, e.g.
    Navigation 2's ``(lower, upper)``). Each stage must be ≥ the one before in every component and larger in at
    least one; the last must equal the target's widths. Width 0 removes a barrier."""
    full = np.asarray(getattr(target, field), float)
    rows_w = [np.asarray(w, float) for w in widths]
    if not rows_w:
        raise ValueError(f"{field} schedule is empty; it must end at the target value {full.tolist()}")
    for i, w in enumerate(rows_w):
        if w.shape != full.shape:
            raise ValueError(f"{field}[{i}] = {w.tolist()} has shape {w.shape}, the target's is {full.shape}")
        if np.any(w < 0) or np.any(w > full + 1e-9):
            raise ValueError(f"{field}[{i}] = {w.tolist()} must lie between 0 and the target {full.tolist()}")
        prev = np.zeros_like(full) if i == 0 else rows_w[i - 1]
        if np.any(w < prev) or not np.any(w > prev):
            raise ValueError(f"{field} schedule must grow: stage {i} = {w.tolist()} after {prev.tolist()}")
    if not np.allclose(rows_w[-1], full):
        raise ValueError(f"{field} schedule must end at the target {full.tolist()}, got {rows_w[-1].tolist()}")
    dtype = getattr(target, field).dtype
    rows = [relaxed(target)] + [target.replace(**{field: jnp.asarray(w, dtype)}) for w in rows_w]
    return _table(rows, thresholds)


def barrier_set(target: Any, masks: Sequence[Sequence[bool]], thresholds: Sequence[float]) -> Curriculum:
    """Relaxed stage, then the full penalty on nested cell sets ``masks`` (each a superset of the one before,
    the last equal to the target's mask)."""
    full = np.asarray(target.barrier_mask, bool)
    masks = [np.asarray(m, bool) for m in masks]
    if not masks:
        raise ValueError("barrier-set schedule is empty; it must end at the full barrier set")
    for i, m in enumerate(masks):
        if m.shape != full.shape:
            raise ValueError(f"mask {i} has shape {m.shape}, the barrier has {full.shape} cells")
        if not m.any():
            raise ValueError(f"mask {i} is empty; the relaxed stage is added automatically")
        if i and not np.all(masks[i - 1] <= m):
            raise ValueError(f"barrier sets must be nested: mask {i - 1} is not a subset of mask {i}")
    if not np.array_equal(masks[-1], full):
        raise ValueError("the last barrier set must be the full barrier set (the target's mask)")
    rows = [relaxed(target)] + [target.replace(barrier_mask=jnp.asarray(m)) for m in masks]
    return _table(rows, thresholds)


def single(target: Any, threshold: float = float("inf")) -> Curriculum:
    """No curriculum: train on the target alone (one stage)."""
    return Curriculum.single(target, threshold)


def pad(curriculum: Curriculum, n_rows: int) -> Curriculum:
    """Pad a table to ``n_rows`` by repeating its last row (never reached: ``n_stages`` is unchanged)."""
    k = curriculum.thresholds.shape[0]
    if k > n_rows:
        raise ValueError(f"curriculum has {k} stages, more than the {n_rows} rows of the program")
    idx = jnp.minimum(jnp.arange(n_rows), k - 1)
    return Curriculum(stages=jax.tree.map(lambda x: x[idx], curriculum.stages),
                      thresholds=curriculum.thresholds[idx], n_stages=curriculum.n_stages)
