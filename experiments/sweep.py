"""Regenerate a paper table: ``python -m experiments.sweep <table> [options]``.

Tables: ``nav1`` (Table 1: Navigation 1, barrier sizes 1/3/5/7, Right → Left) and ``nav2`` (Table 2 and its
appendix: Navigation 2, the twelve ordered class pairs; ``--pairs LL-LR LL-RL LL-RR`` is Table 2 itself).

Pipeline (DESIGN §5): (1) source policies per source task (PPO from scratch on the source class, best
checkpoint, verified by the homotopy oracle, cached with orbax) and success thresholds (Table 1: the paper's
rule, calibrated from 3 from-scratch runs per task, cached; Table 2: the paper's 3000) — all of this phase in one
vmapped program per network architecture; (2) the grid columns × methods × seeds, grouped by compiled program
(the Ours variants; the other reference-MLP methods: Fine-tune, L²-SP, entropy, Random; BSS; PNN; deeper;
dropout; Ours with Algorithm 2 in two phases), each group one vmapped jit run in chunks with progress and a
checkpoint after every chunk; (3) one record per run appended to ``<out>/results.jsonl`` (a rerun skips
finished runs), the Markdown/LaTeX table beside the paper's numbers, and PNG plots.

Curricula (``--curriculum``): ``auto-reward`` and ``auto-barrier`` add the automatic Ours variants
(``experiments.tabledef``) to the methods.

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

TABLES = {"nav1": "Table 1 — Navigation 1, barrier sizes 1/3/5/7, Right → Left",
          "nav2": "Table 2 + appendix — Navigation 2, the 12 ordered class pairs (Table 2 = LL-LR LL-RL LL-RR)"}
CURRICULA = ("auto-reward", "auto-barrier")
DEFAULT_ARGS = ["nav1", "--sizes", "1", "7", "--seeds", "3", "--out", "results/default"]


def parse_args(argv):
    from eieo_jax.methods import METHODS

    epilog = "tables:\n" + "\n".join(f"  {k:10s} {v}" for k, v in TABLES.items())
    epilog += "\n\nmethods:\n" + "\n".join(f"  {m.name:10s} {m.description}" for m in METHODS.values())
    ap = argparse.ArgumentParser(prog="python -m experiments.sweep", description=__doc__, epilog=epilog,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("table", choices=sorted(TABLES), help="which paper table to regenerate")
    ap.add_argument("--methods", nargs="+", default=None, help="methods to run (default: the table's)")
    ap.add_argument("--sizes", nargs="+", default=None, help="nav1: barrier sizes (default: 1 3 5 7)")
    ap.add_argument("--pairs", nargs="+", default=None,
                    help="nav2: SOURCE-TARGET class pairs, e.g. LL-LR (default: all twelve; 'table2' = the LL row)")
    ap.add_argument("--curriculum", nargs="+", choices=CURRICULA, default=[],
                    help="add the automatic Ours curricula (methods ours-auto-reward / ours-auto-barrier)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per method and column (nav1 5, nav2 10; quick 2)")
    ap.add_argument("--budget", type=int, default=None, help="env steps per run (nav1 256000, nav2 300000)")
    ap.add_argument("--source-budget", type=int, default=None,
                    help="env steps per source candidate (nav1: the budget; nav2: 4 × the budget)")
    ap.add_argument("--out", default=None, help="output directory (default results/<table>[-quick])")
    ap.add_argument("--cache-dir", default="results/cache", help="where sources and thresholds are cached")
    ap.add_argument("--paper-thresholds", action="store_true",
                    help="use the paper's thresholds instead of calibrating them (nav2 always does)")
    ap.add_argument("--return-only", action="store_true",
                    help="the reference's literal rule: success and stage convergence by return alone (default also "
                         "requires the target homotopy class, and stages to have left the source class)")
    ap.add_argument("--calibration-runs", type=int, default=None, help="from-scratch runs per threshold (3)")
    ap.add_argument("--source-candidates", type=int, default=None,
                    help="source seeds per source task, best kept (nav1 2, nav2 6)")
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
    tdef = table_def(args.table)
    bad = sorted(set(args.methods or []) - set(tdef.all_methods))
    if bad:
        ap.error(f"table {args.table} has no method(s) {bad}; it has {list(tdef.all_methods)}")
    given = args.sizes if args.table == "nav1" else args.pairs
    other = args.pairs if args.table == "nav1" else args.sizes
    if other:
        ap.error(f"{'--pairs' if args.table == 'nav1' else '--sizes'} does not apply to table {args.table}")
    try:
        args.columns = _columns(tdef, given)
    except ValueError as e:
        ap.error(str(e))
    for name, value in (("seeds", args.seeds), ("budget", args.budget), ("source_budget", args.source_budget),
                        ("calibration_runs", args.calibration_runs), ("source_candidates", args.source_candidates),
                        ("chunk", args.chunk), ("max_batch", args.max_batch)):
        if value is not None and value < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    return args


def table_def(name: str):
    from experiments import table1, table2

    return {"nav1": table1.TABLE, "nav2": table2.TABLE}[name]


def _columns(tdef, given) -> list:
    if not given:
        return list(tdef.columns)
    if tdef.name == "nav2" and given in (["all"], ["table2"]):
        from experiments import table2

        return list(table2.PAIRS if given == ["all"] else table2.TABLE2_PAIRS)
    cols = [tdef.parse_column(t) for t in given]
    return list(dict.fromkeys(cols))


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv) or DEFAULT_ARGS
    args = parse_args(argv)
    use_host_devices(args.devices)
    return run_table(args, table_def(args.table))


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


def _group_of(method, base, n_stages):
    """(group name, PPOConfig) of a method: one compiled program per architecture / loss set / env."""
    import eieo_jax as ej

    if method.name == "bss":
        return "bss", ej.PPOConfig(**{**base.__dict__, "with_bss": True})
    if method.network != ej.NetworkConfig():
        return method.name, ej.PPOConfig(**{**base.__dict__, "network": method.network})
    if method.curriculum:
        return "mlp-curriculum", ej.PPOConfig(**{**base.__dict__, "n_stages": n_stages})
    # without a curriculum the stage evaluation would repeat the target's: a one-row program evaluates once
    return "mlp", base


def run_table(args, tdef) -> dict:
    import jax
    import numpy as np

    import eieo_jax as ej
    from experiments import autobarrier, plots, sources, tables
    from experiments.runner import Group, RunSpec, run_group
    from experiments.store import ResultStore

    t_start = time.perf_counter()
    quick = args.quick
    columns = list(args.columns)
    methods = list(args.methods or tdef.methods)
    methods += [f"ours-{c}" for c in args.curriculum if f"ours-{c}" not in methods]
    seeds = args.seeds or (2 if quick else tdef.seeds)
    budget = args.budget or (512 if quick else tdef.budget)
    src_budget = args.source_budget or (budget if tdef.name == "nav1" or quick else 4 * budget)
    n_cal = args.calibration_runs or (1 if quick else 3)
    n_src = args.source_candidates or (1 if quick else (2 if tdef.name == "nav1" else 6))
    chunk = args.chunk or (2 if quick else 100)
    calibrate = tdef.calibrate and not args.paper_thresholds
    out = Path(args.out or f"results/{tdef.name}{'-quick' if quick else ''}")
    cache = Path(args.cache_dir)
    out.mkdir(parents=True, exist_ok=True)
    logfile = (out / "sweep.log").open("a")

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)
        logfile.write(msg + "\n")
        logfile.flush()

    env = tdef.make_env()
    base = ej.PPOConfig(total_steps=budget, with_bss=False)
    log(f"== sweep {tdef.name}: columns {[tdef.column_label(c) for c in columns]}, methods {methods}, {seeds} "
        f"seeds, budget {budget}, {jax.device_count()} device(s), out {out}")
    crash = {"left": args.crash_after_chunks}

    # ---------------- phase 1: sources and thresholds ----------------
    archs = {}
    for m in methods:
        method = ej.get_method(m)
        if method.from_source:
            net = method.network if method.network.kind == "mlp" else ej.NetworkConfig()
            archs[repr(net)] = net
    src_keys = list(dict.fromkeys(tdef.source_key(c) for c in columns))
    src_specs, source_of, missing = {}, {}, {}
    src_base = ej.PPOConfig(**{**base.__dict__, "total_steps": src_budget})
    for arch_key, net in archs.items():
        trainer = ej.make_train(env, ej.PPOConfig(**{**src_base.__dict__, "network": net}))
        tag = f"{'x'.join(map(str, net.hidden))}{'-drop' if net.dropout else ''}"
        for skey in src_keys:
            d = sources.digest(repr(env), repr(trainer.config), "source", skey, tdef.source_class_name(skey), n_src)
            like = trainer.network.init(jax.random.key(0), env.obs_size)
            found = sources.load_source(cache / "sources" / d, like)
            if found is not None:
                source_of[(arch_key, skey)] = found
                log(f"source {skey} ({net.hidden}): cached {d} ({found.meta['check']})")
                continue
            scratch = dataclasses.replace(ej.get_method("random"), network=net)
            for c in range(n_src):
                # the seed depends on the task and candidate only (the digest is for caching, not for seeding)
                key = _key(f"source/{tdef.name}/{_tag(skey)}/{tdef.source_class_name(skey)}/{tag}/c{c}")
                src_specs.setdefault(arch_key, []).append(RunSpec(
                    f"source/{d}/c{c}", {"kind": "source", "key": skey, "seed": c, "digest": d}, key,
                    ej.make_run(trainer, key, scratch, tdef.source_task(env, skey))))

    cal_trainer = ej.make_train(env, src_base)
    thr_tasks = tdef.threshold_tasks(columns, methods)
    thr_digest = sources.digest(repr(env), repr(cal_trainer.config), "thresholds", tdef.name, n_cal)
    thr_path = cache / "thresholds" / f"{thr_digest}.json"
    calibrated = (sources.load_thresholds(thr_path) or {}) if calibrate else {}
    cal_specs = []
    if calibrate:
        for name in thr_tasks:
            if name in calibrated:
                continue
            for c in range(n_cal):
                key = _key(f"calibration/{tdef.name}/{name}/c{c}")
                cal_specs.append(RunSpec(f"calibration/{thr_digest}/{name}/c{c}",
                                         {"kind": "calibration", "task": name, "seed": c}, key,
                                         ej.make_run(cal_trainer, key, "random", tdef.task_of(env, name))))
    mlp_key = repr(ej.NetworkConfig())
    for arch_key in list(archs) + ([] if mlp_key in archs else [mlp_key]):
        net = archs.get(arch_key, ej.NetworkConfig())
        specs = src_specs.get(arch_key, []) + (cal_specs if arch_key == mlp_key else [])
        if not specs:
            continue
        trainer = ej.make_train(env, ej.PPOConfig(**{**src_base.__dict__, "network": net}))
        tag = f"{'x'.join(map(str, net.hidden))}{'-drop' if net.dropout else ''}"
        result = run_group(Group(f"phase1-{tag}", trainer, specs), ckpt_dir=out / "checkpoints",
                           chunk_updates=chunk, log=log, crash_after_chunks=crash, record_trajectories=False)
        by_digest = {}
        for i, spec in enumerate(specs):
            if spec.meta["kind"] == "source":
                params = jax.tree.map(lambda x: x[i], result.final.best_params)
                skey = spec.meta["key"]
                check = sources.policy_check(trainer, params, tdef.source_task(env, skey), tdef.class_name)
                by_digest.setdefault(spec.meta["digest"], []).append(
                    {"seed": spec.meta["seed"], "key": skey, "params": params, "check": check,
                     "best_return": float(result.final.best_return[i])})
            else:
                calibrated.setdefault(spec.meta["task"], []).append(float(result.final.best_return[i]))
        for d, cands in by_digest.items():
            skey = cands[0]["key"]
            try:
                chosen = sources.pick_source(cands, tdef.source_class_name(skey), require_class=not quick)
            except RuntimeError as e:  # the other sources' columns go on; this one is reported, not run
                missing[(arch_key, skey)] = str(e)
                log(f"ERROR source {skey} ({net.hidden}): {e}; its columns are skipped for transfer methods")
                continue
            meta = {"key": _tag(skey), "seed": chosen["seed"], "best_return": chosen["best_return"],
                    "check": chosen["check"], "class_ok": chosen["class_ok"], "digest": d,
                    "candidates": [{k: c[k] for k in ("seed", "best_return", "check")} for c in cands]}
            sources.save_source(cache / "sources" / d, chosen["params"], meta)
            source_of[(arch_key, skey)] = sources.Source(chosen["params"], meta)
            log(f"source {skey} ({net.hidden}): seed {chosen['seed']}, {chosen['check']}"
                + ("" if chosen["class_ok"] else "  [NOT in the source class: quick mode only]"))
    if cal_specs:
        calibrated = {k: (float(np.mean(v)) if isinstance(v, list) else v) for k, v in calibrated.items()}
        sources.save_thresholds(thr_path, calibrated)
    threshold = {name: (calibrated[name] if calibrate else tdef.paper_threshold(name)) for name in thr_tasks}
    margin = tdef.margin
    log("thresholds" + (f" (success at −{margin:g})" if margin else "") + ": " + ", ".join(
        f"{k} {v:.2f}" + (f" (paper {tdef.paper_threshold(k):.2f})" if calibrate and _has_paper(tdef, k) else "")
        for k, v in threshold.items()))

    # ---------------- phase 2: the grid ----------------
    store = ResultStore(out / "results.jsonl")
    finished = store.finished()
    plans = {(c, m): tdef.plan(c, m, budget, 0) for c in columns for m in methods if ej.get_method(m).curriculum}
    n_stages = max([p.rows for (c, m), p in plans.items() if p.kind != "auto-barrier"] or [1])
    rule = "return" if args.return_only else "return+class"
    groups: dict[str, tuple] = {}
    auto_specs = []
    wanted = []
    for m in methods:
        method = ej.get_method(m)
        gname, cfg = _group_of(method, base, n_stages)
        if gname not in groups:
            groups[gname] = (ej.make_train(env, cfg), [])
        trainer, specs = groups[gname]
        for col in columns:
            target = tdef.target_task(env, col)
            success = threshold[tdef.success_task(col)] - margin
            src_arch = repr(method.network if method.network.kind == "mlp" else ej.NetworkConfig())
            if method.from_source and (src_arch, tdef.source_key(col)) in missing:
                continue
            src = source_of.get((src_arch, tdef.source_key(col))) if method.from_source else None
            plan = plans.get((col, m))
            tgt_code, src_code = (None, None) if args.return_only else tdef.class_codes(col)
            stage_thr = [threshold[n] - margin for n in plan.threshold_names] if plan else None
            setting = sources.digest(repr(cfg), repr(env), src.meta["digest"] if src else "-", stage_thr, rule,
                                     plan)
            for seed in range(seeds):
                rid = f"{tdef.name}/{_tag(col)}/{m}/s{seed}/{budget}/{setting}"
                wanted.append(rid)
                key = _key(f"{tdef.name}/{_tag(col)}/s{seed}")  # paired across methods
                meta = {"table": tdef.name, **tdef.describe_column(col), "column": _tag(col), "method": m,
                        "seed": seed, "threshold": success, "target_class": tgt_code, "success_rule": rule,
                        "stage_thresholds": stage_thr, "source": src.meta["digest"] if src else None,
                        "curriculum": dataclasses.asdict(plan) if plan else None}
                if plan and plan.kind == "auto-barrier":
                    auto_specs.append(autobarrier.Pending(rid, meta, key, col, plan, target, success, src,
                                                          tgt_code, src_code))
                    continue
                cur = _curriculum(plan, target, stage_thr) if plan else None
                run = ej.make_run(trainer, key, method, target, success,
                                  source_params=src.params if src else None, curriculum=cur,
                                  target_class=tgt_code, source_class=src_code,
                                  stage_budget=plan.stage_budget if plan else 0,
                                  max_stages=plan.rows if plan else None)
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
    if auto_specs and not all(p.run_id in finished for p in auto_specs):
        records = autobarrier.run(tdef, auto_specs, base, out, chunk, log, crash, args.max_batch)
        store.append([r for r in records if r["run_id"] not in finished])

    # ---------------- outputs ----------------
    wanted_set = set(wanted)
    records = [r for r in store.load() if r["run_id"] in wanted_set]
    table = tables.build(records, methods, [_tag(c) for c in columns], lambda r: r["column"],
                         lambda r: r["threshold"])
    label = {_tag(c): tdef.column_label(c) for c in columns}
    paper = {m: {_tag(c): v for c, v in cols.items()} for m, cols in tdef.paper.items()}
    letters = {(m, _tag(c)): v for (m, c), v in tdef.paper_letters.items()}
    fmt = dict(column_name=lambda c: label[c], paper=paper, paper_letters=letters)
    cols = [_tag(c) for c in columns]
    md = tables.markdown(table, methods, cols, title=tdef.title, **fmt)
    thr_line = ", ".join(f"{k}: {v:.2f}" + (f" (paper {tdef.paper_threshold(k):.2f})"
                                            if calibrate and _has_paper(tdef, k) else "")
                         for k, v in threshold.items())
    rule_text = ("return ≥ threshold" + (f" − {margin:g}" if margin else "") + " (the reference's rule)"
                 if args.return_only else "return ≥ threshold" + (f" − {margin:g}" if margin else "")
                 + " with the trajectory in the target homotopy class")
    md += (f"\n\nSuccess: {rule_text}. Thresholds ({'calibrated' if calibrate else 'paper'}): {thr_line}. "
           f"Budget {budget}; {seeds} seeds; failed or unconverged runs count as the budget.\n")
    for (arch, skey), why in missing.items():
        md += f"\nNo source for {skey} ({arch}): its transfer cells are empty. {why}\n"
    (out / "table.md").write_text(md)
    (out / "table.tex").write_text(tables.latex(table, methods, cols, caption=tdef.title, **fmt))
    print(md, flush=True)
    figures = []
    if not args.no_plots:
        figures += plots.table_figures(tdef, records, methods, columns, out)
    wall = time.perf_counter() - t_start
    summary = {"table": tdef.name, "columns": cols, "methods": methods, "seeds": seeds, "budget": budget,
               "thresholds": threshold, "wall_time_s": wall, "n_records": len(records), "figures": figures,
               "devices": jax.device_count(), "missing_sources": {str(k[1]): v for k, v in missing.items()},
               "argv": {k: v for k, v in vars(args).items() if k != "columns"}}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    log(f"== done in {wall:.0f}s: {out / 'table.md'}, {out / 'results.jsonl'}")
    return summary


def _tag(column) -> str:
    """A column as text for ids and records: ``7`` for a size, ``LL-LR`` for a pair."""
    return "-".join(column) if isinstance(column, tuple) else f"{column:g}" if isinstance(column, float) \
        else str(column)


def _has_paper(tdef, name) -> bool:
    try:
        tdef.paper_threshold(name)
        return True
    except ValueError:
        return False


def _curriculum(plan, target, stage_thr):
    from eieo_jax import curriculum

    if plan.kind == "scale":
        if plan.field == "barrier_size":
            return curriculum.barrier_scale(target, plan.values, stage_thr)
        return curriculum.barrier_widths(target, plan.values, stage_thr, field=plan.field)
    if plan.kind == "reward":
        return curriculum.reward_weight(target, plan.values, stage_thr)
    raise ValueError(f"no curriculum builder for plan kind {plan.kind!r}")

if __name__ == "__main__":
    main()
