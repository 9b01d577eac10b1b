"""Table 2 of the paper and its appendix: Navigation 2, the twelve ordered source → target class pairs
(PAPER.md Table 2 — the LL row —, SPEC §3).

Columns are pairs such as ``("LL", "LR")`` (written ``LL-LR`` on the command line). The sources are trained
from scratch on their class (full barriers) and checked by the homotopy oracle. Success and every stage's
convergence: deterministic return ≥ 3000 (the paper's rule, SPEC §3.5), and by default the target class.
"""

from __future__ import annotations

import itertools

import envs
from experiments.tables.tabledef import PairTable, StagePlan, TaskKey

NAME = "nav2"
TITLE = "Table 2 — Navigation 2, four homotopy classes, source → target (steps ×1000 to reach 3000)"
CLASSES = ("LL", "LR", "RL", "RR")
PAIRS = tuple((s, t) for s, t in itertools.product(CLASSES, CLASSES) if s != t)
TABLE2_PAIRS = (("LL", "LR"), ("LL", "RL"), ("LL", "RR"))
METHODS = ("ours-forward", "ours-backward", "ours-reward", "pnn", "l2sp", "bss", "finetune", "random")
ALL_METHODS = METHODS + ("ours", "entropy", "deeper", "dropout", "ours-head", "ours-auto-reward",
                         "ours-auto-barrier")
SEEDS = 10
BUDGET = 300_000
THRESHOLD = 3000.0

#: SPEC §3.5, written there as [upper width, lower width]; converted below to our (lower, upper)
_FORWARD_UL = ((.2, 0), (.5, 0), (1, 0), (3, 0), (6, 0), (9, 0), (9, .2), (9, .5), (9, 1), (9, 3), (9, 6), (9, 8),
               (9, 8.25), (9, 8.5), (9, 8.75), (9, 9))
_BACKWARD_UL = ((0, .2), (0, .5), (0, 1), (0, 3), (0, 6), (0, 9), (.01, 9), (.05, 9), (.1, 9), (.2, 9), (.5, 9),
                (1, 9), (3, 9), (6, 9), (9, 9))
FORWARD = tuple((float(lo), float(up)) for up, lo in _FORWARD_UL)  # grow the upper barrier first
BACKWARD = tuple((float(lo), float(up)) for up, lo in _BACKWARD_UL)  # grow the lower barrier first
REWARD_WEIGHTS = (0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0)
#: the schedule the reference used for each pair (SPEC §3.5); "ours" follows it
REFERENCE_SCHEDULE = {**{p: "forward" for p in [("RR", "LR"), ("LL", "RR"), ("LR", "LL"), ("LR", "RL"),
                                                 ("RL", "LR")]},
                      **{p: "backward" for p in [("LL", "LR"), ("LL", "RL"), ("RR", "RL"), ("RR", "LL"),
                                                  ("LR", "RR"), ("RL", "LL"), ("RL", "RR")]}}

AUTO_REWARD_ROWS = 8
AUTO_BARRIER_CELLS = 8  # cells per barrier (both barriers: 16)
AUTO_BARRIER_STAGES = 6

#: the paper's Table 2 (LL row), thousands of steps; None = "> 300". "Ours: barrier" is the pair's reference
#: schedule (backward for LL→LR and LL→RL, forward for LL→RR).
PAPER = {
    "ours": {("LL", "LR"): (88.1, 3.2), ("LL", "RL"): (52.1, 14.2), ("LL", "RR"): (48.1, 13.2)},
    "ours-backward": {("LL", "LR"): (88.1, 3.2), ("LL", "RL"): (52.1, 14.2)},
    "ours-forward": {("LL", "RR"): (48.1, 13.2)},
    "ours-reward": {("LL", "LR"): (63.2, 9.1), ("LL", "RL"): (47.1, 10.9), ("LL", "RR"): (56.5, 9.9)},
    "pnn": {("LL", "LR"): (101.9, 37.2), ("LL", "RL"): None, ("LL", "RR"): (119.2, 36.4)},
    "l2sp": {("LL", "LR"): (130.6, 28.6), ("LL", "RL"): None, ("LL", "RR"): None},
    "bss": {("LL", "LR"): None, ("LL", "RL"): None, ("LL", "RR"): None},
    "finetune": {("LL", "LR"): (141.2, 12.1), ("LL", "RL"): None, ("LL", "RR"): None},
    "random": {("LL", "LR"): (43.5, 4.1), ("LL", "RL"): None, ("LL", "RR"): (169.4, 27.1)},
}
#: letters on the paper's Ours rows, by (method, column)
PAPER_LETTERS = {("ours-forward", ("LL", "RR")): "plbf", ("ours", ("LL", "RR")): "plbf",
                 ("ours-reward", ("LL", "LR")): "plbf", ("ours-reward", ("LL", "RL")): "plbf"}

_CODE = {"L": envs.LEFT, "R": envs.RIGHT}
_LETTER = {envs.LEFT: "L", envs.RIGHT: "R", envs.THROUGH: "T", envs.NOT_REACHED: "-"}


def codes(cls: str) -> list[int]:
    return [_CODE[c] for c in cls]


class Table2(PairTable):
    """Table 2 and its appendix for the sweep (columns: (source, target) class pairs)."""

    name, title, methods, all_methods = NAME, TITLE, METHODS, ALL_METHODS
    columns, seeds, budget, margin, calibrate = PAIRS, SEEDS, BUDGET, 0.0, False
    paper, paper_letters = PAPER, PAPER_LETTERS
    paper_thresholds_note = "3000 for every task (the paper's rule)"
    auto_barrier_cells = AUTO_BARRIER_CELLS
    column_sets = {"all": PAIRS, "table2": TABLE2_PAIRS}
    classes, env_label, example = CLASSES, "Navigation 2", "LL-LR"
    source_budget_factor, source_candidates = 4, 6
    n_sources = 3  # transfer results that do not hang on one source (seed i uses source i mod 3)
    source_pick = "steerable"  # the least saturated passing candidates (why: experiments/results/table2_online_30*)
    #: the critic and the advantages see rewards ×1e-3 (returns 3–4.5 instead of 3000–4500, the heading penalty
    #: −100 instead of −100 000 per step): at the reference's scale the value clip of 0.2 and the gradient-norm
    #: clip of 0.5 (global, so the value loss's huge gradient shrinks the policy's) leave PPO from scratch solving
    #: LL→LR 5/10 and LL→RL 3/10 in 300 k steps; ×1e-3 gives 9/10 and 8/10 (``sweep nav2 --pairs LL-LR LL-RL
    #: --methods random --seeds 10 --hp reward_scale=0.001``; without the value clip instead: 0/10 and 0/10)
    online_hp = {"reward_scale": 1e-3}
    reference_relax_steps, reference_stage_steps, reference_margin = 300_000, 100_000, 100.0  # SPEC §1.3, §3.5

    curve_ylim, stage_ylim, curves_per_row = (-2000.0, 5000.0), (-3000.0, 5000.0), 4

    def trajectory_figure(self, records, methods, columns, path):
        from experiments.report import plots
        from experiments.report.scoring import is_ours

        return plots.nav2_trajectories(records, columns, path, methods) if any(map(is_ours, methods)) else None

    def make_env(self, cells: int = 1, reference: bool = False):
        return envs.Navigation2(cells_per_barrier=cells, persist_pid=reference)

    def stage_rows(self, cur, column, plan, reference: bool = False):
        """The reference's reward-weight envs (SPEC §3.4) charge walls 0 and, for LL/RR targets, drop the goal
        bonus — in every weighted stage; the relaxed stage and the target evaluation are the clean envs."""
        if not (reference and plan.kind == "reward"):
            return cur
        import jax.numpy as jnp

        rows = jnp.arange(cur.thresholds.shape[0]) >= 1
        st = cur.stages
        bonus = 0.0 if column[1] in ("LL", "RR") else 1.0
        return cur.replace(stages=st.replace(
            wall_penalty=jnp.where(rows, 0.0, st.wall_penalty).astype(st.wall_penalty.dtype),
            goal_bonus=jnp.where(rows, st.goal_bonus * bonus, st.goal_bonus).astype(st.goal_bonus.dtype)))

    def class_name(self, c):
        return "".join(_LETTER[int(x)] for x in c)

    def class_codes(self, column):
        return codes(column[1]), codes(column[0])

    def threshold_tasks(self, columns, methods):
        return [TaskKey(target=t) for t in sorted({c[1] for c in columns})]

    def task_of(self, env, key):
        return env.make_params(homotopy=key.target)

    def paper_threshold(self, name):
        return THRESHOLD

    def plan(self, column, kind, budget):
        tgt = column[1]
        kind = REFERENCE_SCHEDULE[column] if kind == "paper" else kind
        if kind in ("forward", "backward"):
            sched = FORWARD if kind == "forward" else BACKWARD
            return StagePlan("scale", sched, "barrier_scale", (tgt,) * (len(sched) + 1), len(sched) + 1)
        if kind == "reward":
            return StagePlan("reward", REWARD_WEIGHTS, threshold_names=(tgt,) * (len(REWARD_WEIGHTS) + 1),
                             rows=len(REWARD_WEIGHTS) + 1)
        if kind == "auto-reward":
            return StagePlan("reward", (1.0,), threshold_names=(tgt, tgt), rows=AUTO_REWARD_ROWS,
                             stage_budget=budget // AUTO_REWARD_ROWS)
        if kind == "auto-barrier":
            n = AUTO_BARRIER_STAGES
            return StagePlan("auto-barrier", threshold_names=(tgt,) * (n + 1), rows=n + 1, n_stages=n)
        raise ValueError(f"Table 2 has no {kind!r} schedule")



TABLE = Table2()
