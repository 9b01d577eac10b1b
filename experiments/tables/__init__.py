"""What each experiment is, as data: one :class:`~experiments.tables.tabledef.TableDef` per paper table (its env,
columns, methods, curriculum schedules by kind, thresholds, budgets and the paper's numbers), the regularisers'
composite table and the loss-landscape figure. Nothing here imports JAX at module level.

The registry: every table the sweep runs, by the name its command line takes (:data:`TABLES`: one line each for
``--help``; :func:`table_def`: its definition, the module imported on demand), and the composites
(:data:`COMPOSITES`, whose module's ``main(argv, run_part)`` runs their parts' sweeps). A new table is its module
and its lines here."""

from __future__ import annotations

import importlib

#: name -> (module under experiments.tables, the TableDef's attribute, the line ``--help`` prints)
REGISTRY = {
    "nav1": ("table1", "TABLE", "Table 1 — Navigation 1, barrier sizes 1/3/5/7, Right → Left"),
    "nav2": ("table2", "TABLE", "Table 2 + appendix — Navigation 2, the 12 ordered class pairs (Table 2 = LL-LR "
                                "LL-RL LL-RR)"),
    "lunar": ("table3", "TABLE", "Table 3 — Lunar Lander (MJX), L → R and R → L"),
    "fetch": ("table4", "TABLE", "Table 4 — Fetch Reach around a wall (contact-free kinematic arm), L → R and R → L"),
    "feeding": ("table5_feeding", "TABLE", "Table 5, Feeding column — Assistive Feeding (contact-free PR2 arm), "
                                           "spoon-roll band, Up → Down"),
    "ant": ("table5", "TABLE", "Table 5, Ant column — MuJoCo Ant (MJX), hip-angle band, Down → Up, the reference's "
                               "bar (1200 on sampled-action episodes; 3 M steps, 5 seeds)"),
    "ant-walk": ("table5", "WALK_TABLE", "Table 5, Ant column as a walking task — the bar 2200 (a PD stand earns "
                                         "≈ 1990; not the paper's)"),
}
#: composite tables: name -> (the module whose ``main(argv, run_part)`` runs its parts' sweeps and merges them, the
#: line ``--help`` prints)
COMPOSITES = {
    "regularisers": ("experiments.tables.regularisers", "Appendix — deeper net, dropout, entropy bonus beside the "
                                                        "baselines: Lunar Lander (both directions) and Navigation 1 "
                                                        "size 7"),
}
#: every name the sweep takes, with its ``--help`` line
TABLES = {**{k: v[2] for k, v in REGISTRY.items()}, **{k: v[1] for k, v in COMPOSITES.items()}}


def table_def(name: str):
    """The :class:`~experiments.tables.tabledef.TableDef` registered as ``name`` (``ValueError`` for a composite
    or an unknown name)."""
    if name in COMPOSITES:
        raise ValueError(f"{name} is a composite of other tables ({COMPOSITES[name][0]})")
    if name not in REGISTRY:
        raise ValueError(f"unknown table {name!r}; tables: {sorted(TABLES)}")
    module, attr, _ = REGISTRY[name]
    return getattr(importlib.import_module(f"experiments.tables.{module}"), attr)
