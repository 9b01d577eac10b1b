"""Run identity: explicit, versioned keys for run ids and for the source and threshold caches.

A key is a JSON object that names everything that determines a result, as data: the schema version, the kind
(``run``, ``source``, ``thresholds``), the env's class and static options, the ``PPOConfig``'s fields, the method's
definition (:func:`method_key`) and schedule kind, the stage rule's fields, the table's hyperparameters and the rest
of the run's spec. Its digest (:func:`digest`: SHA-1 of the canonical text — sorted keys, no spaces — 16 hex
digits) names the run (``<table>/<column>/<method>/s<seed>/<budget>/<digest>``) or the cache entry. No ``repr`` is
read, so envs, configs and methods know nothing of caches.

**One rule for fields added later** (:func:`lean`): a dataclass field at its declared default (an env option at the
value of the env built without arguments) is left out of every key, at every depth, so a field added with a
default changes no id. The cache keys (``source``, ``thresholds``) kept schema 2's digests, so no cached source is
retrained: they list the fields schema 2 listed whatever their value (:data:`SCHEMA2_FIELDS`, frozen) and follow the
rule for every other field.

Schemas:

* 1 (records and caches made before 2026-12-21): digests of ``repr`` texts; :mod:`experiments.pipeline.runkey_v1`
  rebuilds them.
* 2 (2026-12-21): keys as data, every field listed; run keys without the method (a changed method kept its ids).
  Source and threshold keys are still schema 2 (:data:`CACHE_SCHEMA`).
* 3 (2026-12-22, :data:`SCHEMA`): run keys name the method and its schedule kind, and leave defaults out.

The sweep migrates once: a record found under its schema-1 or schema-2 run id is renamed to its schema-3 id
(:func:`migrate_records`, with ``renamed_from``), and a schema-1 cache is copied to its schema-2 name
(:mod:`experiments.pipeline.plan`) — but a run is renamed only while its method is defined as it was when schema 2
ended (:data:`SCHEMA2_METHODS`): schema 1 and 2 ids did not name the method, so the record of a method changed since
is retrained, never served. *Removal note* (2026-12-22): no committed result needs either migration (the committed
tables are summaries, with no ``results.jsonl``); they serve local stores and caches only. Remove them after
2027-01-31: :mod:`~experiments.pipeline.runkey_v1` and its tests
(``tests/experiments/pipeline/test_runkey.py``'s schema-1 test, ``tests/experiments/tables/test_table3.py``'s
``rule_text`` test), :func:`run_key_v2`, :data:`SCHEMA2_METHODS`,
:func:`migrate_records`, ``GridPlan.renames`` and its users (``plan.plan_grid``, ``plan._migrate_sources``, the
thresholds copy in ``plan._Phase1.calibration``, ``execute.migrate_store`` and ``reuse_records``' renames).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from typing import Any, Mapping

SCHEMA = 3
#: the source and threshold keys' schema: unchanged since schema 2, so every cached source and threshold is found
CACHE_SCHEMA = 2

#: per class, the fields schema-2 keys listed whatever their value (frozen: the cache keys keep their digests, and
#: :func:`run_key_v2` rebuilds schema-2 run ids); a field not named here follows the rule of :func:`lean`
SCHEMA2_FIELDS: dict[str, tuple[str, ...]] = {
    "PPOConfig": ("n_envs", "n_steps", "n_minibatches", "n_epochs", "total_steps", "network", "n_stages",
                  "eval_episodes", "eval_every", "bootstrap_truncation", "bss_k", "with_bss", "adam_eps",
                  "normalize_obs", "policy", "init_std", "lr_decay", "normalize_reward", "eval_stochastic"),
    "NetworkConfig": ("hidden", "kind", "dropout", "dropout_on_input", "dropout_at_eval", "pnn_lateral",
                      "pnn_freeze_source", "normalize_obs"),
    "StagePlan": ("kind", "values", "field", "threshold_names", "rows", "stage_budget", "n_stages"),
    "StageRule": ("plateau_window", "plateau_delta", "rollback_window", "rollback_drop", "from_best", "relax_gate",
                  "stage_gate", "plateau_watch", "scale", "relax_streak"),
    "Navigation1": ("max_steps", "action_high", "cells_per_side", "persist_pid"),
    "Navigation2": ("max_steps", "action_high", "cells_per_barrier", "persist_pid"),
    "ToyNavigation": ("max_steps", "action_high", "cells_per_side"),
    "LunarLander": ("max_steps", "legs", "iterations", "ls_iterations", "eulerdamp"),
    "FetchReach": ("max_steps", "wall_blocks", "ik_iters", "time_obs"),
    "Feeding": ("max_steps", "joint_step"),
    "Ant": ("max_steps", "contact_forces", "contacts", "integrator", "iterations", "ls_iterations", "eulerdamp"),
}

#: per class, fields schema-2 keys listed that were removed since, with the one value every schema-2 key had: the
#: cache keys name them at that value, so their digests stay (``NetworkConfig.normalize_obs``: since 2026-12-25 only
#: ``PPOConfig.normalize_obs``, no source or table set the network's own)
SCHEMA2_REMOVED: dict[str, dict[str, Any]] = {"NetworkConfig": {"normalize_obs": False}}

#: ``Method`` fields that describe a method for people (and the report) without changing what it runs: left out
#: of the run key
DESCRIPTIVE_FIELDS = ("description", "label", "letter", "colour", "color")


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


def lean(x: Any, listed: Mapping[str, tuple] | None = None) -> Any:
    """``x`` as :func:`canonical` data with every dataclass field at its declared default left out, at every depth:
    the one rule for fields added later (a new field with a default changes no key). ``listed``: per class name,
    fields kept whatever their value (:data:`SCHEMA2_FIELDS` for the cache keys; one removed since is named at its
    :data:`SCHEMA2_REMOVED` value)."""
    listed = listed or {}
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        name = type(x).__name__
        keep = listed.get(name, ())
        out = {f.name: lean(getattr(x, f.name), listed) for f in dataclasses.fields(x)
               if f.name in keep or not _at_default(x, f)}
        gone = SCHEMA2_REMOVED.get(name, {})
        return {**out, **{n: canonical(v) for n, v in gone.items() if n in keep and n not in out}}
    if isinstance(x, dict):
        return {str(k): lean(v, listed) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [lean(v, listed) for v in x]
    return canonical(x)


def _at_default(x, f: dataclasses.Field) -> bool:
    if f.default is not dataclasses.MISSING:
        default = f.default
    elif f.default_factory is not dataclasses.MISSING:
        default = f.default_factory()
    else:  # a field without a default is always named
        return False
    # as the key sees them: a nested dataclass with a field added since, at its default, is still at its default
    return lean(getattr(x, f.name)) == lean(default)


def digest(key: dict) -> str:
    """The key's name: SHA-1 of its canonical JSON text, 16 hex digits."""
    text = json.dumps(canonical(key), sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(text.encode()).hexdigest()[:16]


@functools.cache
def _default_env(cls):
    """The env built without arguments (whose options are the defaults), or None if it needs some."""
    try:
        return cls()
    except TypeError:
        return None


def env_key(env, listed: Mapping[str, tuple] = SCHEMA2_FIELDS) -> dict:
    """An env as data: its class and static options, each left out at its default (its value in the env built
    without arguments) unless ``listed`` (default: schema 2's options, all listed, as the cache keys want)."""
    keep = listed.get(type(env).__name__, ())
    base = None if set(env.static_fields) <= set(keep) else _default_env(type(env))
    options = {n: canonical(getattr(env, n)) for n in env.static_fields}
    return {"class": type(env).__name__,
            "options": {n: v for n, v in options.items()
                        if n in keep or base is None or canonical(getattr(base, n)) != v}}


def config_key(config, listed: Mapping[str, tuple] = SCHEMA2_FIELDS) -> dict:
    """A ``PPOConfig`` as data (the network's included), by the rule of :func:`lean` (default: schema 2's fields
    listed, as the cache keys want)."""
    return lean(config, listed)


def method_key(method) -> dict:
    """A ``Method``'s definition as data: its name and every field that is not at its default (hyperparameters,
    network, source use, head reset, curriculum, ``plan_as``), its :data:`DESCRIPTIVE_FIELDS` left out."""
    return {k: v for k, v in lean(method).items() if k not in DESCRIPTIVE_FIELDS}


def source_key(env, config, task: str, class_name: str, n_candidates: int, n_sources: int, rounds: int, hp: dict,
               pick: str, bar: float | None = None, episodes: int = 1) -> dict:
    """The K sources of one source task (``<cache>/sources/<digest>``); no method: a source is trained from
    scratch with the architecture in ``config``. ``bar`` (``TableDef.source_bar``, the return a candidate's best
    evaluation must reach) and ``episodes`` (``sweep --source-episodes``, the episodes each candidate is scored
    over) are named only when not their defaults (None, 1), so every key made before they existed stays the
    same."""
    return {"schema": CACHE_SCHEMA, "kind": "source", "env": env_key(env), "config": config_key(config),
            "task": task, "class": class_name, "candidates": n_candidates, "sources": n_sources, "rounds": rounds,
            "hp": hp, "pick": pick, **({} if bar is None else {"bar": float(bar)}),
            **({} if episodes == 1 else {"episodes": int(episodes)})}


def threshold_key(env, config, table: str, n_runs: int, hp: dict) -> dict:
    """A table's calibrated thresholds (``<cache>/thresholds/<digest>.json``)."""
    return {"schema": CACHE_SCHEMA, "kind": "thresholds", "env": env_key(env), "config": config_key(config),
            "table": table, "runs": n_runs, "hp": hp}


def run_key(env, config, method, schedule: str | None, source: str | None, stage_thresholds, success_rule: str,
            plan, protocol: str, caps, rule, hp: dict) -> dict:
    """One run of a table's grid (its table, column, method, seed and budget are in the id beside the digest):
    ``method``: the ``Method``; ``schedule``: the curriculum's schedule kind (None without one)."""
    return {"schema": SCHEMA, "kind": "run", "env": env_key(env, {}), "config": config_key(config, {}),
            "method": method_key(method), "schedule": schedule, "source": source,
            "stage_thresholds": lean(stage_thresholds), "success_rule": success_rule, "plan": lean(plan),
            "protocol": protocol, "stage_caps": lean(caps), "rule": lean(rule), "hp": lean(hp)}


#: the most curriculum rows a program pads to (:func:`padding_variants`); no table plans more than 6
MAX_PADDING = 8


def padding_variants(config, rows: int, uses_bss: bool) -> list:
    """``config`` as other programs would have set it for the same run: the fields a program sets for all of its
    runs (``PPOConfig.n_stages``, its curriculum rows: the longest of its methods'; ``with_bss``: any of its methods
    uses BSS) at every other value that leaves this run's results unchanged. ``rows``: the run's own curriculum
    rows (1 without one); ``uses_bss``: whether its method does. A run id names the program's values (the key
    digests the config), so a run trained beside other methods (a table built in parts, a resume) has another
    id than the same run beside these: the sweep takes a record under any of these ids as this run's
    (``plan.GridPlan.aliases``).

    Why they leave results unchanged: rows past a run's own pad its table and are never reached (insertion stops
    at the run's ``max_stages``), and the BSS term is multiplied by the run's ``bss_eta`` (0); bit for bit, checked
    by ``tests/experiments/pipeline/test_padding.py``. One exception is kept apart: a program of one row
    (``n_stages = 1``) evaluates the target once, any longer one twice (the stage task beside it), so 1 and > 1 are
    different runs."""
    stages = [config.n_stages] if config.n_stages == 1 else range(max(rows, 2), max(MAX_PADDING, config.n_stages) + 1)
    bss = [True] if uses_bss else [False, True]
    return [dataclasses.replace(config, n_stages=n, with_bss=b) for n in stages for b in bss
            if (n, b) != (config.n_stages, config.with_bss)]


# ---- the one-time migrations (see the module's removal note) ----------------------------------------------------

def run_key_v2(env, config, source: str | None, stage_thresholds, success_rule: str, plan, protocol: str, caps,
               rule, hp: dict) -> dict:
    """The schema-2 key of a run (no method; every schema-2 field listed), to rename its record once."""
    return {"schema": 2, "kind": "run", "env": env_key(env), "config": config_key(config), "source": source,
            "stage_thresholds": stage_thresholds, "success_rule": success_rule,
            "plan": lean(plan, SCHEMA2_FIELDS), "protocol": protocol, "stage_caps": caps,
            "rule": lean(rule, SCHEMA2_FIELDS), "hp": hp}


def method_pin(method, schedule: str | None) -> str:
    """A method's definition and schedule kind, as one digest (:data:`SCHEMA2_METHODS`)."""
    return digest({"method": method_key(method), "schedule": schedule})


#: :func:`method_pin` of every method as defined when schema 2 ended (2026-12-22; unchanged since 2026-12-18): a
#: schema-1 or schema-2 record is renamed to its schema-3 id only while its method is still defined so
SCHEMA2_METHODS: dict[str, str] = {
    "ours": "dcfcb45bd3c04649", "ours-forward": "6514f11ee0bedd41", "ours-backward": "dd8aa8f5f9d0c3fc",
    "ours-reward": "4760bdfa20705864", "ours-auto-reward": "1930010a56610d9f", "ours-auto-barrier": "3e03d8eb4cef9c12",
    "ours-head": "a32d7b9403602915", "finetune": "831b80db4f70a9c7", "l2sp": "a6a9749d58a8fde0",
    "bss": "a8e263c4bba985cb", "entropy": "0a1049682863501a", "pnn": "8d0405a2154f1777", "deeper": "baa31b01e813c415",
    "dropout": "8ced27a61df61035", "random": "c76b861a5e7ff806"}


def renamable(method, schedule: str | None) -> bool:
    """Whether a run of ``method`` may take over its schema-1 or schema-2 record: the method is defined as it was
    under those schemas, whose ids did not name it."""
    return SCHEMA2_METHODS.get(method.name) == method_pin(method, schedule)


def migrate_records(records: list[dict], renames: dict[str, str]) -> tuple[list[dict], int]:
    """``records`` with every run id found in ``renames`` (old id -> schema-3 id) renamed, the old id kept as
    ``renamed_from``; and how many were renamed. A record already under its new id wins over an old copy."""
    have = {r["run_id"] for r in records}
    out, n = [], 0
    for r in records:
        new = renames.get(r["run_id"])
        if new is None:
            out.append(r)
        elif new not in have:
            out.append({**r, "run_id": new, "renamed_from": r["run_id"]})
            have.add(new)
            n += 1
    return out, n
