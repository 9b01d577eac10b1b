"""The sweep's pipeline: phase 1 (sources and thresholds), the grid plan, its execution in programs and pools, the
report. :mod:`experiments.sweep` parses the command line, sets the host devices, then imports this module (JAX
starts here, once) and calls :func:`run_table` with the resolved :class:`Settings`.

    prepare (sources, thresholds) -> plan_grid (runs grouped by compiled program) -> run_grid -> report
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jax
import numpy as np

import eieo_jax as ej
from eieo_jax import curriculum
from eieo_jax.curriculum import RELAX_GATES, StageRule
from experiments import autobarrier, runkey, runkey_v1, sources, tables
from experiments.pool import compile_pool_programs, pool_size, run_pool
from experiments.runkey import migrate_records
from experiments.runner import Group, RunSpec, run_group, split_batches
from experiments.sources import CacheDamaged
from experiments.store import Locked, OutLock, ResultStore
from experiments.tabledef import TableDef, schedule_kind


_STOP = {"requested": False}


def request_stop(signum=None, frame=None) -> None:
    """SIGTERM's handler (:func:`experiments.sweep.main` installs it): ask the sweep to stop at its next log line
    (after every chunk), which raises ``KeyboardInterrupt`` there. It does not raise itself: Python runs a handler
    at the main thread's next bytecode, which can be a callback from native code (an XLA compile), and an exception
    raised there is swallowed with an "Exception ignored" traceback while the sweep runs on (seen in CI)."""
    _STOP["requested"] = True


def _key(text: str):

    return jax.random.key(zlib.crc32(text.encode()))


def _group_of(method, base, n_stages, budget=None, merge=False):
    """(group name, PPOConfig) of a method: one compiled program per architecture / loss set / env / budget
    (``merge``: every reference-MLP method in one program, ``TableDef.merge_groups``)."""

    if budget is not None and budget != base.total_steps:
        name, cfg = _group_of(method, base, n_stages, merge=merge)
        return f"{name}-{budget // 1000}k", ej.PPOConfig(**{**cfg.__dict__, "total_steps": budget})
    if merge and method.network == ej.NetworkConfig():
        # one program for every reference-MLP method (BSS term and K curriculum rows compiled in): on the lander
        # an update costs about the same for 12 or 60 vmapped runs, so fewer, larger programs are faster
        return "mlp-all", ej.PPOConfig(**{**base.__dict__, "with_bss": True, "n_stages": n_stages})
    if method.hp.get("bss_eta", 0.0):  # only a program that needs the BSS eigendecompositions pays for them
        return "bss", ej.PPOConfig(**{**base.__dict__, "with_bss": True})
    if method.network != ej.NetworkConfig():
        return method.name, ej.PPOConfig(**{**base.__dict__, "network": method.network})
    if method.curriculum:
        return "mlp-curriculum", ej.PPOConfig(**{**base.__dict__, "n_stages": n_stages})
    # without a curriculum the stage evaluation would repeat the target's: a one-row program evaluates once
    return "mlp", base


@dataclasses.dataclass
class Settings:
    """The sweep's resolved options (CLI values with the table's and quick mode's defaults filled in)."""

    columns: list
    methods: list
    seeds: int
    budget: int
    src_budget: int
    n_cal: int
    n_src: int
    chunk: int
    calibrate: bool
    out: Path
    cache: Path
    protocol: str
    return_only: bool
    rule: dict
    stage_cap: float
    max_batch: int
    stop_at_success: bool
    quick: bool
    plots: bool
    ckpt_every: float = 0.0
    compile_ahead: bool = False
    policy: str = "capg"
    init_std: str = "box"
    #: PPOConfig fields set from the command line over the table's ``ppo_options`` (--lr-decay, --reward-norm)
    learner: dict = dataclasses.field(default_factory=dict)
    n_sources: int = 1
    source_rounds: int = 3
    source_pick: str = "return"
    relax_gate: str = "class+return"


def _compile_ahead(option: str) -> bool:
    if option != "auto":
        return option == "on"


    return jax.default_backend() != "cpu" or (os.cpu_count() or 1) > 4


def resolve(args, tdef) -> Settings:
    quick = args.quick
    budget = args.budget or (tdef.quick_budget if quick else tdef.budget)
    methods = list(args.methods or tdef.methods)
    methods += [f"ours-{c}" for c in args.curriculum if f"ours-{c}" not in methods]
    if len(set(methods)) < len(methods):
        dupes = sorted({m for m in methods if methods.count(m) > 1})
        print(f"note: method(s) {dupes} given more than once; each runs once", file=sys.stderr)
        methods = list(dict.fromkeys(methods))
    rule = {**tdef.stage_rule,
            **{k: v for k, v in (("plateau_window", args.plateau_window), ("plateau_delta", args.plateau_delta),
                                 ("relax_streak", args.relax_streak),
                                 ("rollback_window", args.rollback_window), ("rollback_drop", args.rollback_drop))
               if v is not None}}
    if args.relax_left:
        rule["relax_gate"] = "left"
    if args.relax_by_return or args.return_only:
        rule["relax_gate"] = "none"
    if args.watch_target:
        rule["plateau_watch"] = "stage+target"
    return Settings(
        columns=list(args.columns), methods=methods, seeds=args.seeds or (2 if quick else tdef.seeds),
        budget=budget,
        src_budget=args.source_budget or (budget if tdef.source_budget_factor == 1 or quick
                                          else tdef.source_budget_factor * budget),
        n_cal=args.calibration_runs or (1 if quick else 3),
        n_src=args.source_candidates or (1 if quick else tdef.source_candidates),
        chunk=args.chunk or (2 if quick else 100), calibrate=tdef.calibrate and not args.paper_thresholds,
        out=Path(args.out or f"results/{tdef.name}{'-' + args.protocol if args.protocol != 'online' else ''}"
                 f"{'-quick' if quick else ''}"),
        cache=Path(args.cache_dir), protocol=args.protocol, return_only=args.return_only, rule=rule,
        stage_cap=args.stage_cap, max_batch=args.max_batch, stop_at_success=args.stop_at_success, quick=quick,
        plots=not args.no_plots,
        # the crash hook (tests) counts chunks after a checkpoint: keep one per chunk there
        ckpt_every=0.0 if args.crash_after_chunks is not None else args.checkpoint_every,
        compile_ahead=_compile_ahead(args.compile_ahead),
        policy=args.policy or ("gaussian" if args.protocol == "reference" else "capg"),
        init_std=args.init_std or ("reference" if args.protocol == "reference" else "box"),
        learner={name: value == "on" for name, value in (("lr_decay", args.lr_decay),
                                                         ("normalize_reward", args.reward_norm)) if value},
        n_sources=args.sources or (1 if quick else tdef.n_sources),
        source_rounds=args.source_rounds or (1 if quick else 3),
        source_pick=args.source_pick or ("return" if args.protocol == "reference" else tdef.source_pick),
        relax_gate=args.relax_gate or tdef.relax_gate)


@dataclasses.dataclass
class Prepared:
    """Phase 1's results: the env, the base config, the source policies and the success thresholds."""

    env: Any
    base: Any
    source_of: dict
    missing: dict
    threshold: dict  # task name (TaskKey.name) -> threshold
    tasks: dict  # task name -> TaskKey


def run_table(args, tdef) -> dict:
    """The whole sweep of one table: :func:`prepare` (sources, thresholds), :func:`plan_grid`, :func:`run_grid`,
    :func:`report`."""
    t_start = time.perf_counter()
    s = resolve(args, tdef)
    s.out.mkdir(parents=True, exist_ok=True)



    lock = OutLock(s.out)
    if jax.process_index() == 0:  # the process that writes the records holds the lock
        try:
            lock.acquire()
        except Locked as e:
            print(f"error: {e}", file=sys.stderr)
            raise SystemExit(2) from None
        why = _unappendable(s.out / "results.jsonl")
        if why:
            lock.release()
            print(f"error: {why}; make it writable or give another --out (nothing was trained)", file=sys.stderr)
            raise SystemExit(2)

    try:
        return _run_table(args, tdef, s, t_start)
    except CacheDamaged as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    finally:
        lock.release()


def _unappendable(path: Path) -> str:
    """Why the records cannot be appended to ``path`` ("" if they can), checked before any training."""
    try:
        with path.open("a"):
            pass
    except OSError as e:
        return f"cannot append to {path} ({e.strerror or type(e).__name__})"
    return ""


def _run_table(args, tdef, s: Settings, t_start: float) -> dict:

    logfile = (s.out / "sweep.log").open("a")
    rank = jax.process_index()

    def log(msg: str) -> None:
        if _STOP["requested"]:
            raise KeyboardInterrupt
        if rank:  # another process of a multi-process sweep: process 0 keeps the log
            print(f"[process {rank}] {msg}", file=sys.stderr, flush=True)
            return
        print(msg, file=sys.stderr, flush=True)
        logfile.write(msg + "\n")
        logfile.flush()

    crash = {"left": args.crash_after_chunks}
    log(f"== sweep {tdef.name} ({s.protocol} protocol): columns {[tdef.column_label(c) for c in s.columns]}, "
        f"methods {s.methods}, {s.seeds} seeds, budget {s.budget}, {jax.device_count()} device(s), out {s.out}")
    prep = prepare(s, tdef, log, crash)
    plan = plan_grid(s, tdef, prep)

    store = ResultStore(s.out / "results.jsonl", read_only=rank > 0)
    n_done = len(store.load())
    if store.torn:
        log(f"WARNING {store.path}: skipped {len(store.torn)} torn line(s) (line {store.torn}; a crash mid-write): "
            f"those runs are redone; {n_done} records kept")
    migrate_store(store, plan.renames, log)
    reuse_records(store, [Path(d) for d in args.reuse], plan.wanted, log, plan.renames)
    run_grid(s, tdef, plan, store, log, crash, prep.base)
    if rank:  # process 0 writes the records, the table and the figures
        return {"process": rank, "n_records": len(store.load())}
    summary = report(s, tdef, prep, plan, store, vars(args))
    summary["wall_time_s"] = time.perf_counter() - t_start
    (s.out / "summary.json").write_text(json.dumps(summary, indent=2))
    log(f"== done in {summary['wall_time_s']:.0f}s: {s.out / 'table.md'}, {s.out / 'results.jsonl'}")
    return summary


def _arch_tag(net) -> str:
    return f"{'x'.join(map(str, net.hidden))}{'-drop' if net.dropout else ''}"


def prepare(s: Settings, tdef, log, crash) -> Prepared:
    """Phase 1: ``s.n_sources`` source policies per source task and architecture (cached; candidates trained in
    rounds of ``s.n_src`` until enough pass the class check, at most ``s.source_rounds`` rounds) and the success
    thresholds (Table 1: calibrated from ``n_cal`` from-scratch runs per task, cached; otherwise the paper's), one
    vmapped program per architecture and round."""

    env = tdef.make_env()
    base = ej.PPOConfig(total_steps=s.budget, with_bss=False,
                        **{"policy": s.policy, "init_std": s.init_std, **tdef.ppo_options, **s.learner})
    archs = {}
    for m in s.methods:
        method = ej.get_method(m)
        if method.from_source:
            net = method.network if method.network.kind == "mlp" else ej.NetworkConfig()
            archs[repr(net)] = net
    src_base = ej.PPOConfig(**{**base.__dict__, "total_steps": s.src_budget})
    phase = _Phase1(s=s, tdef=tdef, env=env, archs=archs, log=log, crash=crash,
                    src_trainer={a: ej.make_train(env, ej.PPOConfig(**{**src_base.__dict__, "network": net}))
                                 for a, net in archs.items()},
                    cal_trainer=ej.make_train(env, src_base))
    phase.find_cached_sources()
    calibrated, cal_specs, thr_path = phase.calibration()
    for rnd in range(s.source_rounds):
        phase.train_round(rnd, cal_specs if rnd == 0 else [], calibrated)
        phase.settle_sources(rnd)
        if not phase.todo:
            break
    threshold, tasks = phase.thresholds(calibrated, cal_specs, thr_path)
    return Prepared(env=env, base=base, source_of=phase.source_of, missing=phase.missing, threshold=threshold,
                    tasks=tasks)


@dataclasses.dataclass
class _Phase1:
    """The bookkeeping of :func:`prepare`: sources found or chosen (``source_of``), tasks with none
    (``missing``), tasks still to train (``todo``: (arch, source key) → cache digest) and their candidates, and the
    calibration runs that diverged."""

    s: Settings
    tdef: Any
    env: Any
    archs: dict
    log: Any
    crash: Any
    src_trainer: dict
    cal_trainer: Any
    source_of: dict = dataclasses.field(default_factory=dict)
    missing: dict = dataclasses.field(default_factory=dict)
    todo: dict = dataclasses.field(default_factory=dict)
    candidates: dict = dataclasses.field(default_factory=dict)
    diverged: list = dataclasses.field(default_factory=list)

    def find_cached_sources(self) -> None:
        """Load the cached sources; every task without them goes to ``todo``."""

        s, tdef = self.s, self.tdef
        for arch_key, net in self.archs.items():
            trainer = self.src_trainer[arch_key]
            for skey in dict.fromkeys(tdef.source_key(c) for c in s.columns):
                spec = (self.env, trainer.config, skey, tdef.source_class_name(skey), s.n_src, s.n_sources,
                        s.source_rounds, tdef.hp, s.source_pick)
                d, d1 = runkey.digest(runkey.source_key(*spec)), runkey_v1.source_digest(*spec)
                like = trainer.network.init(jax.random.key(0), self.env.obs_size)
                found = sources.load_sources(s.cache / "sources" / d, like)
                if found is None:
                    found = _migrate_sources(s.cache / "sources", d1, d, like, self.log)
                if found is not None:
                    self.source_of[(arch_key, skey)] = found
                    for j, src in enumerate(found):
                        _log_source(self.log, skey, net, j, src.meta, cached=d)
                    continue
                self.todo[(arch_key, skey)] = (d, d1)
        self.candidates = {k: [] for k in self.todo}

    def calibration(self) -> tuple[dict, list, Path]:
        """The cached thresholds, the calibration runs still to make, and the thresholds' cache file."""

        s, tdef, env = self.s, self.tdef, self.env
        spec = (env, self.cal_trainer.config, tdef.name, s.n_cal, tdef.hp)
        thr_digest = runkey.digest(runkey.threshold_key(*spec))
        thr_path = s.cache / "thresholds" / f"{thr_digest}.json"
        old = s.cache / "thresholds" / f"{runkey_v1.threshold_digest(*spec)}.json"
        if not thr_path.exists() and old.exists():  # the one-time migration from schema 1
            shutil.copyfile(old, thr_path)
            self.log(f"thresholds cache {old.name} (schema 1) copied to {thr_path.name}")
        calibrated = (sources.load_thresholds(thr_path) or {}) if s.calibrate else {}
        cal_specs = []
        if s.calibrate:
            for task in tdef.threshold_tasks(s.columns, s.methods):
                name = task.name
                if name in calibrated:
                    continue
                for c in range(s.n_cal):
                    key = _key(f"calibration/{tdef.name}/{name}/c{c}")
                    cal_specs.append(RunSpec(f"calibration/{thr_digest}/{name}/c{c}",
                                             {"kind": "calibration", "task": name, "seed": c}, key,
                                             ej.make_run(self.cal_trainer, key, "random", tdef.task_of(env, task),
                                                         base_hp=tdef.hp)))
        return calibrated, cal_specs, thr_path

    def train_round(self, rnd: int, cal_specs: list, calibrated: dict) -> None:
        """One round of source candidates for every task in ``todo`` (and ``cal_specs`` beside the MLP's): one
        program per architecture; candidates to ``candidates``, calibration returns to ``calibrated``."""

        s, tdef = self.s, self.tdef
        mlp_key = repr(ej.NetworkConfig())
        specs_of = {}
        for (arch_key, skey), (d, _) in self.todo.items():
            net, trainer = self.archs[arch_key], self.src_trainer[arch_key]
            scratch = dataclasses.replace(ej.get_method("random"), network=net)
            for c in range(rnd * s.n_src, (rnd + 1) * s.n_src):
                # the seed depends on the task and candidate only (the digest is for caching, not for seeding)
                key = _key(f"source/{tdef.name}/{_tag(skey)}/{tdef.source_class_name(skey)}/{_arch_tag(net)}/c{c}")
                specs_of.setdefault(arch_key, []).append(RunSpec(
                    f"source/{d}/c{c}", {"kind": "source", "key": skey, "seed": c, "digest": d}, key,
                    ej.make_run(trainer, key, scratch, tdef.source_task(self.env, skey), base_hp=tdef.hp)))
        if cal_specs:
            specs_of[mlp_key] = specs_of.get(mlp_key, []) + cal_specs
        for arch_key, specs in specs_of.items():
            net = self.archs.get(arch_key, ej.NetworkConfig())
            trainer = self.src_trainer.get(arch_key) or self.cal_trainer
            name = f"phase1-{_arch_tag(net)}" + (f"-round{rnd}" if rnd else "")
            result = run_group(Group(name, trainer, specs), ckpt_dir=s.out / "checkpoints", chunk_updates=s.chunk,
                               log=self.log, crash_after_chunks=self.crash, record_trajectories=False,
                               ckpt_every_s=s.ckpt_every)
            self._collect(arch_key, trainer, specs, result, calibrated)

    def _collect(self, arch_key, trainer, specs, result, calibrated: dict) -> None:


        for i, spec in enumerate(specs):
            if spec.meta["kind"] == "source":
                # on the host, like a cached source: not committed to the phase-1 program's devices
                params = jax.tree.map(lambda x: np.asarray(x[i]), result.final.best_params)
                skey = spec.meta["key"]
                check = sources.policy_check(trainer, params, self.tdef.source_task(self.env, skey),
                                             self.tdef.class_name)
                self.candidates[(arch_key, skey)].append(
                    {"seed": spec.meta["seed"], "key": skey, "params": params, "check": check,
                     "best_return": float(result.final.best_return[i]), "diverged": bool(result.final.failed[i])})
            elif bool(result.final.failed[i]) or not np.isfinite(float(result.final.best_return[i])):
                self.diverged.append(spec.meta["task"])  # a diverged run says nothing about the task's scale
            else:
                calibrated.setdefault(spec.meta["task"], []).append(float(result.final.best_return[i]))

    def settle_sources(self, rnd: int) -> None:
        """After round ``rnd``: every task with enough passing candidates (or out of rounds) picks and caches its
        sources (or is reported missing) and leaves ``todo``."""

        s = self.s
        for (arch_key, skey), cands in list(self.candidates.items()):
            want, hidden = self.tdef.source_class_name(skey), self.archs[arch_key].hidden
            passed = sum(sources.passes(c, want) for c in cands)
            if passed < s.n_sources and rnd < s.source_rounds - 1:
                self.log(f"source {skey} ({hidden}): {passed} of {len(cands)} candidates pass on the {want} side, "
                         f"{s.n_sources} wanted: another round of {s.n_src}")
                continue
            d, d1 = self.todo.pop((arch_key, skey))
            del self.candidates[(arch_key, skey)]
            try:
                chosen = sources.pick_sources(cands, want, s.n_sources, require_class=not s.quick, by=s.source_pick)
            except RuntimeError as e:  # the other sources' columns go on; this one is reported, not run
                self.missing[(arch_key, skey)] = str(e)
                self.log(f"ERROR source {skey} ({hidden}): {e}; its columns are skipped for transfer methods")
                continue
            self.log(f"source {skey} ({hidden}): {passed} of {len(cands)} candidates passed ({rnd + 1} round(s) of "
                     f"{s.n_src}); keeping {len(chosen)} of the {s.n_sources} wanted")
            summary = [{k: c[k] for k in ("seed", "best_return", "check")} for c in cands]
            found = []
            for j, c in enumerate(chosen):
                meta = {"key": _tag(skey), "index": j, "seed": c["seed"], "best_return": c["best_return"],
                        "check": c["check"], "class_ok": c["class_ok"], "digest": f"{d}/s{j}",
                        "digest_v1": f"{d1}/s{j}", "candidates": summary, "rounds": rnd + 1}
                found.append(sources.Source(c["params"], meta))
                _log_source(self.log, skey, self.archs[arch_key], j, meta)
            sources.save_sources(s.cache / "sources" / d, found)
            self.source_of[(arch_key, skey)] = found

    def thresholds(self, calibrated: dict, cal_specs: list, thr_path: Path) -> tuple[dict, dict]:
        """The success thresholds by task name (calibrated means, cached; or the paper's), logged; and the tasks
        by name."""

        s, tdef = self.s, self.tdef
        tasks = {t.name: t for t in tdef.threshold_tasks(s.columns, s.methods)}
        if self.diverged:
            self.log(f"WARNING {len(self.diverged)} calibration run(s) diverged (non-finite loss) and are left out "
                     f"of the thresholds: {sorted(set(self.diverged))}")
        lost = sorted(n for n in tasks if s.calibrate and n not in calibrated)
        if lost:
            raise SystemExit(f"error: every calibration run of {lost} diverged, so there is no threshold to "
                             f"calibrate; check --hp (e.g. the learning rate) or use --paper-thresholds")
        if cal_specs:
            calibrated = {k: (float(np.mean(v)) if isinstance(v, list) else v) for k, v in calibrated.items()}
            sources.save_thresholds(thr_path, calibrated)
        threshold = {n: (calibrated[n] if s.calibrate else tdef.paper_threshold(t)) for n, t in tasks.items()}
        self.log("thresholds" + (f" (success at −{tdef.margin:g})" if tdef.margin else "") + ": " + ", ".join(
            f"{n} {v:.2f}" + (f" (paper {tdef.paper_threshold(tasks[n]):.2f})"
                              if s.calibrate and _has_paper(tdef, tasks[n]) else "")
            for n, v in threshold.items()))
        return threshold, tasks


def _migrate_sources(root: Path, old: str, new: str, like, log) -> list | None:
    """The sources cached under their schema-1 name ``old``, saved again under ``new`` (their digests renamed, the
    old kept as ``digest_v1``); None when there are none."""

    found = sources.load_sources(root / old, like)
    if found is None:
        return None
    found = [sources.Source(src.params, {**src.meta, "digest": f"{new}/s{j}", "digest_v1": src.meta["digest"]})
             for j, src in enumerate(found)]
    sources.save_sources(root / new, found)
    log(f"sources cache {old} (schema 1) copied to {new}")
    return found


def _log_source(log, skey, net, j: int, meta: dict, cached: str | None = None) -> None:
    """One line per source (and a warning line when its actions are pinned at a bound)."""

    where = f"cached {cached}, " if cached else ""
    log(f"source {skey} #{j} ({net.hidden}): {where}seed {meta['seed']}, {meta['check']}"
        + ("" if meta.get("class_ok", True) else "  [NOT in the source class: quick mode only]"))
    warning = sources.saturation_warning(meta["check"])
    if warning:
        log(f"source {skey} #{j} ({net.hidden}): {warning}")


@dataclasses.dataclass
class GridPlan:
    """Phase 2's runs: ``groups`` name → (trainer, specs) (one compiled program each), the auto-barrier runs
    (two phases, planned later), and every run id the table wants."""

    groups: dict
    auto_specs: list
    wanted: list
    #: schema-1 run id -> run id, for the runs whose old name can be rebuilt (the one-time migration)
    renames: dict = dataclasses.field(default_factory=dict)


def stage_protocol(s: Settings, tdef, plan, stage_thr: list, success: float):
    """A curriculum method's stage thresholds, caps, rule and budget under the sweep's protocol.

    online: the relaxed stage trains to a plateau (its threshold only gates the plateau, see
    ``StageRule.relax_gate``), the other stages keep theirs; every stage is capped at ``stage_cap × budget``;
    :meth:`~eieo_jax.curriculum.StageRule.online`.
    threshold: every stage ends at its threshold only (earlier versions). reference: fixed steps per stage
    (``tdef.reference_steps``), no thresholds, the run's budget is their sum. Returns
    (thresholds, caps, rule, budget)."""

    n = len(stage_thr)
    scale = max(abs(success), 1e-6)
    if s.protocol == "reference" and plan.kind == "auto-barrier":
        raise ValueError("the reference protocol has no automatic barrier curriculum (the paper's code has none); "
                         "drop --curriculum auto-barrier or use --protocol online")
    if s.protocol == "reference":
        caps = tdef.reference_steps(n) if not s.quick else [max(128, s.budget // n // 128 * 128)] * n
        return [float("inf")] * n, caps, StageRule.reference(scale=scale), int(sum(caps))
    if s.protocol == "threshold":
        gate = "none" if s.return_only else "left"
        return stage_thr, [0] * n, StageRule.threshold_only(stage_gate=gate, scale=scale), s.budget
    cap = max(128, int(s.stage_cap * s.budget) // 128 * 128)
    rule = StageRule.online(scale=scale, **s.rule)
    gated = int(rule.relax_gate) != RELAX_GATES["none"] and s.relax_gate == "class+return"
    relax_thr = stage_thr[0] if gated else float("inf")  # a gate of the relaxed plateau, +inf: none
    return [relax_thr] + list(stage_thr[1:]), [cap] * n, rule, s.budget


def plan_grid(s: Settings, tdef, prep: Prepared) -> GridPlan:
    """Every run of the grid columns × methods × seeds, grouped by compiled program."""

    env = tdef.make_env(reference=s.protocol == "reference")
    plans = {(c, m): tdef.plan(c, schedule_kind(m), s.budget) for c in s.columns
             for m in s.methods if ej.get_method(m).curriculum}
    n_stages = max([p.rows for p in plans.values() if p.kind != "auto-barrier"] or [1])
    rule_name = "return" if s.return_only else "return+class"
    groups: dict[str, tuple] = {}
    auto_specs, wanted, renames = [], [], {}
    for m in s.methods:
        method = ej.get_method(m)
        for col in s.columns:
            target = tdef.target_task(env, col)
            success = prep.threshold[tdef.success_task(col).name] - tdef.margin
            src_arch = repr(method.network if method.network.kind == "mlp" else ej.NetworkConfig())
            if method.from_source and (src_arch, tdef.source_key(col)) in prep.missing:
                continue
            srcs = prep.source_of.get((src_arch, tdef.source_key(col))) if method.from_source else None
            plan = plans.get((col, m))
            tgt_code, src_code = (None, None) if s.return_only else tdef.class_codes(col)
            budget, rule, caps = s.budget, StageRule.online(scale=max(abs(success), 1e-6), **s.rule), None
            stage_thr, count_thr = None, [success]
            if plan:
                count_thr = [prep.threshold[n] - tdef.margin for n in plan.threshold_names]
                stage_thr, caps, rule, budget = stage_protocol(s, tdef, plan, count_thr, success)
            gname, cfg = _group_of(method, prep.base, n_stages, budget, merge=tdef.merge_groups)
            if gname not in groups:
                groups[gname] = (ej.make_train(env, cfg), [])
            trainer, specs = groups[gname]
            for seed in range(s.seeds):
                src = srcs[seed % len(srcs)] if srcs else None  # seeds spread over the column's sources
                run_spec = (stage_thr, rule_name, plan, s.protocol, caps, rule, tdef.hp)
                head = f"{tdef.name}/{_tag(col)}/{m}/s{seed}/{budget}"
                source = src.meta["digest"] if src else None
                rid = f"{head}/{runkey.digest(runkey.run_key(env, cfg, source, *run_spec))}"
                if src is None or "digest_v1" in src.meta:  # the run's schema-1 name, for the one-time migration
                    v1 = runkey_v1.run_setting(env, cfg, src.meta["digest_v1"] if src else None, *run_spec)
                    renames[f"{head}/{v1}"] = rid
                wanted.append(rid)
                key = _key(f"{tdef.name}/{_tag(col)}/s{seed}")  # paired across methods
                meta = {"table": tdef.name, **tdef.describe_column(col), "column": _tag(col), "method": m,
                        "seed": seed, "threshold": success, "target_class": tgt_code, "success_rule": rule_name,
                        "protocol": s.protocol, "stage_thresholds": stage_thr, "stage_caps": caps,
                        "count_thresholds": count_thr,
                        "stage_rule": runkey.canonical(rule), "source": src.meta["digest"] if src else None,
                        "source_index": src.meta.get("index", 0) if src else None,
                        "curriculum": dataclasses.asdict(plan) if plan else None}
                if plan and plan.kind == "auto-barrier":
                    auto_specs.append(autobarrier.Pending(rid, meta, key, col, plan, target, success, src,
                                                          tgt_code, src_code, rule))
                    continue
                cur = None
                if plan:
                    cur = tdef.stage_rows(_curriculum(plan, target, stage_thr).with_caps(caps), col, plan,
                                          reference=s.protocol == "reference")
                run = ej.make_run(trainer, key, method, target, success,
                                  source_params=src.params if src else None, curriculum=cur,
                                  target_class=tgt_code, source_class=src_code,
                                  stage_budget=plan.stage_budget if plan else 0,
                                  max_stages=plan.rows if plan else None, rule=rule, base_hp=tdef.hp)
                specs.append(RunSpec(rid, meta, key, run))
    return GridPlan(groups=groups, auto_specs=auto_specs, wanted=wanted, renames=renames)


def migrate_store(store, renames: dict, log) -> int:
    """The one-time migration of a result store from schema 1 (:mod:`experiments.runkey`): its records found under
    their old run ids get their new ones (the store is rewritten once; the old id is kept as ``run_id_v1``)."""

    records, n = migrate_records(store.load(), renames)
    if n:
        store.rewrite(records)
        log(f"{store.path}: {n} record(s) renamed from their schema-1 run ids")
    return n


def reuse_records(store, dirs: list, wanted: list, log, renames: dict | None = None) -> int:
    """Copy into ``store`` the records of ``dirs``' stores whose run ids this sweep wants and has not recorded
    (a run id pins every input of the run, so the record is the one this sweep would compute); a record under
    its schema-1 id (``renames``) is copied under its new one."""

    have, want = store.finished(), set(wanted)
    copied = []
    for d in dirs:
        for r in migrate_records(ResultStore(d / "results.jsonl").load(), renames or {})[0]:
            if r["run_id"] in want and r["run_id"] not in have:
                copied.append({**r, "reused_from": str(d)})
                have.add(r["run_id"])
    if copied:
        store.append(copied)
        log(f"reused {len(copied)} finished run(s) from {[str(d) for d in dirs]}")
    return len(copied)


def run_grid(s: Settings, tdef, plan: GridPlan, store, log, crash, base) -> None:
    """Run every group in fixed batches (finished runs skipped, records appended after each batch); ``base``:
    phase 1's base ``PPOConfig`` (the two-phase auto-barrier runs build their programs from it)."""

    finished = store.finished()
    skipped = len(set(plan.wanted) & finished)
    if skipped:
        log(f"resuming: {skipped} of {len(plan.wanted)} runs already recorded in {store.path}")
    n_dev = jax.device_count()
    if s.stop_at_success:  # one pool per program: each record is stored as its run leaves
        # the whole program with its recorded runs skipped, so a killed pool resumes its in-progress runs
        pools = [Group(gname, trainer, specs) for gname, (trainer, specs) in plan.groups.items()
                 if any(sp.run_id not in finished for sp in specs)]
        for group, compiled in _compiled_ahead(pools, s, finished, log):
            run_pool(group, slots=s.max_batch, ckpt_dir=s.out / "checkpoints", chunk_updates=s.chunk, log=log,
                     crash_after_chunks=crash, on_record=lambda r: store.append([r]), skip=finished,
                     ckpt_every_s=s.ckpt_every, compiled=compiled)
    else:
        for gname, (trainer, specs) in plan.groups.items():
            # Fixed batches over the *whole* group (finished runs included) keep every batch's composition, and so its
            # results, the same across reruns; batches of at most --max-batch runs run faster than one huge batch.
            batches, size = split_batches(specs, s.max_batch, n_dev)
            for i, batch in enumerate(batches):
                if all(sp.run_id in finished for sp in batch):
                    continue
                name = gname if len(batches) == 1 else f"{gname}-{i + 1}of{len(batches)}"
                run_group(Group(name, trainer, batch), ckpt_dir=s.out / "checkpoints", chunk_updates=s.chunk,
                          log=log, crash_after_chunks=crash, pad_to=size, ckpt_every_s=s.ckpt_every,
                          on_records=lambda recs: store.append([r for r in recs if r["run_id"] not in finished]))
    if plan.auto_specs and not all(p.run_id in finished for p in plan.auto_specs):
        records = autobarrier.run(tdef, plan.auto_specs, base, s.out, s.chunk, log, crash, s.max_batch)
        store.append([r for r in records if r["run_id"] not in finished])


def _compiled_ahead(pools: list, s: Settings, finished, log):
    """Yield ``(group, PoolPrograms or None)`` for each pool in turn; with ``s.compile_ahead``, compiling the
    *next* pool's programs in a background thread while the current one trains (worth it where the compute leaves
    host cores idle: an accelerator, or many cores; not on this 2-core CPU, where a compile already keeps ~1.5
    cores busy). A failed background compile is logged and the pool compiles its own."""

    if not s.compile_ahead:
        yield from ((group, None) for group in pools)
        return
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="compile-ahead") as ex:
        def submit(k):
            return ex.submit(compile_pool_programs, pools[k], pool_size(pools[k], s.max_batch, finished), s.chunk)

        ahead = {1: submit(1)} if len(pools) > 1 else {}  # beside the first pool's own compile
        for k, group in enumerate(pools):
            compiled = None
            if k in ahead:
                try:
                    compiled = ahead.pop(k).result()
                except Exception as e:  # noqa: BLE001  the pool compiles its own
                    log(f"[{group.name}] compiling ahead failed ({type(e).__name__}: {e}); compiling in place")
            if k + 1 < len(pools) and k + 1 not in ahead:
                ahead[k + 1] = submit(k + 1)
            yield group, compiled


def report(s: Settings, tdef, prep: Prepared, plan: GridPlan, store, argv: dict) -> dict:
    """The table (Markdown, LaTeX; the reference protocol adds counted vs spent steps), figures, summary."""

    from experiments import plots  # matplotlib only when the report draws

    wanted = set(plan.wanted)
    records = [r for r in store.load() if r["run_id"] in wanted]
    cols = [_tag(c) for c in s.columns]
    table = tables.build(records, s.methods, cols, lambda r: r["column"], lambda r: r["threshold"])
    label = {_tag(c): tdef.column_label(c) for c in s.columns}
    paper = {m: {_tag(c): v for c, v in by_col.items()} for m, by_col in tdef.paper.items()}
    letters = {(m, _tag(c)): v for (m, c), v in tdef.paper_letters.items()}
    fmt = dict(column_name=lambda c: label[c], paper=paper, paper_letters=letters)
    md = tables.markdown(table, s.methods, cols, title=tdef.title, **fmt)
    thr_line = ", ".join(f"{k}: {v:.2f}" + (f" (paper {tdef.paper_threshold(prep.tasks[k]):.2f})"
                                            if s.calibrate and _has_paper(tdef, prep.tasks[k]) else "")
                         for k, v in prep.threshold.items())
    margin = tdef.margin
    rule_text = ("return ≥ threshold" + (f" − {margin:g}" if margin else "") + " (the reference's rule)"
                 if s.return_only else "return ≥ threshold" + (f" − {margin:g}" if margin else "")
                 + " with the trajectory in the target homotopy class")
    md += (f"\n\nSuccess: {rule_text}, counting every env step spent (relaxed and every curriculum stage "
           f"included). Thresholds ({'calibrated' if s.calibrate else 'paper'}): {thr_line}. Budget {s.budget}; "
           f"{s.seeds} seeds; failed or unconverged runs count as the budget. Stage protocol: {s.protocol}"
           f"{_protocol_note(s)}.\n")
    md += tables.stage_summary_markdown(records, s.methods, cols, column_name=lambda c: label[c])
    md += tables.per_source_markdown(records, s.methods, cols, lambda c: label[c], lambda r: r["threshold"])
    if s.protocol == "reference":
        ref = tables.reference_counts(records, tdef.reference_margin)
        md += tables.reference_markdown(ref, s.methods, cols, column_name=lambda c: label[c], paper=paper)
    for (arch, skey), why in prep.missing.items():
        md += f"\nNo source for {skey} ({arch}): its transfer cells are empty. {why}\n"
    sanity = score_null_policies(s, tdef, prep) if tdef.sanity_rows else {}
    md += tables.sanity_markdown(sanity, column_name=lambda c: label[c], episodes=prep.base.eval_episodes)
    (s.out / "table.md").write_text(md)
    (s.out / "table.tex").write_text(tables.latex(table, s.methods, cols, caption=tdef.title, **fmt))
    print(md, flush=True)
    figures = plots.table_figures(tdef, records, s.methods, s.columns, s.out) if s.plots else []
    return {"table": tdef.name, "protocol": s.protocol, "columns": cols, "methods": s.methods, "seeds": s.seeds,
            "budget": s.budget, "thresholds": prep.threshold, "n_records": len(records), "figures": figures,
            "devices": jax.device_count(), "missing_sources": {str(k[1]): v for k, v in prep.missing.items()},
            "cells": {m: {c: table[c][m].summary() for c in cols} for m in s.methods},
            "policy": s.policy, "sanity": sanity,
            "sources": {f"{_tag(skey)} {arch}": [{f: src.meta.get(f) for f in ("seed", "best_return", "check", "digest",
                                                                               "rounds")} for src in found]
                        for (arch, skey), found in prep.source_of.items()},
            "argv": {k: (str(v) if isinstance(v, Path) else v) for k, v in argv.items() if k != "columns"}}


def score_null_policies(s: Settings, tdef, prep: Prepared) -> dict:
    """Per column, the zero-action and uniform-random policies scored by the table's rule on its target task
    (:func:`experiments.sources.sanity_check`): ``{column tag: {"zero": …, "uniform": …}}``."""

    rows = {}
    for col in s.columns:
        target_code = None if s.return_only else tdef.class_codes(col)[0]
        rows[_tag(col)] = sources.sanity_check(
            prep.env, tdef.target_task(prep.env, col), prep.threshold[tdef.success_task(col).name] - tdef.margin,
            target_code, prep.base.eval_episodes, _key(f"{tdef.name}/sanity/{_tag(col)}"), tdef.class_name,
            extra=tdef.sanity_policies(prep.env, col))
    return rows


def _protocol_note(s: Settings) -> str:
    note = PROTOCOL_NOTES[s.protocol]
    if s.protocol == "online" and s.rule.get("relax_gate") == "left":
        note = note.replace("counts only in the target class", "counts only once it has left the source class")
    if s.protocol == "online" and s.rule.get("plateau_window") is not None:
        note = note.replace("at a plateau", f"at a plateau ({s.rule['plateau_window']} evaluations)")
    if s.protocol == "online" and s.rule.get("relax_streak"):
        note = note.replace("counts only in the target class",
                            f"counts only after {s.rule['relax_streak']} evaluations in a row in the target class")
    if s.protocol == "online" and s.relax_gate == "class":
        note = note.replace(" and at or above its threshold", "")
    return note


PROTOCOL_NOTES = {
    "online": " (a stage ends at its threshold, at a plateau or at its cap — the relaxed stage's plateau counts only "
              "in the target class and at or above its threshold —, and the next starts from the stage-best "
              "parameters; eieo_jax.curriculum)",
    "threshold": " (every stage ends only at its threshold, as in earlier versions)",
    "reference": " (fixed steps per stage as the reference's code; the steps it counted are in the second table)",
}


def _tag(column) -> str:

    return TableDef.tag(column)


def _has_paper(tdef, task) -> bool:
    try:
        tdef.paper_threshold(task)
        return True
    except ValueError:
        return False


def _curriculum(plan, target, stage_thr):

    if plan.kind == "scale":
        if getattr(target, plan.field).ndim == 0:
            return curriculum.barrier_scale(target, plan.values, stage_thr, field=plan.field)
        return curriculum.barrier_widths(target, plan.values, stage_thr, field=plan.field)
    if plan.kind == "reward":
        return curriculum.reward_weight(target, plan.values, stage_thr)
    raise ValueError(f"no curriculum builder for plan kind {plan.kind!r}")
