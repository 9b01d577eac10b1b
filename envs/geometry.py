"""Vectorised 2-D segment geometry reproducing the reference's collision test (``driving_envs/geometry.py``).

A polygon collides with an axis-aligned box when one of the polygon's edge segments has an endpoint inside
the box (bounds inclusive) or intersects one of the box's four edges, properly or colinearly. Like the
reference, a box lying wholly inside the polygon is *not* detected.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _orientation(p, q, r):
    """Sign of the turn p→q→r: 0 colinear, 1 clockwise, 2 counter-clockwise (reference convention)."""
    val = (q[..., 1] - p[..., 1]) * (r[..., 0] - q[..., 0]) - (q[..., 0] - p[..., 0]) * (r[..., 1] - q[..., 1])
    return jnp.where(val == 0, 0, jnp.where(val > 0, 1, 2))


def _on_segment(p, q, r):
    """For colinear p, q, r: does q lie on segment pr (bounding-box test)?"""
    return (
        (q[..., 0] <= jnp.maximum(p[..., 0], r[..., 0])) & (q[..., 0] >= jnp.minimum(p[..., 0], r[..., 0]))
        & (q[..., 1] <= jnp.maximum(p[..., 1], r[..., 1])) & (q[..., 1] >= jnp.minimum(p[..., 1], r[..., 1]))
    )


def segments_intersect(p1, q1, p2, q2) -> jax.Array:
    """Do segments p1q1 and p2q2 intersect (including touching and colinear overlap)? Broadcasts ``[..., 2]``."""
    o1, o2 = _orientation(p1, q1, p2), _orientation(p1, q1, q2)
    o3, o4 = _orientation(p2, q2, p1), _orientation(p2, q2, q1)
    general = (o1 != o2) & (o3 != o4)
    special = (
        ((o1 == 0) & _on_segment(p1, p2, q1)) | ((o2 == 0) & _on_segment(p1, q2, q1))
        | ((o3 == 0) & _on_segment(p2, p1, q2)) | ((o4 == 0) & _on_segment(p2, q1, q2))
    )
    return general | special


def box_corners(boxes: jax.Array) -> jax.Array:
    """``boxes: f[N, 4]`` as (x_lo, y_lo, x_hi, y_hi) -> corners ``f[N, 4, 2]`` in order around the box."""
    x0, y0, x1, y1 = boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3]
    return jnp.stack([jnp.stack([x0, y0], -1), jnp.stack([x1, y0], -1),
                      jnp.stack([x1, y1], -1), jnp.stack([x0, y1], -1)], axis=1)


def points_in_boxes(points: jax.Array, boxes: jax.Array) -> jax.Array:
    """``points: f[P, 2]``, ``boxes: f[N, 4]`` -> ``bool[P, N]`` (bounds inclusive)."""
    x, y = points[:, None, 0], points[:, None, 1]
    return (x >= boxes[None, :, 0]) & (x <= boxes[None, :, 2]) & (y >= boxes[None, :, 1]) & (y <= boxes[None, :, 3])


def polygon_hits_boxes(corners: jax.Array, boxes: jax.Array) -> jax.Array:
    """``corners: f[K, 2]`` of a closed polygon, ``boxes: f[N, 4]`` -> ``bool[N]``: the reference edge test."""
    starts, ends = corners, jnp.roll(corners, -1, axis=0)  # polygon edges [K, 2]
    inside = jnp.any(points_in_boxes(corners, boxes), axis=0)  # every edge endpoint is a corner
    bc = box_corners(boxes)
    b_starts, b_ends = bc, jnp.roll(bc, -1, axis=1)  # box edges [N, 4, 2]
    crosses = segments_intersect(
        starts[None, :, None, :], ends[None, :, None, :], b_starts[:, None, :, :], b_ends[:, None, :, :]
    )  # [N, K, 4]
    return inside | jnp.any(crosses, axis=(1, 2))


def segment_distance(p1: jax.Array, q1: jax.Array, p2: jax.Array, q2: jax.Array, eps: float = 1e-12) -> jax.Array:
    """Shortest distance between the 3-D segments p1q1 and p2q2 (``f[..., 3]`` each, broadcast) -> ``f[...]``.

    The clamped closest-point construction (Ericson, *Real-Time Collision Detection* §5.1.9), with degenerate
    (point) segments handled; no branching on traced values."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = jnp.sum(d1 * d1, -1), jnp.sum(d2 * d2, -1)
    b, c, f = jnp.sum(d1 * d2, -1), jnp.sum(d1 * r, -1), jnp.sum(d2 * r, -1)
    safe_a, safe_e = jnp.maximum(a, eps), jnp.maximum(e, eps)
    denom = a * e - b * b
    s = jnp.where(denom > eps * jnp.maximum(a * e, eps), jnp.clip((b * f - c * e) / jnp.maximum(denom, eps), 0, 1),
                  0.0)
    t = jnp.where(e > eps, (b * s + f) / safe_e, 0.0)
    s = jnp.where(t < 0, jnp.clip(-c / safe_a, 0, 1), jnp.where(t > 1, jnp.clip((b - c) / safe_a, 0, 1), s))
    s = jnp.where(a > eps, s, 0.0)
    t = jnp.clip(t, 0, 1)
    gap = p1 + d1 * s[..., None] - (p2 + d2 * t[..., None])
    return jnp.sqrt(jnp.sum(gap * gap, -1))
