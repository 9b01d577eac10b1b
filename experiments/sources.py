"""Source policies and convergence thresholds, computed by the same machinery and cached on disk.

* Sources (SPEC §2.5): PPO from scratch on the *source* class, the best evaluation checkpoint kept, checked by
  the homotopy-class oracle to really pass on the source side without colliding, saved with orbax under
  ``<cache>/sources/<digest>/`` with a ``meta.json``. The digest covers everything that determines the source
  (env, PPO config, task, seeds, code version), so sweeps reuse saved ones.
* Thresholds (SPEC §2.4, the paper's rule): the mean of the best evaluation returns of ``n`` from-scratch runs on
  a task; a run has converged at the first evaluation with return ≥ threshold − margin (margin 2). Cached as
  JSON under ``<cache>/thresholds/``.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from envs.core import CLASS_NAMES, run_episode

CODE_VERSION = "sources-v1"


def digest(*parts: Any) -> str:
    return hashlib.sha1("|".join(map(str, (CODE_VERSION,) + parts)).encode()).hexdigest()[:16]


@dataclasses.dataclass
class Source:
    """A saved source policy: ``params``, ``meta`` (task, seed, best return, class, digest)."""

    params: Any
    meta: dict


@functools.lru_cache(maxsize=16)
def _check_program(trainer):
    def check(params, env_params):
        return run_episode(trainer.env, trainer.deterministic_policy(params), jax.random.key(0), env_params)[0]

    return jax.jit(check)


def policy_check(trainer, params, env_params, class_name=None) -> dict:
    """Deterministic episode of ``params`` under ``env_params``: return, collision, homotopy class name
    (``class_name(codes)``; default: the first barrier's ``CLASS_NAMES``)."""
    summary = _check_program(trainer)(params, env_params)
    codes = [int(c) for c in summary.homotopy_class]
    name = class_name(codes) if class_name else CLASS_NAMES[codes[0]]
    return {"return": float(summary.ret), "collided": bool(summary.collided), "class": name}


def save_source(directory: Path, params: Any, meta: dict) -> None:
    directory = Path(directory).absolute()
    directory.mkdir(parents=True, exist_ok=True)
    ckpt = ocp.StandardCheckpointer()
    ckpt.save(directory / "params", jax.tree.map(np.asarray, params), force=True)  # every process joins (orbax)
    ckpt.wait_until_finished()
    if jax.process_index() == 0:
        (directory / "meta.json").write_text(json.dumps(meta, indent=2))


def load_source(directory: Path, like: Any) -> Source | None:
    """The saved source in ``directory``, restored into the structure of ``like``; None if absent."""
    directory = Path(directory).absolute()
    if not (directory / "meta.json").exists() or not (directory / "params").exists():
        return None
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
    params = ocp.StandardCheckpointer().restore(directory / "params", abstract)
    return Source(params=params, meta=json.loads((directory / "meta.json").read_text()))


def load_thresholds(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def save_thresholds(path: Path, payload: dict) -> None:
    if jax.process_index():  # process 0 writes for a multi-process sweep
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2))


def pick_source(candidates: list[dict], want_class: str, require_class: bool) -> dict:
    """The candidate with the best return among those in ``want_class`` that do not collide.

    ``candidates``: dicts with ``best_return`` and ``check`` (from :func:`policy_check`). Raises ``RuntimeError``
    when none qualifies and ``require_class``; otherwise falls back to the best return, marked unverified."""
    ok = [c for c in candidates if c["check"]["class"] == want_class and not c["check"]["collided"]]
    if ok:
        return dict(max(ok, key=lambda c: c["best_return"]), class_ok=True)
    if require_class:
        seen = [(c["seed"], c["check"]["class"], c["check"]["collided"], round(c["best_return"], 2))
                for c in candidates]
        raise RuntimeError(
            f"no source candidate passes on the {want_class} side without colliding (seed, class, collided, "
            f"best return): {seen}; train more candidates (--source-candidates) or a longer budget")
    return dict(max(candidates, key=lambda c: c["best_return"]), class_ok=False)
