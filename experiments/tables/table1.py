"""Table 1 of the paper: Navigation 1, barrier sizes 1/3/5/7, Right → Left (PAPER.md, SPEC §2.4–§2.6).

What a sweep of this table needs: the env, the source and target tasks per size, Ours' schedule per size, the
paper's thresholds and numbers.
"""

from __future__ import annotations

import envs
from envs.core import CLASS_NAMES
from experiments.tables.tabledef import StagePlan, TableDef, TaskKey

NAME = "nav1"
TITLE = "Table 1 — Navigation 1, barrier sizes, Right → Left (steps ×1000 to reach the threshold)"
SIZES = (1, 3, 5, 7)
METHODS = ("ours", "pnn", "l2sp", "bss", "finetune", "random")
ALL_METHODS = METHODS + ("entropy", "deeper", "dropout", "ours-head", "ours-auto-reward", "ours-auto-barrier")
SEEDS = 5
BUDGET = 256_000
SOURCE_CLASS, TARGET_CLASS = "right", "left"
THRESHOLD_MARGIN = 2.0  # success at threshold − 2 (SPEC §2.4)

#: Ours: barrier sizes of the curriculum after the relaxed stage (SPEC §1.4: one step, except [4, 7] for 7).
SCHEDULES = {1: (1.0,), 3: (3.0,), 5: (5.0,), 7: (4.0, 7.0)}

#: the paper's thresholds (best-return means of three from-scratch runs; success at −2)
PAPER_THRESHOLDS = {1: 61.89, 3: 62.80, 5: 60.75, 7: 53.74}

#: the paper's Table 1: (mean, std) in thousands of steps, or None for "> 256"
PAPER = {
    "ours": {1: (117.4, 128.6), 3: (162.6, 70.5), 5: (102.7, 87.8), 7: (112.3, 111.3)},
    "pnn": {1: (92.2, 102.0), 3: (138.6, 92.1), 5: (159.8, 90.6), 7: (119.2, 125.0)},
    "l2sp": {1: (138.2, 61.3), 3: None, 5: None, 7: None},
    "bss": {1: None, 3: None, 5: None, 7: None},
    "finetune": {1: (141.1, 53.0), 3: None, 5: (157.0, 100.0), 7: (241.0, 27.5)},
    "random": {1: (54.6, 61.5), 3: (88.4, 59.4), 5: (145.0, 74.8), 7: (77.1, 40.6)},
}
#: the paper's significance letters on Ours (p = PNN, l = L²-SP, b = BSS, f = Fine-tune)
PAPER_LETTERS = {1: "", 3: "f", 5: "lb", 7: "lbf"}


def make_env() -> envs.Navigation1:
    return envs.Navigation1()


def task(env: envs.Navigation1, size: float, homotopy: str, relaxed: bool = False):
    """``EnvParams`` of a barrier of side ``size``; ``relaxed`` turns its penalty off (the geometry stays)."""
    params = env.make_params(barrier_size=float(size), homotopy=homotopy)
    return params.replace(barrier_mask=params.barrier_mask & (not relaxed))


def schedule(size: float) -> tuple[float, ...]:
    """Ours' barrier sizes after the relaxed stage; a size the paper did not use gets a one-step schedule."""
    return SCHEDULES.get(size, (float(size),))


RELAXED = TaskKey("relaxed")


def size_task(size: float) -> TaskKey:
    """The task of one barrier size."""
    return TaskKey(size=float(size))


def threshold_tasks(sizes) -> list[TaskKey]:
    """Every task whose threshold the sweep calibrates: the relaxed task and each barrier size any stage uses."""
    stage_sizes = sorted({s for size in sizes for s in schedule(size)} | set(map(float, sizes)))
    return [RELAXED] + [size_task(s) for s in stage_sizes]


def task_of(env, key: TaskKey, homotopy: str):
    if key.role == "relaxed":
        return task(env, 1.0, homotopy, relaxed=True)
    return task(env, key.size, homotopy)


def paper_threshold(key: TaskKey) -> float:
    """The paper's value for a task, for ``--paper-thresholds``. The paper gives none for the relaxed task and
    the intermediate size 4: we use its size-1 value for the relaxed task (no barrier) and the mean of its
    sizes 3 and 5 for size 4 (documented approximations)."""
    if key.role == "relaxed":
        return PAPER_THRESHOLDS[1]
    size = key.size
    if int(size) in PAPER_THRESHOLDS and size == int(size):
        return PAPER_THRESHOLDS[int(size)]
    if size == 4.0:
        return (PAPER_THRESHOLDS[3] + PAPER_THRESHOLDS[5]) / 2
    raise ValueError(f"the paper has no threshold for {key.name}; calibrate it instead")


#: automatic curricula: rows of the auto-reward table (its budget share is budget / rows), and Algorithm 2's
#: barrier grid and number of barrier-set stages
AUTO_REWARD_ROWS = 6
AUTO_BARRIER_CELLS = 8  # cells per side of the barrier
AUTO_BARRIER_STAGES = 3


class Table1(TableDef):
    """Table 1 for the sweep (columns: barrier sizes)."""

    name, title, methods, all_methods = NAME, TITLE, METHODS, ALL_METHODS
    columns, seeds, budget, margin, calibrate = SIZES, SEEDS, BUDGET, THRESHOLD_MARGIN, True
    paper, paper_letters = PAPER, {("ours", c): v for c, v in PAPER_LETTERS.items()}
    auto_barrier_cells = AUTO_BARRIER_CELLS
    column_flag, source_candidates = "sizes", 4  # with 2, neither size-5 candidate of this session went right
    n_sources = 3  # transfer results that do not hang on one source (seed i uses source i mod 3)
    # SPEC §2.6: the reference trained every stage with its 256 k default and picked the stage checkpoints by
    # hand; we run each stage for the table budget and count with the ±2 of its thresholds (SPEC §2.4)
    reference_relax_steps = reference_stage_steps = BUDGET
    reference_margin = THRESHOLD_MARGIN

    def trajectory_figure(self, records, methods, columns, path):
        if "ours" not in methods:
            return None
        from experiments.report import plots

        return plots.trajectories(records, list(columns), {s: schedule(s) for s in columns}, path)

    def make_env(self, cells: int = 1, reference: bool = False):
        return envs.Navigation1(cells_per_side=cells, persist_pid=reference)

    def parse_column(self, text):
        try:
            size = float(text)
        except ValueError:
            raise ValueError(f"a barrier size is a number, got {text!r}") from None
        if not (0 < size < 50):  # the world is 50 × 50
            raise ValueError(f"a barrier size must be in (0, 50), got {text}")
        return int(size) if size == int(size) else size

    def column_label(self, column):
        return f"size {column}"

    def source_key(self, column):
        return column

    def source_task(self, env, key):
        return task(env, key, SOURCE_CLASS)

    def source_class_name(self, key):
        return SOURCE_CLASS

    def class_name(self, codes):
        return CLASS_NAMES[int(codes[0])]

    def target_task(self, env, column):
        return task(env, column, TARGET_CLASS)

    def class_codes(self, column):
        codes = {"left": envs.LEFT, "right": envs.RIGHT}
        return [codes[TARGET_CLASS]], [codes[SOURCE_CLASS]]

    def success_task(self, column):
        return size_task(column)

    def threshold_tasks(self, columns, methods):
        return threshold_tasks(columns)

    def task_of(self, env, key):
        return task_of(env, key, TARGET_CLASS)

    def paper_threshold(self, key):
        return paper_threshold(key)

    def plan(self, column, kind, budget):
        target = self.success_task(column).name
        if kind == "paper":
            sched = schedule(column)
            return StagePlan("scale", tuple(sched), "barrier_size",
                             (RELAXED.name,) + tuple(size_task(s).name for s in sched), len(sched) + 1)
        if kind == "auto-reward":
            return StagePlan("reward", (1.0,), threshold_names=(RELAXED.name, target), rows=AUTO_REWARD_ROWS,
                             stage_budget=budget // AUTO_REWARD_ROWS)
        if kind == "auto-barrier":
            n = AUTO_BARRIER_STAGES
            return StagePlan("auto-barrier", threshold_names=(RELAXED.name,) + (target,) * n, rows=n + 1, n_stages=n)
        raise ValueError(f"Table 1 has no {kind!r} schedule")

    def describe_column(self, column):
        return {"size": column}


TABLE = Table1()
