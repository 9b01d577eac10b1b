"""Table 3 of the paper: Lunar Lander, one obstacle between the start and the pad, classes L and R (PAPER.md
Table 3, SPEC §4), on the MJX lander of :mod:`envs.lunar`.

Columns are ordered pairs ``("L", "R")`` (source L, target R; ``L-R`` on the command line) and ``("R", "L")``.
Sources are trained from scratch on their class with the obstacle and the walls, and checked by the class oracle
(which side of the obstacle the lander passed). Ours relaxes the obstacle and the walls (the reference's
``HomotopyLunarLander{L,R}`` envs), then re-introduces the obstacle by size (half-width 0.2, 0.4, 0.6, 1.0 × 0.05,
"Ours: barrier") or by reward weight (α 0.1, 0.4, 0.7, 1.0 × 100, "Ours: reward"), each stage with the walls.
Success: the 2-episode deterministic mean return ≥ 250 (the paper's rule) and, by default, both episodes in the
target class (more than half of them: ``eieo_jax.ppo.MAJORITY``; before 2026-12-22 the last episode's class).

The learner is the reference's PPO2 with a categorical policy (SPEC §1.1: 1 env × 128 steps, 4 minibatches, 4
epochs, lr 1e-3, entropy 0.01). The reference evaluated after every update; here every 20 updates (2 560 steps,
0.85 % of the budget), since a 2-episode evaluation of up to 1 000 steps each costs 15 times an update's
training steps (at every 10 updates it was still half of the wall time: ``experiments.bench.ppo --env lunar
--profile``). ``--eval-group 16`` queues each device's evaluation episodes over 16 workers (``PPOConfig.eval_group``)
so that one hovering lander no longer keeps every lane stepping: 13–19 % less wall time at 64 runs, the same
evaluations up to float rounding (1 of 1 344 differed in a probe, by a chaotic episode). It is off by default, so
that the committed Table 3 snapshots stay bit-for-bit reproducible.
"""

from __future__ import annotations

import envs
from envs.core import LEFT, RIGHT
from experiments.tables.tabledef import PairTable, StagePlan, TaskKey

NAME = "lunar"
TITLE = "Table 3 — Lunar Lander, one obstacle, classes L / R (steps ×1000 to reach 250)"
CLASSES = ("L", "R")
PAIRS = (("L", "R"), ("R", "L"))
METHODS = ("ours", "ours-reward", "pnn", "l2sp", "bss", "finetune", "random")
ALL_METHODS = METHODS + ("entropy", "deeper", "dropout", "ours-auto-reward")
SEEDS = 10
BUDGET = 300_000
THRESHOLD = 250.0
SIZES = (0.2, 0.4, 0.6, 1.0)  # the obstacle's half-width as a fraction of 0.05 (SPEC §4.3 / the paper)
REWARD_WEIGHTS = (0.1, 0.4, 0.7, 1.0)
AUTO_REWARD_ROWS = 6
EVAL_EVERY = 20

#: the paper's Table 3 (thousands of steps; None = "> 300")
PAPER = {
    "ours": {("L", "R"): (80.46, 46.58), ("R", "L"): (80.23, 39.76)},
    "ours-reward": {("L", "R"): (75.13, 34.25), ("R", "L"): (38.43, 6.46)},
    "pnn": {("L", "R"): (117.35, 3.35), ("R", "L"): (128.59, 44.56)},
    "l2sp": {("L", "R"): (124.54, 69.99), ("R", "L"): (94.59, 51.23)},
    "bss": {("L", "R"): None, ("R", "L"): None},
    "finetune": {("L", "R"): None, ("R", "L"): None},
    "random": {("L", "R"): (232.32, 48.21), ("R", "L"): (162.92, 49.54)},
}
PAPER_LETTERS = {("ours-reward", ("L", "R")): "pbf", ("ours-reward", ("R", "L")): "plbf"}
_CODE = {"L": LEFT, "R": RIGHT}


class Table3(PairTable):
    """Table 3 for the sweep (columns: (source, target) class pairs)."""

    name, title, methods, all_methods = NAME, TITLE, METHODS, ALL_METHODS
    columns, seeds, budget, margin, calibrate = PAIRS, SEEDS, BUDGET, 0.0, False
    paper, paper_letters = PAPER, PAPER_LETTERS
    paper_thresholds_note = "250 for every task (the paper's rule; 2-episode deterministic mean)"
    column_sets = {"all": PAIRS, "table3": PAIRS}
    classes, env_label, example = CLASSES, "Lunar Lander", "L-R"
    source_budget_factor, source_candidates = 1, 4
    #: the reference's fixed steps: 300 k relaxed, 100 k per stage; its intended rule: ≥ 300 or within 100 of max
    reference_relax_steps, reference_stage_steps, reference_margin = 300_000, 100_000, 100.0
    curve_ylim, stage_ylim, curves_per_row = (-400.0, 350.0), (-600.0, 350.0), 4
    ppo_options = {"eval_episodes": 2, "eval_every": EVAL_EVERY}
    sanity_rows = True  # zero-action and uniform-random policies by the table's rule, under the table
    quick_budget = 128 * EVAL_EVERY * 2
    merge_groups = True  # the lander's per-update cost is nearly flat in the batch (12 vs 40 runs)
    #: the relaxed lander flies straight through the removed obstacle (class THROUGH), so its gate asks only that
    #: it left the source class; W counts evaluations, 5 × 2 560 = 12.8 k steps (Navigation's 20 × 128 = 2.6 k)
    stage_rule = {"relax_gate": "left", "plateau_window": 5}

    def make_env(self, cells: int = 1, reference: bool = False):
        return envs.make("lunar")

    def trajectory_figure(self, records, methods, columns, path):
        from experiments.report import plots

        return plots.lander_trajectories(records, columns, path, methods)

    def class_name(self, codes):
        return envs.LunarLander.class_names[int(codes[0])]

    def class_codes(self, column):
        return [_CODE[column[1]]], [_CODE[column[0]]]

    def threshold_tasks(self, columns, methods):
        targets = sorted({c[1] for c in columns})
        return [TaskKey(target=t) for t in targets] + [TaskKey("relaxed", t) for t in targets]

    def task_of(self, env, key):
        import jax.numpy as jnp

        params = env.make_params(homotopy=key.target)
        return params.replace(barrier_mask=jnp.zeros_like(params.barrier_mask)) if key.role == "relaxed" else params

    def paper_threshold(self, name):
        return THRESHOLD

    def plan(self, column, kind, budget):
        tgt = column[1]
        if kind == "paper":  # the obstacle's sizes
            return StagePlan("scale", SIZES, "barrier_scale", (TaskKey("relaxed", tgt).name,) + (tgt,) * len(SIZES),
                             len(SIZES) + 1)
        if kind == "reward":
            names = (TaskKey("relaxed", tgt).name,) + (tgt,) * len(REWARD_WEIGHTS)
            return StagePlan("reward", REWARD_WEIGHTS, threshold_names=names, rows=len(REWARD_WEIGHTS) + 1)
        if kind == "auto-reward":
            return StagePlan("reward", (1.0,), threshold_names=(TaskKey("relaxed", tgt).name, tgt),
                             rows=AUTO_REWARD_ROWS,
                             stage_budget=budget // AUTO_REWARD_ROWS)
        raise ValueError(f"Table 3 has no {kind!r} schedule")



TABLE = Table3()
