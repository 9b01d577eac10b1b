"""Probe (issue 28): on Navigation 2, grow the barrier whose class must change from its *source-side* edge.

    python experiments/probes/nav2_side_growth.py [--seeds 10] [--cells 4] [--cache-dir results/cache]

Table 2's barrier schedules (forward, backward) widen each barrier symmetrically about x = 25, so a relaxed
trajectory that crosses a barrier's row inside its footprint is pushed out at the nearer edge. This probe splits
each barrier into ``--cells`` cells and, after the relaxed stage, switches the unchanged barrier on whole and the
changing barrier's cells on one by one from the source side (an LL source crossing the upper barrier on the left
and an LR target: its cells from left to right), so what the growing barrier pushes, it pushes toward the target.

Beside it, in the same program and from the same sources, keys, stage rule and hyperparameters (those the sweep
builds for ``ours-backward``, taken from ``experiments.pipeline.plan.plan_grid``): the backward width schedule on the
same cell-split env. Prints successes and steps per pair and writes JSON next to this file. Sources come from the
sweep's cache (trained there when missing, as the sweep trains them).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "results"
sys.path.insert(0, str(RESULTS.parents[1]))

from experiments.pipeline.hostdevices import use_host_devices  # noqa: E402

PAIRS = (("LL", "LR"), ("LL", "RL"))


def side_masks(source: str, target: str, cells: int) -> list[list[bool]]:
    """Nested masks over ``2·cells`` cells (lower barrier first, each barrier's cells left to right): the barriers
    whose side stays are on from the first mask; each changing barrier's cells come on one per stage from its
    source-side edge (left when the source passes it on the left)."""
    masks = []
    for j in range(1, cells + 1):
        mask = []
        for b in range(2):
            if source[b] == target[b]:
                mask += [True] * cells
            else:
                on = list(range(j)) if source[b] == "L" else list(range(cells - j, cells))
                mask += [i in on for i in range(cells)]
        masks.append(mask)
    return masks


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--cells", type=int, default=4, help="cells per barrier (the changing one grows one per stage)")
    ap.add_argument("--cache-dir", default="results/cache", help="the sweep's cache of sources")
    ap.add_argument("--out", default=str(RESULTS / "nav2_side_growth.json"))
    a = ap.parse_args(argv)
    use_host_devices(None)

    import numpy as np

    import eieo_jax as ej
    import envs
    from eieo_jax import curriculum
    from experiments.pipeline import plan
    from experiments import sweep
    from experiments.pipeline.runner import Group, RunSpec, run_group

    t0 = time.perf_counter()
    args = sweep.parse_args(["nav2", "--pairs", *[f"{s}-{t}" for s, t in PAIRS], "--source-pick", "return",
                             "--seeds", str(a.seeds),
                             "--methods", "ours-backward", "--cache-dir", a.cache_dir, "--out", "/tmp/side-probe"])
    tdef = sweep.table_def("nav2")
    s = plan.resolve(args, tdef)
    prep = plan.prepare(s, tdef, log=lambda m: print(m, flush=True), crash=None)
    grid = plan.plan_grid(s, tdef, prep)
    (_, (base_trainer, base_specs)), = grid.groups.items()
    env = envs.Navigation2(cells_per_barrier=a.cells)
    trainer = ej.make_train(env, base_trainer.config)
    specs = []
    for spec in base_specs:
        col = tuple(spec.meta["column"].split("-"))
        target = env.make_params(homotopy=col[1])
        thr, caps = spec.meta["stage_thresholds"], spec.meta["stage_caps"]
        masks = side_masks(col[0], col[1], a.cells)
        side_thr = [thr[0]] + [thr[-1]] * len(masks)
        schedules = {
            "backward": plan._curriculum(tdef.plan(col, "backward", s.budget), target, thr).with_caps(caps),
            "side": curriculum.barrier_set(target, masks, side_thr).with_caps([caps[0]] * (len(masks) + 1)),
        }
        for name, cur in schedules.items():
            run = ej.make_run(trainer, spec.key, "ours-backward", target, spec.meta["threshold"],
                              source_params=spec.run.init_params, curriculum=cur,
                              target_class=spec.meta["target_class"], source_class=tdef.class_codes(col)[1],
                              max_stages=int(cur.thresholds.shape[0]), rule=spec.run.rule, base_hp=tdef.hp)
            meta = {**spec.meta, "schedule": name}
            specs.append(RunSpec(f"{spec.run_id}/{name}", meta, spec.key, run))
    result = run_group(Group("side-probe", trainer, specs), chunk_updates=100,
                       log=lambda m: print(m, flush=True), record_trajectories=False)
    rows = []
    for (col, name) in [(c, n) for c in PAIRS for n in ("backward", "side")]:
        recs = [r for r in result.records if r["column"] == "-".join(col) and r["schedule"] == name]
        steps = [r["solved_at"] if r["solved_at"] is not None else r["budget"] for r in recs]
        ends = [r["stage_end_steps"][0] for r in recs]
        last_cls = [r["history"]["target_class"][-1] for r in recs]
        rows.append({"pair": "-".join(col), "schedule": name, "runs": len(recs),
                     "solved": sum(r["solved_at"] is not None for r in recs),
                     "mean_k": float(np.mean(steps)) / 1e3, "std_k": float(np.std(steps, ddof=1)) / 1e3,
                     "relaxed_end_k": [e / 1e3 if e and e > 0 else None for e in ends],
                     "final_stage": [r["final_stage"] for r in recs], "last_target_class": last_cls,
                     "per_source": {str(i): [sum(r["solved_at"] is not None for r in recs
                                                 if r["source_index"] == i),
                                             sum(r["source_index"] == i for r in recs)] for i in range(3)}})
    print("| pair | schedule | solved | steps ×1000 (failures at the budget) | per source (solved/runs) |")
    print("|---|---|---|---|---|")
    for r in rows:
        per = ", ".join(f"{v[0]}/{v[1]}" for v in r["per_source"].values())
        print(f"| {r['pair']} | {r['schedule']} | {r['solved']}/{r['runs']} | {r['mean_k']:.1f} ± {r['std_k']:.1f} "
              f"| {per} |")
    wall = time.perf_counter() - t0
    Path(a.out).write_text(json.dumps({"argv": vars(a), "cells": a.cells, "rows": rows, "wall_time_s": wall},
                                      indent=1))
    print(f"wrote {a.out} ({wall / 60:.1f} min)")


if __name__ == "__main__":
    main()
