"""A barrier as a region of a feature space, and the homotopy class as the side of a crossing: the pieces
:mod:`envs.adapters` puts around an environment that has no barrier of its own.

A region holds ``N`` cells (its leading axis); every leaf is an array, so the geometry is traced like the rest of
the params (one compiled program for any centres, radii or bounds). ``hits(feature, scale) -> bool[N]`` says which
cells contain a point ``f[F]``; ``scale`` (the params' ``barrier_scale``, traced) grows or shrinks each cell about
its centre, which is what a barrier-size curriculum varies.

    ball([0.0, 2.0], 0.7)              # a disc in (x, y)
    box([-1, 1.5], [1, 2.5])           # an axis-aligned box
    band(0, 0.5, 1.2)                  # 0.5 <= f[0] <= 1.2 (a joint band), the other features free
    half_space([0.0, 1.0], 3.0)        # n · f >= 3 (scale does not change a half-space)

The class of a trajectory is a :class:`SideAtCrossing` by default: the side of one feature against a split value at
the first step where another feature has passed a line (``LEFT`` below the split, ``RIGHT`` above it, ``THROUGH``
inside a cell). Any object with ``n_barriers`` and ``update(cls, feature, inside) -> cls`` can stand in for it.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from envs.core import LEFT, NOT_REACHED, RIGHT, THROUGH, float_dtype


def _cells(x, ndim: int) -> jax.Array:
    """``x`` as an array with a leading cell axis (one cell when ``x`` has ``ndim - 1`` dims)."""
    a = jnp.asarray(x, float_dtype())
    return a[None] if a.ndim == ndim - 1 else a


@struct.dataclass
class Ball:
    """``N`` balls: ``center: f[N, F]``, ``radius: f[N]``; cell i holds ``f`` when ``|f − center_i| ≤ scale·radius_i``."""

    center: jax.Array
    radius: jax.Array

    def hits(self, feature: jax.Array, scale: jax.Array) -> jax.Array:
        return jnp.linalg.norm(feature[None, :] - self.center, axis=-1) <= scale * self.radius

    def centers(self) -> jax.Array:
        return self.center


@struct.dataclass
class Box:
    """``N`` axis-aligned boxes ``lo: f[N, F]``, ``hi: f[N, F]``, scaled about their centres."""

    lo: jax.Array
    hi: jax.Array

    def hits(self, feature: jax.Array, scale: jax.Array) -> jax.Array:
        mid, half = (self.lo + self.hi) / 2, scale * (self.hi - self.lo) / 2
        return jnp.all(jnp.abs(feature[None, :] - mid) <= half, axis=-1)

    def centers(self) -> jax.Array:
        return (self.lo + self.hi) / 2


@struct.dataclass
class Band:
    """``N`` bands of one feature (``index``, static): ``lo: f[N] ≤ f[index] ≤ hi: f[N]``, scaled about the middle."""

    lo: jax.Array
    hi: jax.Array
    index: int = struct.field(pytree_node=False, default=0)

    def hits(self, feature: jax.Array, scale: jax.Array) -> jax.Array:
        mid, half = (self.lo + self.hi) / 2, scale * (self.hi - self.lo) / 2
        return jnp.abs(feature[self.index] - mid) <= half

    def centers(self) -> jax.Array:
        return ((self.lo + self.hi) / 2)[:, None]


@struct.dataclass
class HalfSpace:
    """``N`` half-spaces ``normal: f[N, F] · f ≥ offset: f[N]`` (``scale`` is ignored)."""

    normal: jax.Array
    offset: jax.Array

    def hits(self, feature: jax.Array, scale: jax.Array) -> jax.Array:
        del scale
        return self.normal @ feature >= self.offset

    def centers(self) -> jax.Array:
        n = self.normal / jnp.sum(self.normal ** 2, axis=-1, keepdims=True)
        return n * self.offset[:, None]  # the foot of the boundary nearest the origin


Region = Ball | Box | Band | HalfSpace


def ball(center, radius) -> Ball:
    """One ball (``center: f[F]``, ``radius: f[]``) or ``N`` (``f[N, F]``, ``f[N]``)."""
    return Ball(center=_cells(center, 2), radius=_cells(radius, 1))


def box(lo, hi) -> Box:
    """One box (``lo, hi: f[F]``) or ``N`` (``f[N, F]``); raises ``ValueError`` unless ``lo < hi``."""
    lo, hi = _cells(lo, 2), _cells(hi, 2)
    if lo.shape != hi.shape or not bool(jnp.all(lo < hi)):
        raise ValueError(f"box needs lo < hi of one shape, got {lo.tolist()} and {hi.tolist()}")
    return Box(lo=lo, hi=hi)


def band(index: int, lo, hi) -> Band:
    """``lo ≤ f[index] ≤ hi`` (scalars: one band; ``f[N]``: ``N`` bands of the same feature)."""
    lo, hi = _cells(lo, 1), _cells(hi, 1)
    if lo.shape != hi.shape or not bool(jnp.all(lo < hi)):
        raise ValueError(f"band needs lo < hi, got {lo.tolist()} and {hi.tolist()}")
    return Band(lo=lo, hi=hi, index=int(index))


def half_space(normal, offset) -> HalfSpace:
    """``normal · f ≥ offset`` (``normal: f[F]``, ``offset: f[]``, or ``N`` of them)."""
    return HalfSpace(normal=_cells(normal, 2), offset=_cells(offset, 1))


@dataclasses.dataclass(frozen=True)
class SideAtCrossing:
    """One barrier's class: at the first step where feature ``along`` has passed ``at`` (upward, or downward with
    ``direction=-1``), ``LEFT`` if feature ``side`` is below ``split``, ``RIGHT`` above, ``THROUGH`` inside a cell;
    ``NOT_REACHED`` before. Static (plain numbers): the same rule for every task."""

    along: int
    at: float
    side: int = 0
    split: float = 0.0
    direction: int = 1
    names: tuple = ("left", "right")

    n_barriers = 1

    def update(self, cls: jax.Array, feature: jax.Array, inside: jax.Array) -> jax.Array:
        """``cls: i32[1]`` after a step reaching ``feature: f[F]`` (``inside: bool[N]`` the cells holding it)."""
        passed = self.direction * (feature[self.along] - self.at) >= 0
        side = jnp.where(jnp.any(inside), THROUGH, jnp.where(feature[self.side] < self.split, LEFT, RIGHT))
        return jnp.where((cls == NOT_REACHED) & passed, side.astype(jnp.int32), cls)

    @property
    def class_names(self) -> dict:
        return {NOT_REACHED: "none", LEFT: self.names[0], RIGHT: self.names[1], THROUGH: "through"}
