"""Table 5 of the paper, right column: Assistive Feeding, the barrier a band of spoon rolls near the mouth, Up → Down
(PAPER.md Table 5, SPEC §7), on the contact-free PR2 arm of :mod:`envs.feeding`.

The one column is the pair ``("Up", "Down")``. The source is trained from scratch on Up with the band and checked by
the class oracle (the side of φ₀ the spoon's roll is on when it comes within 0.1 m of the mouth). Ours is the
reference's one stage: relax the band (``…DownNo``), then the full band (``…DownAdjust`` with obs_size and
rew_factor 1). Every method's target is the same reward (k = 3; the reference's baselines ran on k = 3 and Ours on
k = 1, SPEC §7.3). Success: the 2-episode deterministic mean return at the threshold calibrated by the paper's rule
(the mean best return of 3 from-scratch runs on the task, minus the margin 5; the paper's 80 ± 5 is for a reward
with the contact terms this kinematic env drops) and, by default, both episodes in the target class (more than
half of them, ``eieo_jax.ppo.MAJORITY``; before 2026-12-22 the last episode's class).

**Learner**: the reference's PPO (SPEC §7.2) is 10 epochs × 32 minibatches on 200 steps × cpu_count processes,
lr 3e-4 decayed linearly, observation and reward normalisation. Here: 8 envs × 200 steps (1 600 per update),
8 minibatches of 200, 4 epochs (a CPU-sized optimisation: the reference's 320 minibatch steps per update would be
10× the cost), Adam 3e-4 decayed linearly to 0 over each run (the reference's, ``PPOConfig.lr_decay``;
``--lr-decay off`` gives the constant rate of the tables before it), running observation normalisation, entropy 0,
bootstrapping at the 200-step limit; 2 deterministic episodes every 5 updates.

**Rewards are not normalised**, although the reference wrapped its envs in ``VecNormalize`` (``--reward-norm on``
gives it): at this budget it breaks PPO from scratch on the banded task, so the calibrated threshold collapses
(``python -m experiments.sweep feeding --stop-at-success`` with both options on: the three calibration runs' mean
best return on Down −0.76, Random 1/3; with reward normalisation alone 36.05, Random 2/3; with the decay alone
95.24, Random 3/3 — the constant-rate, raw-reward learner before them: 97.35). A guess, not measured: the clip at
±10 of the normalised reward truncates the +100 of reaching the mouth.
Budget: the paper's grid, 2 M steps per run and 10 seeds, spread over 3 sources (the paper: 10 runs from 3
sources), is the default since 2026-12-22 (with ``--stop-at-success`` it is well under an hour on 2 cores).
Before, the CPU default of 320 k made the plateau window (10 evaluations × 5 updates × 1 600 steps = 80 k) equal to
the relaxed stage's cap (¼ of 320 k), so the relaxed stage always ran 80 k and Ours' steps were the protocol's
floor (88.0 ± 0.0); at 2 M the window is 4 % of the budget and the cap 500 k (every table's text states its window
against its budget: ``experiments.report.summary.plateau_note``).
"""

from __future__ import annotations

from envs.core import LEFT, RIGHT
from experiments.tables.tabledef import PairTable, TaskKey, auto_reward_plan, reward_plan, schedule_kind

NAME = "feeding"
TITLE = "Table 5 (Feeding) — Assistive Feeding, spoon-roll band, Up → Down (steps ×1000 to the threshold)"
CLASSES = ("Up", "Down")
PAIRS = (("Up", "Down"),)
METHODS = ("ours", "pnn", "l2sp", "bss", "finetune", "random")
ALL_METHODS = METHODS + ("ours-reward", "entropy", "deeper", "dropout", "ours-head",
                         "ours-auto-reward")
SEEDS = 10
BUDGET = 2_000_000
N_SOURCES = 3
MARGIN = 5.0
REWARD_WEIGHTS = (0.1, 0.5, 1.0)  # ``ours-reward`` (beyond the paper: it had one stage)
AUTO_REWARD_ROWS = 4
EVAL_EVERY = 5

#: the paper's Table 5, Feeding column (thousands of steps; None = "> 2000")
PAPER = {
    "ours": {("Up", "Down"): (416.0, 32.0)},
    "pnn": {("Up", "Down"): None},
    "l2sp": {("Up", "Down"): None},
    "bss": {("Up", "Down"): None},
    "finetune": {("Up", "Down"): None},
    "random": {("Up", "Down"): (494.0, 28.0)},
}
PAPER_LETTERS = {("ours", ("Up", "Down")): "plbf"}
_CODE = {"Up": RIGHT, "Down": LEFT}


class Table5Feeding(PairTable):
    """Table 5's Feeding column for the sweep."""

    name, title, methods, all_methods = NAME, TITLE, METHODS, ALL_METHODS
    columns, seeds, budget, margin, calibrate = PAIRS, SEEDS, BUDGET, MARGIN, True
    paper, paper_letters = PAPER, PAPER_LETTERS
    paper_thresholds_note = "80 ± 5 in the paper (a reward with contact terms); calibrated here, margin 5"
    column_sets = {"all": PAIRS}
    classes, env_label, example, env_name, class_code = CLASSES, "Feeding", "Up-Down", "feeding", _CODE
    source_budget_factor, source_candidates, n_sources = 1, 4, N_SOURCES
    curve_ylim, stage_ylim, curves_per_row = (-150.0, 110.0), (-200.0, 110.0), 4
    ppo_options = {"n_envs": 8, "n_steps": 200, "n_minibatches": 8, "n_epochs": 4, "eval_episodes": 2,
                   "eval_every": EVAL_EVERY, "normalize_obs": True, "bootstrap_truncation": True,
                   "lr_decay": True}
    hp = {"learning_rate": 3e-4, "ent_coef": 0.0}
    sanity_rows = True  # zero-action and uniform-random policies by the table's rule, under the table
    quick_budget = 8 * 200 * EVAL_EVERY * 2
    merge_groups = True
    stage_rule = {"plateau_window": 10}

    def trajectory_figure(self, records, methods, columns, path):
        from experiments.report import plots

        return plots.feeding_trajectories(records, columns, path, methods)

    def reference_steps(self, n_stages: int) -> list[int]:
        raise ValueError("the Feeding reference ran 2 M steps per stage and picked a checkpoint by hand; use "
                         "--protocol online or threshold")

    def threshold_tasks(self, columns, methods):
        """The targets and the relaxed tasks; the intermediate stages' (the same task as the target, calibrated
        apart) only when a multi-stage Ours variant runs, since each costs from-scratch calibration runs."""
        from eieo_jax import get_method

        targets = sorted({c[1] for c in columns})
        multi = any(schedule_kind(m) in ("reward", "auto-reward") for m in methods if get_method(m).curriculum)
        roles = ("relaxed", "stage") if multi else ("relaxed",)
        return [TaskKey(target=t) for t in targets] + [TaskKey(role, t) for t in targets for role in roles]

    def paper_threshold(self, name):
        return 80.0

    def plan(self, column, kind, budget):
        tgt = column[1]
        if kind in ("paper", "reward"):
            return reward_plan(tgt, (1.0,) if kind == "paper" else REWARD_WEIGHTS)
        if kind == "auto-reward":
            return auto_reward_plan(tgt, AUTO_REWARD_ROWS, budget)
        raise ValueError(f"the Feeding table has no {kind!r} schedule")


TABLE = Table5Feeding()
