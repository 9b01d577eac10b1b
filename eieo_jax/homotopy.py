"""Algorithm 2 of the paper: find a first barrier set ``S_b1`` by halving, then a nested barrier-set schedule.

The reference code never implemented it (SPEC §1.4); this follows the paper's text. Given the source
trajectory ``ξ_s`` (in the source class) and the relaxed trajectory ``ξ_r`` (trained without the barrier
penalty, typically driving through the barrier), both :class:`~envs.core.Trajectory`:

1. If the full set already separates them (``ξ_r`` does not touch it and the homotopy-class oracle puts ``ξ_s``
   and ``ξ_r`` on different sides), return it.
2. Otherwise halve: split the current cell set in two along its widest axis; a half that ``ξ_r`` does not touch
   and that separates ``ξ_s`` from ``ξ_r`` is ``S_b1``; else continue with the halves ``ξ_r`` passes through
   (breadth first, so the largest separating half wins; O(log |S_b|) levels).
3. Inflate ``S_b1`` with connected cells of ``S_b``, the cell nearest ``ξ_r`` first, until ``ξ_r`` collides with
   it — so the first curriculum stage penalises exactly the relaxed behaviour that must change.

:func:`nested_schedule` then grows ``S_b1`` to ``S_b`` in a chosen number of stages (cells added in order of
their distance from ``S_b1``), ready for :func:`eieo_jax.curriculum.barrier_set`.

Everything here is host-side control flow over the env's jittable oracles (``trajectory_collides``,
``homotopy_class``) and its cell geometry (``cell_centers``, ``cell_neighbors``).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs.core import LEFT, RIGHT, Environment, Trajectory


@dataclasses.dataclass
class Algorithm2Result:
    """first_set: bool[N_CELLS] (``S_b1``); separating_half: the set found by halving, before inflation;
    levels: halving levels visited; oracle_calls: number of oracle evaluations."""

    first_set: np.ndarray
    separating_half: np.ndarray
    levels: int
    oracle_calls: int


@functools.lru_cache(maxsize=8)
def _oracles(env: Environment):
    return jax.jit(env.trajectory_collides), jax.jit(env.homotopy_class)


def _halve(cells: np.ndarray, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split cell indices in two along the axis of widest spread (at the median; ties by index)."""
    pts = centers[cells]
    axis = int(np.argmax(pts.max(0) - pts.min(0)))
    order = cells[np.lexsort((cells, pts[:, axis]))]
    half = len(order) // 2
    return np.sort(order[:half]), np.sort(order[half:])


def find_first_barrier_set(env: Environment, params: Any, source: Trajectory, relaxed: Trajectory,
                           barrier: int = 0) -> Algorithm2Result:
    """Algorithm 2 on the cells of ``params.barrier_mask`` (see the module docstring).

    ``barrier``: which barrier's class to compare (Navigation 2 has two). Raises ``ValueError`` when no half
    separates the two trajectories (e.g. both pass on the same side)."""
    collides, classify = _oracles(env)
    full = np.asarray(params.barrier_mask, bool)
    centers = np.asarray(env.cell_centers(params))
    n = full.shape[0]
    calls = 0

    def mask_of(cells):
        m = np.zeros(n, bool)
        m[cells] = True
        return jnp.asarray(m)

    def touches(cells):
        nonlocal calls
        calls += 1
        return bool(collides(relaxed, params, mask_of(cells)))

    def separates(cells):
        nonlocal calls
        if touches(cells):
            return False
        calls += 2
        cs = int(classify(source, params, mask_of(cells))[barrier])
        cr = int(classify(relaxed, params, mask_of(cells))[barrier])
        return cs in (LEFT, RIGHT) and cr in (LEFT, RIGHT) and cs != cr

    all_cells = np.nonzero(full)[0]
    found, frontier, level = None, [all_cells], 0
    if separates(all_cells):
        found = all_cells
    while found is None and frontier:
        level += 1
        halves = [h for cells in frontier if len(cells) > 1 for h in _halve(cells, centers)]
        separating = [h for h in halves if separates(h)]
        if separating:
            found = max(separating, key=len)
            break
        frontier = [h for h in halves if touches(h)]
    if found is None:
        raise ValueError("Algorithm 2: no half of the barrier separates the source and relaxed trajectories "
                         "(are they in different homotopy classes, and does the relaxed one pass the barrier?)")

    # ---- inflate towards the relaxed trajectory until it collides ----
    neighbors = np.asarray(env.cell_neighbors())
    path = np.asarray(relaxed.pose)[np.asarray(relaxed.valid), :2]
    dist = np.min(np.linalg.norm(centers[:, None, :2] - path[None], axis=-1), axis=1)
    current = set(found.tolist())
    while not touches(np.asarray(sorted(current))):
        frontier_cells = [c for c in range(n) if full[c] and c not in current and neighbors[c, list(current)].any()]
        if not frontier_cells:
            break
        current.add(min(frontier_cells, key=lambda c: (dist[c], c)))
    first = np.zeros(n, bool)
    first[sorted(current)] = True
    half = np.zeros(n, bool)
    half[found] = True
    return Algorithm2Result(first_set=first, separating_half=half, levels=level, oracle_calls=calls)


def nested_schedule(env: Environment, params: Any, first_set: np.ndarray, n_stages: int) -> list[np.ndarray]:
    """``n_stages`` nested masks from ``first_set`` to the full barrier set (the last is the full set).

    Cells are added in breadth-first rings of connectivity from ``first_set`` (disconnected leftovers last), in
    equal shares per stage."""
    full = np.asarray(params.barrier_mask, bool)
    first_set = np.asarray(first_set, bool)
    if n_stages < 1:
        raise ValueError(f"n_stages must be >= 1, got {n_stages}")
    if not np.all(first_set <= full) or not first_set.any():
        raise ValueError("first_set must be a non-empty subset of the barrier set")
    neighbors = np.asarray(env.cell_neighbors())
    order, seen, ring = [], set(np.nonzero(first_set)[0].tolist()), np.nonzero(first_set)[0].tolist()
    while ring:
        nxt = sorted({int(c) for r in ring for c in np.nonzero(neighbors[r] & full)[0] if int(c) not in seen})
        seen.update(nxt)
        order += nxt
        ring = nxt
    order += [c for c in np.nonzero(full)[0].tolist() if c not in seen]
    masks = []
    for k in range(1, n_stages + 1):
        m = first_set.copy()
        m[order[: round(len(order) * (k - 1) / max(n_stages - 1, 1))] if n_stages > 1 else order] = True
        masks.append(m)
    masks[-1] = full.copy()
    return masks
