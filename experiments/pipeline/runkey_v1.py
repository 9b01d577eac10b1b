"""The names of schema 1 (records and caches made before 2026-12-21), rebuilt for the one-time migration.

Schema 1 named a run or a cache entry by SHA-1 of ``|``-joined texts: ``repr`` of the env and the ``PPOConfig``
(with the options added after the first records left out at their old values: :data:`ENV_QUIET`,
:data:`CONFIG_QUIET`), the stage rule's first form (:func:`rule_fields`, :data:`RULE_QUIET`), the table's
hyperparameters only when it had any, and ``str`` of the rest. These functions give those names for the settings
of today's code, so :mod:`experiments.sweep` can find a result made under its old name and move it to its
:mod:`experiments.pipeline.runkey` name. Nothing else reads them.

Removal note (2026-12-22): no committed result needs this module (the committed tables are summaries; no
``results.jsonl`` is committed), only stores and caches made before 2026-12-21 on someone's disk. It goes after
2027-01-31, with the schema-2 migration: the list is in :mod:`experiments.pipeline.runkey`'s docstring.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any

CODE_VERSION = "sources-v1"

#: per env class, static options left out of the env's name at these values (options added after records existed)
ENV_QUIET = {"LunarLander": {"iterations": 4, "ls_iterations": 8, "eulerdamp": True},
             "FetchReach": {"time_obs": False}}
#: ``PPOConfig`` fields left out of its name at these values
CONFIG_QUIET = {"init_std": "box", "lr_decay": False, "normalize_reward": False, "eval_stochastic": False,
                "eval_group": 0}
#: ``NetworkConfig`` fields removed since, with the value every schema-1 name had (its repr ended with them)
NETWORK_REMOVED = {"normalize_obs": False}
#: stage-rule fields (in the rule's first form) left out of run ids at these values
RULE_QUIET = {"relax_left": False, "relax_streak": 0}


def digest(*parts: Any) -> str:
    return hashlib.sha1("|".join(map(str, (CODE_VERSION,) + parts)).encode()).hexdigest()[:16]


def env_repr(env) -> str:
    quiet = ENV_QUIET.get(type(env).__name__, {})
    args = ", ".join(f"{n}={getattr(env, n)!r}" for n in env.static_fields
                     if not (n in quiet and getattr(env, n) == quiet[n]))
    return f"{type(env).__name__}({args})"


def config_repr(config) -> str:
    shown = [f for f in dataclasses.fields(config)
             if not (f.name in CONFIG_QUIET and getattr(config, f.name) == CONFIG_QUIET[f.name])]
    return f"{type(config).__qualname__}(" + ", ".join(f"{f.name}={_field_repr(config, f.name)}" for f in shown) + ")"


def _field_repr(config, name: str) -> str:
    value = getattr(config, name)
    if name != "network":
        return repr(value)
    fields = [f"{f.name}={getattr(value, f.name)!r}" for f in dataclasses.fields(value)]
    fields += [f"{n}={v!r}" for n, v in NETWORK_REMOVED.items()]
    return f"{type(value).__qualname__}(" + ", ".join(fields) + ")"


def hp_text(hp: dict) -> list:
    return [repr(sorted(hp.items()))] if hp else []


def rule_fields(rule) -> dict:
    """The stage rule in its first form: the three gates as the four booleans they replaced, in the old order."""
    from eieo_jax.curriculum import PLATEAU_WATCHES, RELAX_GATES, STAGE_GATES
    from experiments.pipeline.runkey import canonical

    d = canonical(rule)
    relax = d["relax_gate"]
    return {"plateau_window": d["plateau_window"], "plateau_delta": d["plateau_delta"],
            "rollback_window": d["rollback_window"], "rollback_drop": d["rollback_drop"],
            "from_best": d["from_best"], "stage_class": d["stage_gate"] == STAGE_GATES["left"],
            "relax_class": relax != RELAX_GATES["none"],
            "watch_target": d["plateau_watch"] == PLATEAU_WATCHES["stage+target"], "scale": d["scale"],
            "relax_left": relax == RELAX_GATES["left"], "relax_streak": d["relax_streak"]}


def rule_text(rule) -> str:
    """The stage rule as it entered run ids. (A rule with the relaxed gate off and ``relax_left`` on, which behaved
    as with it off, is named as with it off.)"""
    return json.dumps({k: v for k, v in rule_fields(rule).items() if RULE_QUIET.get(k, object()) != v},
                      sort_keys=True)


def source_digest(env, config, task, class_name: str, n_candidates: int, n_sources: int, rounds: int, hp: dict,
                  pick: str) -> str:
    return digest(env_repr(env), config_repr(config), "source", task, class_name, n_candidates, f"K{n_sources}",
                  f"rounds{rounds}", *hp_text(hp), *([f"pick-{pick}"] if pick != "return" else []))


def threshold_digest(env, config, table: str, n_runs: int, hp: dict) -> str:
    return digest(env_repr(env), config_repr(config), "thresholds", table, n_runs, *hp_text(hp))


def run_setting(env, config, source_v1: str | None, stage_thresholds, success_rule: str, plan, protocol: str, caps,
                rule, hp: dict) -> str:
    """The last part of a schema-1 run id (``source_v1``: the source's schema-1 digest, ``<digest>/s<j>``)."""
    return digest(config_repr(config), env_repr(env), source_v1 or "-", stage_thresholds, success_rule, plan,
                  protocol, caps, rule_text(rule), *hp_text(hp))
