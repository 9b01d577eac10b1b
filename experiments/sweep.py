"""Regenerate a paper table: ``python -m experiments.sweep <table> [options]``.

Tables: ``nav1`` (Table 1: Navigation 1, barrier sizes 1/3/5/7, Right → Left).

Pipeline (DESIGN §5): (1) source policies per barrier size (PPO from scratch on the source class, best
checkpoint, verified by the homotopy oracle, cached with orbax) and success thresholds (the paper's rule,
calibrated from 3 from-scratch runs per task, cached) — all of this phase in one vmapped program per network
architecture; (2) the grid sizes × methods × seeds, grouped by compiled program (reference MLP: Ours, Fine-tune,
L²-SP, entropy, Random; BSS; PNN; deeper; dropout), each group one vmapped jit run in chunks with progress and
a checkpoint after every chunk; (3) one record per run appended to ``<out>/results.jsonl`` (a rerun skips
finished runs), the Markdown/LaTeX table beside the paper's numbers, and PNG plots.

With no arguments it runs the README's default job: a reduced Table 1 (sizes 1 and 7, 3 seeds).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import zlib
from pathlib import Path

from experiments.hostdevices import use_host_devices

TABLES = {"nav1": "Table 1 — Navigation 1, barrier sizes 1/3/5/7, Right → Left"}
DEFAULT_ARGS = ["nav1", "--sizes", "1", "7", "--seeds", "3", "--out", "results/default"]


def parse_args(argv):
    from eieo_jax.methods import METHODS

    epilog = "tables:\n" + "\n".join(f"  {k:10s} {v}" for k, v in TABLES.items())
    epilog += "\n\nmethods:\n" + "\n".join(f"  {m.name:10s} {m.description}" for m in METHODS.values())
    ap = argparse.ArgumentParser(prog="python -m experiments.sweep", description=__doc__, epilog=epilog,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("table", choices=sorted(TABLES), help="which paper table to regenerate")
    ap.add_argument("--methods", nargs="+", default=None, help="methods to run (default: the table's)")
    ap.add_argument("--sizes", nargs="+", type=float, default=None, help="barrier sizes (default: 1 3 5 7)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per method and size (default 5; quick 2)")
    ap.add_argument("--budget", type=int, default=None, help="env steps per run (default 256000)")
    ap.add_argument("--out", default=None, help="output directory (default results/<table>[-quick])")
    ap.add_argument("--cache-dir", default="results/cache", help="where sources and thresholds are cached")
    ap.add_argument("--paper-thresholds", action="store_true",
                    help="use the paper's thresholds instead of calibrating them")
    ap.add_argument("--return-only", action="store_true",
                    help="the reference's literal rule: success and stage convergence by return alone (default also "
                         "requires the target homotopy class, and stages to have left the source class)")
    ap.add_argument("--calibration-runs", type=int, default=None, help="from-scratch runs per threshold (3)")
    ap.add_argument("--source-candidates", type=int, default=None, help="source seeds per size, best kept (2)")
    ap.add_argument("--quick", action="store_true", help="tiny budget for smoke tests (not a result)")
    ap.add_argument("--chunk", type=int, default=None, help="updates per chunk between progress reports (100)")
    ap.add_argument("--devices", type=int, default=None, help="CPU host devices (default: one per core)")
    ap.add_argument("--max-batch", type=int, default=64,
                    help="runs per vmapped batch (larger groups run as several batches of one compiled program)")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--crash-after-chunks", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    unknown = sorted(set(args.methods or []) - set(METHODS))
    if unknown:
        ap.error(f"unknown method(s) {unknown}; known: {sorted(METHODS)}")
    return args


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv) or DEFAULT_ARGS
    args = parse_args(argv)
    use_host_devices(args.devices)
    return run_nav1(args)


def split_batches(specs: list, max_batch: int, n_dev: int) -> tuple[list[list], int]:
    """Split into the fewest batches of at most ``max_batch`` runs, all padded to one size (a multiple of
    ``n_dev``) so they share one compiled program. Returns (batches, padded size)."""
    n = len(specs)
    if n == 0:
        return [], 0
    k = -(-n // max(1, max_batch))
    size = -(-(-(-n // k)) // n_dev) * n_dev
    return [specs[i:i + size] for i in range(0, n, size)], size


def _key(text: str):
    import jax

    return jax.random.key(zlib.crc32(text.encode()))


def run_nav1(args) -> dict:
    import jax
    import numpy as np

    import eieo_jax as ej
    import envs
    from eieo_jax import curriculum
    from experiments import plots, sources, table1, tables
    from experiments.runner import Group, RunSpec, run_group
    from experiments.store import ResultStore

    CLASS_CODES = {"left": envs.LEFT, "right": envs.RIGHT}

    t_start = time.perf_counter()
    quick = args.quick
    sizes = [float(s) for s in (args.sizes or table1.SIZES)]
    sizes = [int(s) if s == int(s) else s for s in sizes]
    methods = list(args.methods or table1.METHODS)
    seeds = args.seeds or (2 if quick else table1.SEEDS)
    budget = args.budget or (512 if quick else table1.BUDGET)
    n_cal = args.calibration_runs or (1 if quick else 3)
    n_src = args.source_candidates or (1 if quick else 2)
    chunk = args.chunk or (2 if quick else 100)
    out = Path(args.out or f"results/{table1.NAME}{'-quick' if quick else ''}")
    cache = Path(args.cache_dir)
    out.mkdir(parents=True, exist_ok=True)
    logfile = (out / "sweep.log").open("a")

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)
        logfile.write(msg + "\n")
        logfile.flush()

    schedules = {s: table1.schedule(s) for s in sizes}  # never mutate the table's module-level defaults
    env = table1.make_env()
    base = ej.PPOConfig(total_steps=budget, with_bss=False)
    log(f"== sweep {table1.NAME}: sizes {sizes}, methods {methods}, {seeds} seeds, budget {budget}, "
        f"{jax.device_count()} device(s), out {out}")
    crash = {"left": args.crash_after_chunks}

    def go(group):
        result = run_group(group, ckpt_dir=out / "checkpoints", chunk_updates=chunk, log=log,
                           crash_after_chunks=crash)
        return result

    # ---------------- phase 1: sources and thresholds ----------------
    archs = {}
    for m in methods:
        method = ej.get_method(m)
        if method.from_source:
            net = method.network if method.network.kind == "mlp" else ej.NetworkConfig()
            archs[repr(net)] = net
    src_specs = {}
    source_of = {}
    for arch_key, net in archs.items():
        cfg = ej.PPOConfig(**{**base.__dict__, "network": net})
        trainer = ej.make_train(env, cfg)
        for size in sizes:
            d = sources.digest(repr(env), repr(cfg), "source", size, table1.SOURCE_CLASS, n_src)
            like = trainer.network.init(jax.random.key(0), env.obs_size)
            found = sources.load_source(cache / "sources" / d, like)
            if found is not None:
                source_of[(arch_key, size)] = found
                log(f"source size {size} ({net.hidden}): cached {d} ({found.meta['check']})")
                continue
            target = table1.task(env, size, table1.SOURCE_CLASS)
            for c in range(n_src):
                rid = f"source/{d}/c{c}"
                scratch = dataclasses.replace(ej.get_method("random"), network=net)
                # the seed depends on the task and candidate only (the digest is for caching, not for seeding)
                key = _key(f"source/{table1.NAME}/b{size}/{table1.SOURCE_CLASS}/{'x'.join(map(str, net.hidden))}"
                           f"{'-drop' if net.dropout else ''}/c{c}")
                src_specs.setdefault(arch_key, []).append(RunSpec(
                    rid, {"kind": "source", "size": size, "seed": c, "digest": d}, key,
                    ej.make_run(trainer, key, scratch, target)))

    cal_cfg = ej.PPOConfig(**{**base.__dict__})
    cal_trainer = ej.make_train(env, cal_cfg)
    thr_tasks = table1.threshold_tasks(sizes)
    thr_digest = sources.digest(repr(env), repr(cal_cfg), "thresholds", table1.TARGET_CLASS, n_cal)
    thr_path = cache / "thresholds" / f"{thr_digest}.json"
    calibrated = (sources.load_thresholds(thr_path) or {}) if not args.paper_thresholds else {}
    cal_specs = []
    if not args.paper_thresholds:
        for name in thr_tasks:
            if name in calibrated:
                continue
            for c in range(n_cal):
                rid = f"calibration/{thr_digest}/{name}/c{c}"
                key = _key(f"calibration/{table1.NAME}/{name}/{table1.TARGET_CLASS}/c{c}")
                cal_specs.append(RunSpec(rid, {"kind": "calibration", "task": name, "seed": c}, key,
                                         ej.make_run(cal_trainer, key, "random",
                                                     table1.task_of(env, name, table1.TARGET_CLASS))))
    mlp_key = repr(ej.NetworkConfig())
    for arch_key, net in archs.items():
        specs = src_specs.get(arch_key, []) + (cal_specs if arch_key == mlp_key else [])
        if not specs:
            continue
        trainer = ej.make_train(env, ej.PPOConfig(**{**base.__dict__, "network": net}))
        result = go(Group(f"phase1-{'x'.join(map(str, net.hidden))}{'-drop' if net.dropout else ''}",
                          trainer, specs))
        by_digest = {}
        for i, spec in enumerate(specs):
            if spec.meta["kind"] == "source":
                params = jax.tree.map(lambda x: x[i], result.final.best_params)
                check = sources.policy_check(trainer, params, table1.task(env, spec.meta["size"],
                                                                         table1.SOURCE_CLASS))
                by_digest.setdefault(spec.meta["digest"], []).append(
                    {"seed": spec.meta["seed"], "size": spec.meta["size"], "params": params, "check": check,
                     "best_return": float(result.final.best_return[i])})
            else:
                calibrated.setdefault(spec.meta["task"], []).append(float(result.final.best_return[i]))
        for d, cands in by_digest.items():
            chosen = sources.pick_source(cands, table1.SOURCE_CLASS, require_class=not quick)
            meta = {"size": chosen["size"], "seed": chosen["seed"], "best_return": chosen["best_return"],
                    "check": chosen["check"], "class_ok": chosen["class_ok"], "digest": d,
                    "candidates": [{k: c[k] for k in ("seed", "best_return", "check")} for c in cands]}
            sources.save_source(cache / "sources" / d, chosen["params"], meta)
            source_of[(arch_key, chosen["size"])] = sources.Source(chosen["params"], meta)
            log(f"source size {chosen['size']} ({net.hidden}): seed {chosen['seed']}, {chosen['check']}"
                + ("" if chosen["class_ok"] else "  [NOT in the source class: quick mode only]"))
    if cal_specs:
        calibrated = {k: (float(np.mean(v)) if isinstance(v, list) else v) for k, v in calibrated.items()}
        sources.save_thresholds(thr_path, calibrated)
    threshold = {name: (table1.paper_threshold(name) if args.paper_thresholds else calibrated[name])
                 for name in thr_tasks}
    margin = table1.THRESHOLD_MARGIN
    log("thresholds (success at −2): " + ", ".join(
        f"{k} {v:.2f}" + (f" (paper {table1.paper_threshold(k):.2f})" if k != "relaxed" and
                          float(k.removeprefix('size')) in table1.PAPER_THRESHOLDS else "")
        for k, v in threshold.items()))

    # ---------------- phase 2: the grid ----------------
    store = ResultStore(out / "results.jsonl")
    finished = store.finished()
    n_stages = max(len(schedules[s]) + 1 for s in sizes) if "ours" in methods else 1
    groups: dict[str, tuple] = {}
    wanted = []
    for m in methods:
        method = ej.get_method(m)
        if m == "bss":
            gname, cfg = "bss", ej.PPOConfig(**{**base.__dict__, "with_bss": True})
        elif method.network != ej.NetworkConfig():
            gname, cfg = m, ej.PPOConfig(**{**base.__dict__, "network": method.network})
        else:
            gname, cfg = "mlp", ej.PPOConfig(**{**base.__dict__, "n_stages": n_stages})
        if gname not in groups:
            groups[gname] = (ej.make_train(env, cfg), [])
        trainer, specs = groups[gname]
        for size in sizes:
            target = table1.task(env, size, table1.TARGET_CLASS)
            success = threshold[f"size{float(size):g}"] - margin
            src_arch = repr(method.network if method.network.kind == "mlp" else ej.NetworkConfig())
            src = source_of.get((src_arch, size)) if method.from_source else None
            cur, stage_thr = None, None
            if method.curriculum:
                sched = schedules[size]
                stage_thr = [threshold["relaxed"] - margin] + [threshold[f"size{s:g}"] - margin for s in sched]
                cur = curriculum.barrier_scale(target, sched, stage_thr)
            rule = "return" if args.return_only else "return+class"
            tgt_code, src_code = (None, None) if args.return_only else (CLASS_CODES[table1.TARGET_CLASS],
                                                                         CLASS_CODES[table1.SOURCE_CLASS])
            setting = sources.digest(repr(cfg), repr(env), src.meta["digest"] if src else "-", stage_thr, rule)
            for seed in range(seeds):
                rid = f"{table1.NAME}/b{size}/{m}/s{seed}/{budget}/{setting}"
                wanted.append(rid)
                key = _key(f"{table1.NAME}/b{size}/s{seed}")  # paired across methods
                run = ej.make_run(trainer, key, method, target, success,
                                  source_params=src.params if src else None, curriculum=cur,
                                  target_class=tgt_code, source_class=src_code)
                meta = {"table": table1.NAME, "size": size, "method": m, "seed": seed, "threshold": success,
                        "target_class": tgt_code, "success_rule": rule, "stage_thresholds": stage_thr,
                        "source": src.meta["digest"] if src else None}
                specs.append(RunSpec(rid, meta, key, run))
    skipped = len(set(wanted) & finished)
    if skipped:
        log(f"resuming: {skipped} of {len(wanted)} runs already recorded in {store.path}")
    n_dev = jax.device_count()
    for gname, (trainer, specs) in groups.items():
        # Fixed batches over the *whole* group (finished runs included) keep every batch's composition, and so its
        # results, the same across reruns; batches of at most --max-batch runs run faster than one huge batch.
        batches, size = split_batches(specs, args.max_batch, n_dev)
        for i, batch in enumerate(batches):
            if all(s.run_id in finished for s in batch):
                continue
            name = gname if len(batches) == 1 else f"{gname}-{i + 1}of{len(batches)}"
            records = run_group(Group(name, trainer, batch), ckpt_dir=out / "checkpoints", chunk_updates=chunk,
                                log=log, crash_after_chunks=crash, pad_to=size).records
            store.append([r for r in records if r["run_id"] not in finished])

    # ---------------- outputs ----------------
    wanted_set = set(wanted)
    records = [r for r in store.load() if r["run_id"] in wanted_set]
    table = tables.build(records, methods, sizes, lambda r: r["size"], lambda r: r["threshold"])
    fmt = dict(column_name=lambda s: f"size {s}", paper=table1.PAPER, paper_letters=table1.PAPER_LETTERS)
    md = tables.markdown(table, methods, sizes, title=table1.TITLE, **fmt)
    thr_line = ", ".join(
        f"size {s}: {threshold[f'size{float(s):g}']:.2f}"
        + (f" (paper {table1.PAPER_THRESHOLDS[int(s)]:.2f})" if s in table1.PAPER_THRESHOLDS else "")
        for s in sizes)
    rule_text = ("return ≥ threshold − 2 (the reference's rule)" if args.return_only else
                 f"return ≥ threshold − 2 with the trajectory in the {table1.TARGET_CLASS} class")
    md += (f"\n\nSuccess: {rule_text}. Thresholds ({'paper' if args.paper_thresholds else 'calibrated'}): "
           f"{thr_line}. Budget {budget}; {seeds} seeds; failed or unconverged runs count as the budget.\n")
    (out / "table.md").write_text(md)
    (out / "table.tex").write_text(tables.latex(table, methods, sizes, caption=table1.TITLE, **fmt))
    print(md, flush=True)
    figures = []
    if not args.no_plots:
        thr_plot = {s: threshold[f"size{float(s):g}"] - margin for s in sizes}
        figures.append(str(plots.learning_curves(records, methods, sizes, thr_plot, out / "learning_curves.png")))
        if "ours" in methods:
            figures.append(str(plots.trajectories(records, sizes, schedules, out / "trajectories.png")))
    wall = time.perf_counter() - t_start
    summary = {"table": table1.NAME, "sizes": sizes, "methods": methods, "seeds": seeds, "budget": budget,
               "thresholds": threshold, "wall_time_s": wall, "n_records": len(records), "figures": figures,
               "devices": jax.device_count(), "argv": vars(args)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    log(f"== done in {wall:.0f}s: {out / 'table.md'}, {out / 'results.jsonl'}")
    return summary


if __name__ == "__main__":
    main()
