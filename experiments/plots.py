"""PNG figures from per-run records: learning curves and trajectories over the barrier."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as patches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from experiments.tables import LABELS  # noqa: E402

COLORS = {"ours": "tab:red", "pnn": "tab:purple", "l2sp": "tab:green", "bss": "tab:brown",
          "finetune": "tab:blue", "random": "tab:gray", "entropy": "tab:olive", "deeper": "tab:cyan",
          "dropout": "tab:pink"}


def learning_curves(records: list[dict], methods: list[str], sizes: list, thresholds: dict, path: Path,
                    ylim=(20.0, 70.0)) -> Path:
    """Two rows per barrier size: the best target return so far (mean ± std over seeds; single evaluations swing
    by 1000 per collision step, so the running best is what can be read) and the fraction of runs that have
    succeeded by each step count (the table's metric as a curve)."""
    from experiments.tables import steps_to_threshold

    fig, axes = plt.subplots(2, len(sizes), figsize=(4.2 * len(sizes), 6.4), squeeze=False, sharex=True)
    for col, size in enumerate(sizes):
        top, bottom = axes[0][col], axes[1][col]
        for m in methods:
            runs = [r for r in records if r["method"] == m and r["size"] == size]
            if not runs:
                continue
            steps = np.asarray(runs[0]["history"]["steps"]) / 1000
            rets = np.asarray([[-np.inf if v is None else v for v in r["history"]["target_return"]] for r in runs])
            best = np.clip(np.maximum.accumulate(rets, axis=1), *ylim)
            mean, std = best.mean(0), best.std(0)
            top.plot(steps, mean, color=COLORS.get(m), label=LABELS.get(m, m), lw=1.2)
            top.fill_between(steps, mean - std, mean + std, color=COLORS.get(m), alpha=0.12, lw=0)
            hits = [None if r.get("failed") else steps_to_threshold(r["history"], r["threshold"],
                                                                     r.get("target_class")) for r in runs]
            hit_k = np.asarray([np.inf if h is None else h / 1000 for h in hits])
            bottom.step(steps, (hit_k[None, :] <= steps[:, None]).mean(1), where="post", color=COLORS.get(m),
                        label=LABELS.get(m, m), lw=1.2)
        if size in thresholds:
            top.axhline(thresholds[size], color="k", ls=":", lw=0.8, label="success threshold")
        top.set_title(f"barrier size {size}")
        top.set_ylim(*ylim)
        bottom.set_ylim(-0.02, 1.02)
        bottom.set_xlabel("env steps (×1000)")
    axes[0][0].set_ylabel("best target return so far")
    axes[1][0].set_ylabel("fraction of runs succeeded")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


TRAJ_STYLE = {"initial": ("source", "tab:blue", "-"), "stage_0_end": ("relaxed", "tab:orange", "--"),
              "stage_1_end": ("intermediate stage", "tab:green", "-."), "final": ("final", "tab:red", "-")}


def trajectories(records: list[dict], sizes: list, schedules: dict, path: Path, method: str = "ours",
                 world=(50.0, 50.0), center=(25.0, 25.0)) -> Path:
    """Per size: the source, relaxed, intermediate-stage and final policies of ``method`` (first seed bold,
    other seeds' final policies thin) drawn over the barrier (intermediate barriers dashed)."""
    fig, axes = plt.subplots(1, len(sizes), figsize=(3.6 * len(sizes), 3.8), squeeze=False)
    for ax, size in zip(axes[0], sizes):
        runs = sorted([r for r in records if r["method"] == method and r["size"] == size and "trajectories" in r],
                      key=lambda r: r["seed"])
        for b in schedules.get(size, (size,)):
            ax.add_patch(patches.Rectangle((center[0] - b / 2, center[1] - b / 2), b, b, fill=b == size,
                                           color="0.3", alpha=0.5 if b == size else 1.0,
                                           ls="-" if b == size else "--", lw=1))
        if runs:
            n_stages = len(schedules.get(size, (size,))) + 1
            for name, (label, color, ls) in TRAJ_STYLE.items():
                if name.startswith("stage_") and (int(name.split("_")[1]) >= n_stages - 1
                                                  or int(name.split("_")[1]) >= runs[0].get("final_stage", 0)):
                    continue  # padding, or a stage this run never completed
                xy = np.asarray(runs[0]["trajectories"].get(name, []))
                if xy.size:
                    ax.plot(xy[:, 0], xy[:, 1], color=color, ls=ls, lw=1.6, label=label)
            for r in runs[1:]:
                xy = np.asarray(r["trajectories"]["final"])
                if xy.size:
                    ax.plot(xy[:, 0], xy[:, 1], color="tab:red", lw=0.5, alpha=0.5)
        ax.set_xlim(0, world[0])
        ax.set_ylim(0, world[1])
        ax.set_aspect("equal")
        ax.set_title(f"{LABELS.get(method, method)}, size {size}")
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
