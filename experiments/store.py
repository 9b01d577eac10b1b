"""Crash-safe persistence for sweeps: an append-only JSONL record store and group checkpoints.

* :class:`ResultStore` — ``results.jsonl``: one JSON record per finished run, appended, flushed and fsync'ed,
  so a killed sweep loses at most the line being written (a torn last line is ignored on load). A rerun skips
  the run ids already present.
* :func:`save_pytree` / :func:`load_pytree` — a group's training state between chunks (``.npz`` written to a
  temporary file and renamed atomically), so a killed sweep resumes a group at its last chunk with the same
  batch and therefore the same results as an uninterrupted run.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterable

import jax
import jax.numpy as jnp
import numpy as np


class ResultStore:
    """Append-only JSONL store of per-run records keyed by ``record["run_id"]``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def load(self) -> list[dict]:
        if not self.path.exists():
            return []
        records = []
        with self.path.open() as fh:
            for line in fh:
                line = line.strip()
                if not line:
                    continue
                try:
                    records.append(json.loads(line))
                except json.JSONDecodeError:  # a torn last line from a crash: that run is redone
                    continue
        return records

    def finished(self) -> set[str]:
        return {r["run_id"] for r in self.load()}

    def append(self, records: Iterable[dict]) -> None:
        with self.path.open("a") as fh:
            for record in records:
                fh.write(json.dumps(record, default=_jsonable) + "\n")
            fh.flush()
            os.fsync(fh.fileno())


def _jsonable(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _is_key(x) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def save_pytree(path: str | Path, tree: Any) -> None:
    """Save a pytree of arrays (PRNG keys included) to ``path`` (``.npz``) atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    leaves = jax.tree.leaves(tree)
    arrays = {f"leaf_{i}": np.asarray(jax.random.key_data(x) if _is_key(x) else x) for i, x in enumerate(leaves)}
    tmp = path.with_suffix(".tmp.npz")
    with tmp.open("wb") as fh:
        np.savez(fh, **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def load_pytree(path: str | Path, like: Any) -> Any:
    """Load what :func:`save_pytree` wrote, into the structure of ``like`` (arrays or ``ShapeDtypeStruct``)."""
    data = np.load(Path(path))
    leaves, treedef = jax.tree.flatten(like)
    if len(data.files) != len(leaves):
        raise ValueError(f"{path}: {len(data.files)} arrays, expected {len(leaves)}")
    out = []
    for i, ref in enumerate(leaves):
        arr = data[f"leaf_{i}"]
        if jnp.issubdtype(ref.dtype, jax.dtypes.prng_key):
            out.append(jax.random.wrap_key_data(jnp.asarray(arr)))
        else:
            if tuple(arr.shape) != tuple(ref.shape):
                raise ValueError(f"{path}: leaf {i} has shape {arr.shape}, expected {ref.shape}")
            out.append(jnp.asarray(arr, ref.dtype))
    return jax.tree.unflatten(treedef, out)
