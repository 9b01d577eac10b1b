"""Table 1 of the paper: Navigation 1, barrier sizes 1/3/5/7, Right → Left (PAPER.md, SPEC §2.4–§2.6).

What a sweep of this table needs: the env, the source and target tasks per size, Ours' schedule per size, the
paper's thresholds and numbers.
"""

from __future__ import annotations

import envs

NAME = "nav1"
TITLE = "Table 1 — Navigation 1, barrier sizes, Right → Left (steps ×1000 to reach the threshold)"
SIZES = (1, 3, 5, 7)
METHODS = ("ours", "pnn", "l2sp", "bss", "finetune", "random")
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


def threshold_tasks(sizes) -> list[str]:
    """Every task whose threshold the sweep calibrates: the relaxed task and each barrier size any stage uses."""
    stage_sizes = sorted({s for size in sizes for s in schedule(size)} | set(map(float, sizes)))
    return ["relaxed"] + [f"size{s:g}" for s in stage_sizes]


def task_of(env, name: str, homotopy: str):
    if name == "relaxed":
        return task(env, 1.0, homotopy, relaxed=True)
    return task(env, float(name.removeprefix("size")), homotopy)


def paper_threshold(name: str) -> float:
    """The paper's value for a task, for ``--paper-thresholds``. The paper gives none for the relaxed task and
    the intermediate size 4: we use its size-1 value for the relaxed task (no barrier) and the mean of its
    sizes 3 and 5 for size 4 (documented approximations)."""
    if name == "relaxed":
        return PAPER_THRESHOLDS[1]
    size = float(name.removeprefix("size"))
    if int(size) in PAPER_THRESHOLDS and size == int(size):
        return PAPER_THRESHOLDS[int(size)]
    if size == 4.0:
        return (PAPER_THRESHOLDS[3] + PAPER_THRESHOLDS[5]) / 2
    raise ValueError(f"the paper has no threshold for {name}; calibrate it instead")
