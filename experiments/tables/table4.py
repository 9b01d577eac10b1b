"""Table 4 of the paper: Fetch Reach around a wall, classes L (+y) / R (−y) (PAPER.md Table 4, SPEC §5), on the
contact-free kinematic Fetch arm of :mod:`envs.fetch`.

**Under PPO this table asks no transfer question.** Reward, 12-step horizon, goal, wall, threshold and budget are
the reference's, and PPO from scratch (the Random row) solves the target in about 13 k of the 512 k steps
(``table4_online``: Random 5/5 in 12.7 k per direction), faster than any transfer could pay back. The paper's "every
baseline > 500 k" most likely measures its learner (Stable-Baselines HER + DDPG with default settings: no action
noise, and a HER ``compute_reward`` that reads the live simulator, so relabelled rewards are wrong; SPEC §5.4), not
a homotopy barrier. The table is kept as a reproduction of the setting and a check of the stack; its Random row's
learning curve (the snapshot's ``learning_curves.png`` and ``survival.png``) is the from-scratch curve.

Columns are the ordered pairs ``("L", "R")`` and ``("R", "L")``. Sources are trained from scratch on their class
with the full wall cost (−10 per step in contact; the reference's comment hints its sources were trained relaxed:
AMBIGUOUS, SPEC §5.5) and checked by the class oracle. Ours relaxes the wall cost (α = 0; the wall still blocks the
gripper, as the reference's physical wall did), then, as the paper's table says per direction: L→R one step to the
full cost; R→L the reward weights 0.1, 0.5, 1 (the reference's c = −1, −5, −10). Success: return ≥ 10 (the paper's
"> 10": a success, +10, within the penalties) on a deterministic episode (the env has no randomness) and, by
default, the target class.

**The learner is PPO, not the reference's HER + DDPG** (SPEC §5.4: DDPG without exploration noise and a HER
relabelling that reads the live simulator; neither is worth reproducing, and the transfer methods are defined on
PPO in this stack). Settings: 16 envs × 32 steps per update (512, about 40 episodes of 12 steps), 4 minibatches,
4 epochs, Adam 3e-4, no entropy bonus, running observation normalisation, 64×64 tanh towers.

**The 12-step limit is part of the task**: the observation carries the elapsed fraction ``t / 12`` (the env's
``time_obs``) and an episode that reaches the limit ends there, with no bootstrap. The field's convention (Pardo
et al., ICML 2018): observe a time limit that belongs to the task and treat it as terminal; bootstrap only a limit
that does not. Here the reward itself decays with ``0.97^(k−1)`` and the episode is 12 steps, so time belongs to
the task. Before (no time in the observation, V(final obs) bootstrapped at the limit), the critic valued hovering
short of the face on the target side as an endless stream of about 0.3 per step (≈ 0.3 / (1 − γ) ≈ 30 > the +10
of arriving): PPO from scratch fell back to hovering (return ≈ 1.8) after its first success in 4 of 6 runs and
passed on 7–57 % of its later evaluations; with the limit observed and terminal, on 100 % (3 seeds per pair,
``experiments/results/fetch_time_limit.md``). The sources still arrive on the last step: under this reward that is
the optimum (each step on the target side pays ``s·(g_y − 0.745)·0.97^(k−1)``, so a later arrival collects more),
not a critic's mistake. ``--env-option time_obs=False`` restores the reference's 16-dim observation (still
without the bootstrap). The reference evaluated one episode every 10 000 steps; here every 4 updates (2 048 steps).
Budget 512 k steps per run (the paper's), 5 seeds.
"""

from __future__ import annotations

from envs.core import LEFT, RIGHT
from experiments.tables.tabledef import PairTable, auto_reward_plan, reward_plan

NAME = "fetch"
TITLE = "Table 4 — Fetch Reach around a wall, classes L / R (steps ×1000 to return ≥ 10)"
CLASSES = ("L", "R")
PAIRS = (("L", "R"), ("R", "L"))
METHODS = ("ours", "pnn", "l2sp", "bss", "finetune", "random")
ALL_METHODS = METHODS + ("ours-reward", "entropy", "deeper", "dropout", "ours-head", "ours-auto-reward")
SEEDS = 5
BUDGET = 512_000
THRESHOLD = 10.0
#: the paper's schedules: L→R one step (relaxed, then the full cost); R→L reward weights 0.1, 0.5, 1
SCHEDULES = {("L", "R"): (1.0,), ("R", "L"): (0.1, 0.5, 1.0)}
REWARD_WEIGHTS = (0.1, 0.5, 1.0)  # ``ours-reward``: the R→L schedule in both directions
AUTO_REWARD_ROWS = 4
EVAL_EVERY = 4

#: the paper's Table 4 (thousands of steps; None = "> 500")
PAPER = {
    "ours": {("L", "R"): (308.7, 167.7), ("R", "L"): (274.0, 130.5)},
    "pnn": {("L", "R"): None, ("R", "L"): None},
    "l2sp": {("L", "R"): None, ("R", "L"): None},
    "bss": {("L", "R"): None, ("R", "L"): None},
    "finetune": {("L", "R"): None, ("R", "L"): None},
    "random": {("L", "R"): None, ("R", "L"): None},
}
PAPER_LETTERS = {("ours", ("L", "R")): "pb", ("ours", ("R", "L")): "plbf"}
_CODE = {"L": LEFT, "R": RIGHT}


class Table4(PairTable):
    """Table 4 for the sweep (columns: (source, target) class pairs)."""

    name, title, methods, all_methods = NAME, TITLE, METHODS, ALL_METHODS
    columns, seeds, budget, margin, calibrate = PAIRS, SEEDS, BUDGET, 0.0, False
    paper, paper_letters = PAPER, PAPER_LETTERS
    paper_thresholds_note = "10 for every task and stage (the paper's 'return > 10'; 1 deterministic episode)"
    column_sets = {"all": PAIRS, "table4": PAIRS}
    classes, env_label, example, env_name, class_code = CLASSES, "Fetch", "L-R", "fetch", _CODE
    source_budget_factor, source_candidates = 1, 2
    curve_ylim, stage_ylim, curves_per_row = (-40.0, 15.0), (-60.0, 15.0), 4
    ppo_options = {"n_envs": 16, "n_steps": 32, "n_minibatches": 4, "n_epochs": 4, "eval_episodes": 1,
                   "eval_every": EVAL_EVERY, "normalize_obs": True, "bootstrap_truncation": False}
    default_env_options = {"time_obs": True}
    hp = {"learning_rate": 3e-4, "ent_coef": 0.0}
    sanity_rows = True  # zero-action and uniform-random policies by the table's rule, under the table
    quick_budget = 16 * 32 * EVAL_EVERY * 2
    merge_groups = True
    stage_rule = {"plateau_window": 10}  # 10 evaluations = 20 480 steps

    def trajectory_figure(self, records, methods, columns, path):
        from experiments.report import plots

        return plots.fetch_trajectories(records, columns, path, methods)

    def reference_steps(self, n_stages: int) -> list[int]:
        raise ValueError("the Fetch reference kept the best checkpoint of each stage (no fixed steps per stage); "
                         "use --protocol online or threshold")

    def paper_threshold(self, name):
        return THRESHOLD

    def plan(self, column, kind, budget):
        tgt = column[1]
        weights = SCHEDULES[column] if kind == "paper" else REWARD_WEIGHTS if kind == "reward" else None
        if weights is not None:
            return reward_plan(tgt, weights)
        if kind == "auto-reward":
            return auto_reward_plan(tgt, AUTO_REWARD_ROWS, budget)
        raise ValueError(f"Table 4 has no {kind!r} schedule")


TABLE = Table4()
