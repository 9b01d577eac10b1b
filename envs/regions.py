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

Every builder and the class rule check their values at construction (``TypeError``/``ValueError`` naming the
argument): finite numbers, ``lo < hi``, positive radii, one cell count for every leaf, integer indices. A region's
and a rule's ``check(feature_size)`` checks its dimension and its indices against the feature; the adapters call
it once at construction, on the feature of a reset state (JAX clamps an out-of-range index, so an unchecked
``band(7, …)`` on a 2-D feature would read ``f[1]`` silently).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs import validate
from envs.core import LEFT, NOT_REACHED, RIGHT, THROUGH, float_dtype


def _cells(x, ndim: int, what: str = "value") -> jax.Array:
    """``x`` as an array with a leading cell axis (one cell when ``x`` has ``ndim - 1`` dims); a host value must
    be numeric and finite with ``ndim - 1`` or ``ndim`` dimensions."""
    if not validate.traced(x):
        a = validate.array(what, x)
        if a.ndim not in (ndim - 1, ndim):
            raise ValueError(f"{what} must have {ndim - 1} dimension(s) (one cell) or {ndim} (a leading cell axis), "
                             f"got shape {a.shape}")
    a = jnp.asarray(x, float_dtype())
    return a[None] if a.ndim == ndim - 1 else a


def _host(region) -> dict | None:
    """The region's leaves as host arrays, or None when any is traced (nothing is checked then)."""
    fields = {k: v for k, v in vars(region).items() if k != "index"}
    if validate.traced(fields):
        return None
    return {k: np.asarray(v) for k, v in fields.items()}


def _check_cells(name: str, arrays: dict, vector: tuple, feature_size: int | None) -> None:
    """One cell count for every leaf (the leading axis); the ``vector`` leaves ``[N, F]``, the others ``[N]``;
    every entry finite; ``F`` the feature's size when it is given."""
    n = None
    for k, a in arrays.items():
        want = 2 if k in vector else 1
        if a.ndim != want:
            raise ValueError(f"{name}.{k} must be {'f[N, F]' if want == 2 else 'f[N]'} (N cells), got shape "
                             f"{a.shape}")
        if n is not None and a.shape[0] != n or want == 2 and a.shape != arrays[vector[0]].shape:
            raise ValueError(f"{name}: every field needs the same number of cells N (and of coordinates F), got "
                             f"shapes { {k: v.shape for k, v in arrays.items()} }")
        n = a.shape[0]
        validate.array(f"{name}.{k}", a)
        if k in vector and feature_size is not None and a.shape[1] != feature_size:
            raise ValueError(f"{name}.{k} has {a.shape[1]} coordinates per cell but the feature is "
                             f"f[{feature_size}]: a region must live in the feature's space (shape {a.shape})")
    if n == 0:
        raise ValueError(f"{name} has no cells")


@struct.dataclass
class Ball:
    """``N`` balls: ``center: f[N, F]``, ``radius: f[N]``; cell i holds ``f`` when
    ``|f − center_i| ≤ scale·radius_i``."""

    center: jax.Array
    radius: jax.Array

    def hits(self, feature: jax.Array, scale: jax.Array) -> jax.Array:
        return jnp.linalg.norm(feature[None, :] - self.center, axis=-1) <= scale * self.radius

    def centers(self) -> jax.Array:
        return self.center

    def check(self, feature_size: int | None = None) -> "Ball":
        """Raise ``ValueError`` unless ``center: f[N, F]`` and ``radius: f[N]`` are finite, every radius > 0, and
        ``F`` is ``feature_size`` (when given); traced leaves pass."""
        host = _host(self)
        if host is not None:
            _check_cells("Ball", host, ("center",), feature_size)
            validate.in_range("Ball.radius", host["radius"], 0.0, lo_open=True,
                              hint=" (the relaxed task is barrier_mask all False, not a zero radius)")
        return self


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

    def check(self, feature_size: int | None = None) -> "Box":
        """Raise ``ValueError`` unless ``lo, hi: f[N, F]`` are finite with ``lo < hi`` and ``F`` is
        ``feature_size`` (when given)."""
        host = _host(self)
        if host is not None:
            _check_cells("Box", host, ("lo", "hi"), feature_size)
            if not np.all(host["lo"] < host["hi"]):
                raise ValueError(f"box needs lo < hi of one shape, got {host['lo'].tolist()} and {host['hi'].tolist()}")
        return self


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

    def check(self, feature_size: int | None = None) -> "Band":
        """Raise ``ValueError`` unless ``lo, hi: f[N]`` are finite with ``lo < hi`` and ``index`` is an integer
        ``>= 0`` (``< feature_size`` when given)."""
        validate.integer("band index", self.index, lo=0)
        if feature_size is not None:
            validate.index("band index", self.index, feature_size)
        host = _host(self)
        if host is not None:
            _check_cells("Band", host, (), None)
            if not np.all(host["lo"] < host["hi"]):
                raise ValueError(f"band needs lo < hi, got {host['lo'].tolist()} and {host['hi'].tolist()}")
        return self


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

    def check(self, feature_size: int | None = None) -> "HalfSpace":
        """Raise ``ValueError`` unless ``normal: f[N, F]`` (no zero row) and ``offset: f[N]`` are finite and ``F``
        is ``feature_size`` (when given)."""
        host = _host(self)
        if host is not None:
            _check_cells("HalfSpace", host, ("normal",), feature_size)
            if np.any(np.all(host["normal"] == 0, axis=-1)):
                raise ValueError(f"half_space needs a non-zero normal, got {host['normal'].tolist()}")
        return self


Region = Ball | Box | Band | HalfSpace


def ball(center, radius) -> Ball:
    """One ball (``center: f[F]``, ``radius: f[]``) or ``N`` (``f[N, F]``, ``f[N]``); finite, radius > 0."""
    return Ball(center=_cells(center, 2, "ball center"), radius=_cells(radius, 1, "ball radius")).check()


def box(lo, hi) -> Box:
    """One box (``lo, hi: f[F]``) or ``N`` (``f[N, F]``); raises ``ValueError`` unless ``lo < hi``, finite."""
    return Box(lo=_cells(lo, 2, "box lo"), hi=_cells(hi, 2, "box hi")).check()


def band(index: int, lo, hi) -> Band:
    """``lo ≤ f[index] ≤ hi`` (scalars: one band; ``f[N]``: ``N`` bands of the same feature); ``index`` an
    integer ``>= 0``."""
    index = validate.integer("band index", index, lo=0)
    return Band(lo=_cells(lo, 1, "band lo"), hi=_cells(hi, 1, "band hi"), index=index).check()


def half_space(normal, offset) -> HalfSpace:
    """``normal · f ≥ offset`` (``normal: f[F]``, ``offset: f[]``, or ``N`` of them)."""
    return HalfSpace(normal=_cells(normal, 2, "half_space normal"),
                     offset=_cells(offset, 1, "half_space offset")).check()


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

    def __post_init__(self):
        for name in ("along", "side"):
            object.__setattr__(self, name, validate.integer(f"SideAtCrossing.{name} (a feature index)",
                                                            getattr(self, name), lo=0))
        for name in ("at", "split"):
            object.__setattr__(self, name, validate.number(f"SideAtCrossing.{name}", getattr(self, name)))
        validate.choice("SideAtCrossing.direction", self.direction, (1, -1))
        object.__setattr__(self, "direction", int(self.direction))
        names = tuple(self.names) if isinstance(self.names, (tuple, list)) else self.names
        if (not isinstance(names, tuple) or len(names) != 2 or not all(isinstance(n, str) and n for n in names)
                or names[0] == names[1] or set(names) & {"none", "through"}):
            raise ValueError(f"SideAtCrossing.names must be two different names (below, above the split) other "
                             f"than 'none' and 'through', got {self.names!r}")
        object.__setattr__(self, "names", names)

    def check(self, feature_size: int) -> "SideAtCrossing":
        """Raise ``ValueError`` unless ``along`` and ``side`` index a feature of ``feature_size`` entries."""
        validate.index("SideAtCrossing.along", self.along, feature_size)
        validate.index("SideAtCrossing.side", self.side, feature_size)
        return self

    def update(self, cls: jax.Array, feature: jax.Array, inside: jax.Array) -> jax.Array:
        """``cls: i32[1]`` after a step reaching ``feature: f[F]`` (``inside: bool[N]`` the cells holding it)."""
        passed = self.direction * (feature[self.along] - self.at) >= 0
        side = jnp.where(jnp.any(inside), THROUGH, jnp.where(feature[self.side] < self.split, LEFT, RIGHT))
        return jnp.where((cls == NOT_REACHED) & passed, side.astype(jnp.int32), cls)

    @property
    def class_names(self) -> dict:
        return {NOT_REACHED: "none", LEFT: self.names[0], RIGHT: self.names[1], THROUGH: "through"}
