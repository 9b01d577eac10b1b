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
                    ylim=(-100.0, 70.0)) -> Path:
    """Target-task deterministic return vs env steps, mean and ±std over seeds, one panel per barrier size.

    Returns are clipped to ``ylim`` for readability (one collision step costs 1000)."""
    fig, axes = plt.subplots(1, len(sizes), figsize=(4.2 * len(sizes), 3.6), squeeze=False, sharey=True)
    for ax, size in zip(axes[0], sizes):
        for m in methods:
            runs = [r for r in records if r["method"] == m and r["size"] == size]
            if not runs:
                continue
            steps = np.asarray(runs[0]["history"]["steps"]) / 1000
            rets = np.asarray([[np.nan if v is None else v for v in r["history"]["target_return"]] for r in runs])
            rets = np.clip(rets, *ylim)
            mean, std = np.nanmean(rets, 0), np.nanstd(rets, 0)
            ax.plot(steps, mean, color=COLORS.get(m), label=LABELS.get(m, m), lw=1.2)
            ax.fill_between(steps, mean - std, mean + std, color=COLORS.get(m), alpha=0.12, lw=0)
        if size in thresholds:
            ax.axhline(thresholds[size], color="k", ls=":", lw=0.8, label="success threshold")
        ax.set_title(f"barrier size {size}")
        ax.set_xlabel("env steps (×1000)")
        ax.set_ylim(*ylim)
    axes[0][0].set_ylabel(f"target return (clipped to {ylim})")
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
