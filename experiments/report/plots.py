"""PNG figures from per-run records: learning curves and trajectories over the barrier."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as patches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from eieo_jax.methods import METHODS  # noqa: E402
from experiments.report.scoring import LABELS  # noqa: E402

#: method -> its colour (``Method.colour``; a method without one takes matplotlib's next)
COLORS = {n: m.colour for n, m in METHODS.items() if m.colour}


def learning_curves(records: list[dict], methods: list[str], sizes: list, thresholds: dict, path: Path,
                    ylim=(20.0, 70.0), column_of=lambda r: r["size"], title=lambda c: f"barrier size {c}",
                    per_row: int = 6) -> Path:
    """Two rows per barrier size: the best target return so far (mean ± std over seeds; single evaluations swing
    by 1000 per collision step, so the running best is what can be read) and the fraction of runs that have
    succeeded by each step count (the table's metric as a curve)."""
    from experiments.report.scoring import steps_to_threshold

    n_rows = -(-len(sizes) // per_row)
    n_cols = min(len(sizes), per_row)
    fig, axes = plt.subplots(2 * n_rows, n_cols, figsize=(4.2 * n_cols, 6.4 * n_rows), squeeze=False, sharex=True)
    for ax in axes.flat[len(sizes) * 2:]:
        ax.axis("off")
    for i, size in enumerate(sizes):
        top, bottom = axes[2 * (i // per_row)][i % per_row], axes[2 * (i // per_row) + 1][i % per_row]
        for m in methods:
            runs = [r for r in records if r["method"] == m and column_of(r) == size]
            if not runs:
                continue
            steps = np.asarray(max((r["history"]["steps"] for r in runs), key=len)) / 1000
            best = np.clip(np.stack([_best_so_far(r["history"], steps * 1000) for r in runs]), *ylim)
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
        top.set_title(title(size))
        top.set_ylim(*ylim)
        bottom.set_ylim(-0.02, 1.02)
        bottom.set_xlabel("env steps (×1000)")
    for row in range(n_rows):
        axes[2 * row][0].set_ylabel("best target return so far")
        axes[2 * row + 1][0].set_ylabel("fraction of runs succeeded")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    cut = sum(bool(r.get("stopped_early")) for r in records if r["method"] in methods)
    if cut:  # --stop-at-success: say where curves end
        fig.suptitle(f"{cut} runs stopped at their first success (--stop-at-success): their best-so-far is held "
                     "flat after the stop", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _best_so_far(history: dict, grid: np.ndarray) -> np.ndarray:
    """Best target return at or before each step count of ``grid`` (runs may have different lengths, e.g. the
    two-phase auto-barrier runs); −inf before the first evaluation."""
    rets = np.asarray([-np.inf if v is None else v for v in history["target_return"]], float)
    best = np.maximum.accumulate(rets)
    idx = np.searchsorted(np.asarray(history["steps"]), grid, side="right") - 1
    return np.where(idx >= 0, best[np.clip(idx, 0, len(best) - 1)], -np.inf)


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


def nav2_trajectories(records: list[dict], columns: list, path: Path, methods: list[str]) -> Path:
    """Navigation 2: first panel, the four source classes (each class's source policy as the ``initial``
    trajectory of a run transferring from it); then one panel per pair with the source, relaxed and final
    trajectories of the first Ours variant present (first seed), other seeds' finals thin."""
    from experiments.report.scoring import is_ours, starts_from_source

    ours = [m for m in methods if is_ours(m)]
    fig, axes = plt.subplots(1, len(columns) + 1, figsize=(2.4 * (len(columns) + 1), 4.2), squeeze=False)

    def world(ax, title):
        for x0, y0, x1, y1 in ((0, 0, 4, 60), (46, 0, 50, 60)):
            ax.add_patch(patches.Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.6"))
        for yc in (30, 60):
            ax.add_patch(patches.Rectangle((20.5, yc - 2), 9, 4, color="0.3"))
        ax.add_patch(patches.Circle((25, 100), 5, fill=False, color="tab:green"))
        ax.set_xlim(0, 50)
        ax.set_ylim(0, 102)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=9)
        ax.set_xticks([])

    world(axes[0][0], "sources (4 classes)")
    colors = {"LL": "tab:blue", "LR": "tab:orange", "RL": "tab:green", "RR": "tab:purple"}
    for cls, color in colors.items():
        # the source is the initial policy of methods that start from it unchanged (not Random, not PNN's new heads)
        rec = next((r for r in records if r.get("source_class") == cls and "trajectories" in r
                    and starts_from_source(r["method"])), None)
        if rec is not None:
            xy = np.asarray(rec["trajectories"]["initial"])
            if xy.size:
                axes[0][0].plot(xy[:, 0], xy[:, 1], color=color, lw=1.5, label=cls)
    axes[0][0].legend(fontsize=7, loc="lower left")
    for ax, col in zip(axes[0][1:], columns):
        tag = "-".join(col)
        m = next((m for m in ours if any(r["method"] == m and r["column"] == tag for r in records)), None)
        world(ax, f"{col[0]}→{col[1]}" + (f"\n{LABELS.get(m, m)}" if m else ""))
        runs = sorted([r for r in records if r["method"] == m and r["column"] == tag and "trajectories" in r],
                      key=lambda r: r["seed"])
        if not runs:
            continue
        _source_relaxed_final(ax, runs)
    axes[0][1].legend(fontsize=6, loc="lower left") if len(columns) else None
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def lander_trajectories(records: list[dict], columns: list, path: Path, methods: list[str]) -> Path:
    """Lunar Lander, one panel per pair in the barrier's screen coordinates (x_n, y_s): the obstacle, the walls and
    the pad; the source, relaxed and final trajectories of the first Ours variant present (first seed), other
    seeds' finals thin."""
    def scene(ax):
        ax.add_patch(patches.Rectangle((-0.05, 1 / 6), 0.1, 1 / 6, color="0.3"))
        for x0 in (-1.2, 0.9):
            ax.add_patch(patches.Rectangle((x0, -0.6), 0.3, 1.7, color="0.8"))
        ax.plot([-0.2, 0.2], [-0.5, -0.5], color="tab:green", lw=3)  # the pad (y_s of the ground)
        ax.set(xlim=(-1.0, 1.0), ylim=(-0.6, 1.05), xlabel="x_n", ylabel="y_s")

    return _pair_panels(records, columns, path, methods, scene, (3.6, 3.6), "upper right")


def fetch_trajectories(records: list[dict], columns: list, path: Path, methods: list[str]) -> Path:
    """Fetch Reach, one top-down panel (x, y) per pair: the wall's cross-section, the two boxes and the line
    between the classes; the gripper paths of the source, relaxed and final policies of the first Ours variant
    present (first seed), other seeds' finals thin."""
    from envs import fetch

    def scene(ax):
        ax.add_patch(patches.Circle((fetch.WALL_X, fetch.WALL_Y), fetch.WALL_RADIUS, color="0.3"))
        for (x0, y0, x1, y1), name in zip(fetch.BOXES, ("R box", "L box")):
            ax.add_patch(patches.Rectangle((x0, y0), x1 - x0, y1 - y0, fc="0.85", ec="0.5"))
            ax.text(x0 + 0.02, (y0 + y1) / 2, name, fontsize=7, va="center")
        ax.axhline(fetch.WALL_Y, color="0.6", lw=0.5, ls=":")
        ax.set(xlim=(1.0, 1.75), ylim=(0.0, 1.5), aspect="equal", xlabel="x (m)", ylabel="y (m; L = +y)")

    return _pair_panels(records, columns, path, methods, scene, (3.8, 3.8), "upper left")


def feeding_trajectories(records: list[dict], columns: list, path: Path, methods: list[str]) -> Path:
    """Assistive Feeding, one panel per pair: the spoon's roll φ against its distance d to the mouth, with the
    barrier band ``|φ − φ₀| < 0.1·(0.4 − d)/0.4`` shaded; the source, relaxed and final policies of the first Ours
    variant present (first seed), other seeds' finals thin. Time runs right to left (d shrinks)."""
    from envs import feeding

    d = np.linspace(0.0, feeding.BAND_RANGE, 50)
    half = 0.1 * (feeding.BAND_RANGE - d) / feeding.BAND_RANGE

    def scene(ax):
        ax.fill_between(d, feeding.PHI0 - half, feeding.PHI0 + half, color="0.3", alpha=0.6, lw=0, label="barrier")
        ax.axhline(feeding.PHI0, color="0.6", lw=0.5, ls=":")
        ax.set(xlim=(0.65, 0.0), ylim=(feeding.PHI0 - 0.8, feeding.PHI0 + 0.8),
               xlabel="distance to the mouth d (m)", ylabel="spoon roll φ (rad; Up above φ₀)")

    return _pair_panels(records, columns, path, methods, scene, (4.2, 3.6), "upper left")


def _pair_panels(records: list[dict], columns: list, path: Path, methods: list[str], scene, size: tuple,
                 legend: str) -> Path:
    """One panel per (source, target) pair: ``scene(ax)`` draws the env, then the first Ours variant's runs."""
    from experiments.report.scoring import is_ours

    ours = [m for m in methods if is_ours(m)] or list(methods)
    n = max(1, len(columns))
    fig, axes = plt.subplots(1, n, figsize=(size[0] * n, size[1]), squeeze=False)
    for ax, col in zip(axes[0], columns):
        tag = "-".join(col)
        scene(ax)
        m = next((m for m in ours if any(r["method"] == m and r["column"] == tag for r in records)), None)
        ax.set_title(f"{col[0]}→{col[1]}" + (f"  {LABELS.get(m, m)}" if m else ""), fontsize=9)
        runs = sorted([r for r in records if r["method"] == m and r["column"] == tag and "trajectories" in r],
                      key=lambda r: r["seed"])
        if runs:
            _source_relaxed_final(ax, runs)
        ax.legend(fontsize=6, loc=legend)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _source_relaxed_final(ax, runs: list[dict]) -> None:
    """The first run's source, relaxed and final trajectories, and the other runs' finals thin."""
    for name, (label, color, ls) in TRAJ_STYLE.items():
        if name.startswith("stage_") and name != "stage_0_end":
            continue
        xy = np.asarray(runs[0]["trajectories"].get(name, []))
        if xy.size and (name != "stage_0_end" or runs[0].get("final_stage", 0) > 0):
            ax.plot(xy[:, 0], xy[:, 1], color=color, ls=ls, lw=1.4, label=label)
    for r in runs[1:]:
        xy = np.asarray(r["trajectories"]["final"])
        if xy.size:
            ax.plot(xy[:, 0], xy[:, 1], color="tab:red", lw=0.4, alpha=0.5)


def stage_timelines(records: list[dict], methods: list[str], columns: list, path: Path, column_title=str,
                    ylim=None) -> Path | None:
    """One panel per Ours variant × column: for every run, its curriculum stage (top, step plot) and its stage
    return (bottom) against env steps, so where runs stall, plateau or collapse can be seen."""
    from experiments.report.scoring import is_ours

    ours = [m for m in methods if is_ours(m) and any(r["method"] == m for r in records)]
    cols = [c for c in columns if any(r["column"] == c and is_ours(r["method"]) for r in records)]
    if not ours or not cols:
        return None
    fig, axes = plt.subplots(2 * len(ours), len(cols), figsize=(4.2 * len(cols), 4.4 * len(ours)), squeeze=False,
                             sharex="col", gridspec_kw={"height_ratios": [1, 1.4] * len(ours)})
    cmap = plt.get_cmap("tab10")
    for i, m in enumerate(ours):
        for j, c in enumerate(cols):
            ax_s, ax_r = axes[2 * i, j], axes[2 * i + 1, j]
            runs = [r for r in records if r["method"] == m and r["column"] == c]
            for k, r in enumerate(runs):
                h = r["history"]
                x = np.asarray(h["steps"]) / 1000
                ax_s.step(x, np.asarray(h["stage"]) + 0.04 * k, where="post", color=cmap(k % 10), lw=1)
                ret = np.asarray([np.nan if v is None else v for v in h["stage_return"]], float)
                ax_r.plot(x, ret, color=cmap(k % 10), lw=0.6, alpha=0.8)
                ends = [t for t, e in enumerate(h.get("end_reason", [])) if e]
                ax_r.plot(x[ends], ret[ends], "o", ms=2.5, color=cmap(k % 10))
                if r.get("solved_at") is not None:
                    ax_s.axvline(r["solved_at"] / 1000, color=cmap(k % 10), ls=":", lw=0.8)
            n_st = max(len(r.get("stage_thresholds") or [1]) for r in runs)
            ax_s.set_ylim(-0.5, n_st - 0.5 + 0.04 * len(runs))
            ax_s.set_title(f"{LABELS.get(m, m)} — {column_title(c)}", fontsize=9)
            ax_s.set_ylabel("stage")
            ax_r.set_ylabel("stage return")
            if ylim:
                ax_r.set_ylim(*ylim)
            ax_r.set_xlabel("env steps ×1000 (dotted: solved)")
    fig.suptitle("Ours: curriculum stage and stage return per run (dots: a stage ended)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def table_figures(tdef, records: list[dict], methods: list[str], columns: list, out: Path) -> list[str]:
    """The sweep's PNGs for a table: learning curves, Ours' stage timelines, and the table's trajectory figure
    (``tdef.trajectory_figure``). Axis ranges and layout come from the table definition."""
    thr = {}
    for r in records:
        thr.setdefault(r["column"], r["threshold"])
    tags = [tdef.tag(c) for c in columns]
    label = {tdef.tag(c): tdef.column_label(c) for c in columns}
    figs = [learning_curves(records, methods, tags, thr, out / "learning_curves.png", ylim=tdef.curve_ylim,
                            column_of=lambda r: r["column"], title=lambda c: label[c], per_row=tdef.curves_per_row),
            stage_timelines(records, methods, tags, out / "stages.png", column_title=lambda c: label[c],
                            ylim=tdef.stage_ylim),
            tdef.trajectory_figure(records, methods, columns, out / "trajectories.png")]
    return [str(f) for f in figs if f is not None]
