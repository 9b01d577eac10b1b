"""Run identity: explicit, versioned keys for run ids and for the source and threshold caches.

A key is a JSON object that names everything that determines a result, as data: the schema version, the kind
(``run``, ``source``, ``thresholds``), the env's class and every static option, the ``PPOConfig``'s every field,
the stage rule's fields, the table's hyperparameters and the rest of the run's spec. Its digest (:func:`digest`:
SHA-1 of the canonical text — sorted keys, no spaces — 16 hex digits) names the run (``<table>/<column>/<method>/
s<seed>/<budget>/<digest>``) or the cache entry. No ``repr`` is read, so envs and configs know nothing of caches: a
new option changes every key it could change, and a new :data:`SCHEMA` with a migration says so.

Schema 1 (every record and cache made before 2026-12-21) named runs by digests of ``repr`` texts, with rules that
left options added later out at their old values. :mod:`experiments.pipeline.runkey_v1` rebuilds those names, and the sweep
migrates once: a record or cache found under its schema-1 name is moved to its schema-2 name (``migrate_records``,
and the caches in :mod:`experiments.sweep`), with the old name kept beside it (``run_id_v1``, ``digest_v1``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from typing import Any

SCHEMA = 2


def canonical(x: Any) -> Any:
    """``x`` as JSON-able data: dataclasses (flax structs included) as dicts of their fields, tuples as lists,
    NumPy and JAX scalars and arrays as numbers and lists, non-finite floats as the strings ``inf``, ``-inf``,
    ``nan``."""
    import numpy as np

    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: canonical(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): canonical(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [canonical(v) for v in x]
    if hasattr(x, "shape") and hasattr(x, "dtype"):  # NumPy or JAX array
        return canonical(np.asarray(x).tolist())
    if isinstance(x, (bool, str)) or x is None:
        return x
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else ("nan" if math.isnan(x) else ("inf" if x > 0 else "-inf"))
    raise TypeError(f"no canonical form for {type(x).__name__}: {x!r}")


def digest(key: dict) -> str:
    """The key's name: SHA-1 of its canonical JSON text, 16 hex digits."""
    text = json.dumps(canonical(key), sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def env_key(env) -> dict:
    """An env as data: its class and every static option."""
    return {"class": type(env).__name__, "options": {n: canonical(getattr(env, n)) for n in env.static_fields}}


#: ``PPOConfig`` fields added after schema 2, with their defaults: a field enters the key only when it is not at
#: its default, so every run named before it keeps its id (``eval_group``: 2026-12-21)
LATER_CONFIG_FIELDS = {"eval_group": 0}


def config_key(config) -> dict:
    """A ``PPOConfig`` as data: every field, the network's included (those of :data:`LATER_CONFIG_FIELDS` only
    where set)."""
    key = canonical(config)
    return {k: v for k, v in key.items() if k not in LATER_CONFIG_FIELDS or v != LATER_CONFIG_FIELDS[k]}


def source_key(env, config, task: str, class_name: str, n_candidates: int, n_sources: int, rounds: int, hp: dict,
               pick: str) -> dict:
    """The K sources of one source task (``<cache>/sources/<digest>``)."""
    return {"schema": SCHEMA, "kind": "source", "env": env_key(env), "config": config_key(config), "task": task,
            "class": class_name, "candidates": n_candidates, "sources": n_sources, "rounds": rounds, "hp": hp,
            "pick": pick}


def threshold_key(env, config, table: str, n_runs: int, hp: dict) -> dict:
    """A table's calibrated thresholds (``<cache>/thresholds/<digest>.json``)."""
    return {"schema": SCHEMA, "kind": "thresholds", "env": env_key(env), "config": config_key(config),
            "table": table, "runs": n_runs, "hp": hp}


def run_key(env, config, source: str | None, stage_thresholds, success_rule: str, plan, protocol: str, caps,
            rule, hp: dict) -> dict:
    """One run of a table's grid (its table, column, method, seed and budget are in the id beside the digest)."""
    return {"schema": SCHEMA, "kind": "run", "env": env_key(env), "config": config_key(config), "source": source,
            "stage_thresholds": stage_thresholds, "success_rule": success_rule, "plan": plan, "protocol": protocol,
            "stage_caps": caps, "rule": rule, "hp": hp}


def migrate_records(records: list[dict], renames: dict[str, str]) -> tuple[list[dict], int]:
    """``records`` with every run id found in ``renames`` (schema-1 id -> schema-2 id) renamed, the old id kept as
    ``run_id_v1``; and how many were renamed. A record already under its new id wins over an old copy."""
    have = {r["run_id"] for r in records}
    out, n = [], 0
    for r in records:
        new = renames.get(r["run_id"])
        if new is None:
            out.append(r)
        elif new not in have:
            out.append({**r, "run_id": new, "run_id_v1": r["run_id"]})
            have.add(new)
            n += 1
    return out, n
