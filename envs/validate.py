"""Config-time checks of host values: the one validation layer of the public constructors (``make_params``, the
regions and class rules, the adapters; :mod:`eieo_jax.validate` re-exports these for the library's own, since
``envs`` imports no ``eieo_jax``).

Each check returns the value in its plain form or raises ``TypeError`` (the wrong kind of value) or ``ValueError``
(the right kind, out of range) with a message that names the argument (``what``), the value and what is allowed.
A traced value (a ``jax.core.Tracer`` anywhere in it) passes unchecked: nothing here branches on a traced value.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import numpy as np

INF = math.inf


def traced(value: Any) -> bool:
    """True when any leaf of ``value`` is a tracer (inside ``jit``/``vmap``): such values are not checked."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(value))


def _range_text(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    """`` >= 0``, `` in (0, 1]`` … (with its leading space), or ``""`` when unbounded."""
    return "" if lo == -INF and hi == INF else " " + _bounds(lo, hi, lo_open, hi_open)


def _bounds(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    if hi == INF:
        return f"{'>' if lo_open else '>='} {lo:g}"
    if lo == -INF:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def _in_range(v, lo, hi, lo_open, hi_open) -> bool:
    return bool(np.all((v > lo) if lo_open else (v >= lo)) and np.all((v < hi) if hi_open else (v <= hi)))


def _real_kind(value) -> str | None:
    """``'i'`` (an integer), ``'f'`` (a float) or None for a host scalar (Python, NumPy or a 0-d array)."""
    if isinstance(value, (bool, np.bool_)):
        return None
    if isinstance(value, (int, np.integer)):
        return "i"
    if isinstance(value, (float, np.floating)):
        return "f"
    if hasattr(value, "dtype") and hasattr(value, "shape") and np.ndim(value) == 0:
        kind = np.dtype(value.dtype).kind
        return "i" if kind in "iu" else "f" if kind == "f" else None
    return None


def number(what: str, value, lo: float = -INF, hi: float = INF, *, lo_open: bool = False, hi_open: bool = False,
           finite: bool = True) -> float:
    """A real number (not a bool, not a string), not NaN, finite unless ``finite=False``, within ``[lo, hi]``
    (``lo_open``/``hi_open`` exclude the ends)."""
    if traced(value):
        return value
    if _real_kind(value) is None:
        raise TypeError(f"{what} must be a number, got {value!r} ({type(value).__name__})")
    v = float(value)
    allowed = _range_text(lo, hi, lo_open, hi_open)
    if math.isnan(v) or (finite and math.isinf(v)) or not _in_range(v, lo, hi, lo_open, hi_open):
        kind = "a finite number" if finite else "a number (not NaN)"
        raise ValueError(f"{what} must be {kind}{allowed}, got {v!r}")
    return v


def integer(what: str, value, lo: float = -INF, hi: float = INF) -> int:
    """A Python or NumPy integer (not a bool, not a float: ``2.5`` is refused rather than truncated) in
    ``[lo, hi]``."""
    if traced(value):
        return value
    if _real_kind(value) != "i":
        raise TypeError(f"{what} must be an integer, got {value!r} ({type(value).__name__})")
    v = int(value)
    if not lo <= v <= hi:
        raise ValueError(f"{what} must be an integer{_range_text(lo, hi, False, False)}, got {v}")
    return v


def boolean(what: str, value) -> bool:
    """``True`` or ``False`` (a NumPy bool too), never a number or a string."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{what} must be True or False, got {value!r} ({type(value).__name__})")
    return bool(value)


def array(what: str, value, *, ndim: int | None = None, finite: bool = True) -> np.ndarray:
    """A numeric host array (bools, integers or floats; not strings or objects) with ``ndim`` dimensions when
    given, every entry finite unless ``finite=False`` (NaN is always refused for floats)."""
    try:
        a = np.asarray(value)
    except (ValueError, TypeError) as e:  # ragged nesting
        raise ValueError(f"{what} must be a numeric array, got {value!r} ({e})") from None
    if a.dtype.kind not in "biuf":
        raise TypeError(f"{what} must be numeric (numbers or an array of them), got {value!r} "
                        f"({a.dtype.name if a.dtype.kind != 'U' else 'a string'})")
    if ndim is not None and a.ndim != ndim:
        raise ValueError(f"{what} must have {ndim} dimension(s), got shape {a.shape} ({value!r})")
    if a.dtype.kind == "f":
        bad = np.isnan(a) | (np.isinf(a) if finite else False)
        if np.any(bad):
            raise ValueError(f"{what} must be {'finite' if finite else 'a number (not NaN)'} in every entry, got "
                             f"{a.tolist()!r}")
    return a


def in_range(what: str, a: np.ndarray, lo: float = -INF, hi: float = INF, *, lo_open: bool = False,
             hi_open: bool = False, hint: str = "") -> np.ndarray:
    """``a`` (from :func:`array`) with every entry within the bounds; ``hint`` is appended to the message."""
    if not _in_range(np.asarray(a, float), lo, hi, lo_open, hi_open):
        raise ValueError(f"{what} must be{_range_text(lo, hi, lo_open, hi_open)} in every entry, got "
                         f"{np.asarray(a).tolist()!r}{hint}")
    return a


def index(what: str, value: int, size: int, of: str = "the feature") -> int:
    """An index into a vector of ``size`` entries (``0 <= value < size``): JAX clamps an out-of-range index, so
    one that is not checked reads another entry silently."""
    value = integer(what, value, lo=0)
    if value >= size:
        raise ValueError(f"{what} = {value} is out of range for {of} of size {size} (f[{size}]: indices 0 .. "
                         f"{size - 1})")
    return value


def choice(what: str, value, choices) -> Any:
    """``value`` if it is one of ``choices`` (compared by equality)."""
    try:
        ok = value in choices
    except TypeError:  # unhashable
        ok = False
    if not ok:
        raise ValueError(f"{what} must be one of {sorted(choices)!r}, got {value!r}")
    return value
