"""Config-time checks of the library's public constructors (``PPOConfig``, ``NetworkConfig``, ``Hyperparams``,
``StageRule``, the curriculum builders, ``make_run``, ``stack_runs``, ``transfer``): the checks of
:mod:`envs.validate` (shared, since ``envs`` imports no ``eieo_jax``) and the library's own.

Every error is a ``TypeError`` (the wrong kind of value) or a ``ValueError`` (out of range) naming the argument,
the value and what is allowed; traced values pass unchecked.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from envs.core import CLASS_NAMES
from envs.validate import INF, array, boolean, choice, in_range, index, integer, number, traced  # noqa: F401

#: the most env steps a run may count: the step counters are int32 inside the jit, and a budget leaves room for one
#: more update (the sweep's ``--budget`` limit is the same number)
MAX_STEPS = 2**31 - 2**20


def steps(what: str, value, lo: int = 0) -> int:
    """An integer count of env steps in ``[lo, MAX_STEPS]``."""
    value = integer(what, value, lo=lo)
    if not traced(value) and value > MAX_STEPS:
        raise ValueError(f"{what} = {value} exceeds the step counters' range (int32: at most {MAX_STEPS} env steps); "
                         f"split the run or lower the budget")
    return value


def class_codes(what: str, value, env: Any) -> Any:
    """``i32[n_barriers]`` class codes from ``value``: None (no requirement), a code (``envs.LEFT`` …) or a name of
    ``env.class_names`` (``"left"``), or one of those per barrier. Raises ``TypeError``/``ValueError`` naming the
    allowed codes and names; a traced value is broadcast unchecked."""
    n = int(env.n_barriers)
    if value is None:
        return jnp.zeros((n,), jnp.int32)
    if traced(value):
        return jnp.broadcast_to(jnp.asarray(value, jnp.int32), (n,))
    names = dict(getattr(env, "class_names", CLASS_NAMES))
    codes = {name: code for code, name in names.items()}
    allowed = f"a class code {sorted(names)} or name {sorted(codes)}"
    items = list(value) if isinstance(value, (list, tuple)) or np.ndim(value) == 1 else [value]
    if len(items) not in (1, n):
        raise ValueError(f"{what} must be one class per barrier ({n}) or one for all, got {value!r}")
    out = []
    for item in items:
        if isinstance(item, str):
            if item not in codes:
                raise ValueError(f"{what} must be {allowed}, got {item!r}")
            out.append(codes[item])
            continue
        try:
            code = integer(what, item)
        except TypeError:
            raise TypeError(f"{what} must be {allowed}, got {item!r} ({type(item).__name__})") from None
        if code not in names:
            raise ValueError(f"{what} must be {allowed}, got {code}")
        out.append(code)
    return jnp.broadcast_to(jnp.asarray(out, jnp.int32), (n,))
