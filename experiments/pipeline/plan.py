"""The sweep's plan: phase 1 (:func:`prepare`: the source policies and the success thresholds, cached) and the
grid (:func:`plan_grid`: every run of columns × methods × seeds, grouped by compiled program).

    resolve (CLI values -> Settings) -> prepare (-> Prepared) -> plan_grid (-> GridPlan)

:mod:`experiments.pipeline.execute` runs the plan; :mod:`experiments.sweep` then has
:mod:`experiments.report.summary` write its table. ``tdef`` is a table's definition
(:class:`experiments.tables.tabledef.TableDef`), read through its methods and the plain data of
:mod:`.tablespec`; the pipeline imports no table.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import zlib
from pathlib import Path
from typing import Any

import jax
import numpy as np

import eieo_jax as ej
from eieo_jax import curriculum
from eieo_jax.curriculum import RELAX_GATES, StageRule
from experiments.pipeline import autobarrier, runkey, runkey_v1, sources
from experiments.pipeline.runner import Group, RunSpec, run_group
from experiments.pipeline.tablespec import column_tag, schedule_kind


def _key(text: str):

    return jax.random.key(zlib.crc32(text.encode()))


def _group_of(method, base, n_stages, budget=None, merge=False):
    """(group name, PPOConfig) of a method: one compiled program per architecture / loss set / env / budget
    (``merge``: every reference-MLP method in one program, ``TableDef.merge_groups``)."""

    if budget is not None and budget != base.total_steps:
        name, cfg = _group_of(method, base, n_stages, merge=merge)
        return f"{name}-{budget // 1000}k", ej.PPOConfig(**{**cfg.__dict__, "total_steps": budget})
    return ej.program_of(method, base, n_stages, merge=merge)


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
    tracking: str | None = None  # --tracking DIR: TensorBoard event files of every evaluation (eieo_jax.tracking)
    policy: str = "capg"
    #: --init-std (None: the table's ``ppo_options``, else PPOConfig's default "box")
    init_std: str | float | None = None
    #: PPOConfig fields set from the command line over the table's ``ppo_options`` (--lr-decay, --reward-norm,
    #: --eval-group)
    learner: dict = dataclasses.field(default_factory=dict)
    n_sources: int = 1
    source_rounds: int = 3
    source_pick: str = "return"
    #: episodes each source candidate is scored over (--source-episodes; 1: its one deterministic check episode)
    source_episodes: int = 1


#: the online protocol's stage cap as a fraction of the budget (``--stage-cap``)
DEFAULT_STAGE_CAP = 0.25


def _compile_ahead(option: str) -> bool:
    if option != "auto":
        return option == "on"


    return jax.default_backend() != "cpu" or (os.cpu_count() or 1) > 4


#: the sweep's stage-rule flags, one per ``StageRule`` field of the same name (all but ``scale``, which is the
#: table's threshold); the on/off ones become booleans
RULE_FLAGS = ("plateau_window", "plateau_delta", "rollback_window", "rollback_drop", "from_best", "relax_gate",
              "relax_return", "relax_streak", "stage_gate", "plateau_watch")


def rule_overrides(args) -> dict:
    """The ``StageRule`` fields the command line sets, by field name (flags left at None are the table's)."""
    out = {}
    for name in RULE_FLAGS:
        value = getattr(args, name, None)
        if value is not None:
            out[name] = value == "on" if name in ("from_best", "relax_return") else value
    return out


def resolve(args, tdef) -> Settings:
    quick = args.quick
    budget = args.budget or (tdef.quick_budget if quick else tdef.budget)
    given = list(args.methods or [])
    if len(set(given)) < len(given):
        dupes = sorted({m for m in given if given.count(m) > 1})
        print(f"note: method(s) {dupes} given more than once; each runs once", file=sys.stderr)
    methods = tdef.run_methods(args.methods, args.curriculum)
    # the table's stage rule, then one command-line flag per StageRule field
    rule = {**tdef.stage_rule, **rule_overrides(args)}
    if args.return_only:
        rule["relax_gate"] = "none"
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
        stage_cap=DEFAULT_STAGE_CAP if args.stage_cap is None else args.stage_cap, max_batch=args.max_batch,
        stop_at_success=args.stop_at_success, quick=quick,
        plots=not args.no_plots,
        # the crash hook (tests) counts chunks after a checkpoint: keep one per chunk there
        ckpt_every=0.0 if args.crash_after_chunks is not None else args.checkpoint_every,
        compile_ahead=_compile_ahead(args.compile_ahead),
        tracking=getattr(args, "tracking", None),
        policy=args.policy or ("gaussian" if args.protocol == "reference" else "capg"),
        init_std=args.init_std or ("reference" if args.protocol == "reference" else None),
        learner={**{name: value == "on" for name, value in (("lr_decay", args.lr_decay),
                                                            ("normalize_reward", args.reward_norm)) if value},
                 **({"eval_group": args.eval_group} if args.eval_group is not None else {})},
        n_sources=args.sources or (1 if quick else tdef.n_sources),
        source_rounds=args.source_rounds or (1 if quick else 3),
        source_pick=args.source_pick or ("return" if args.protocol == "reference" else tdef.source_pick),
        source_episodes=getattr(args, "source_episodes", None) or 1)


@dataclasses.dataclass
class Prepared:
    """Phase 1's results: the env, the base config, the source policies and the success thresholds."""

    env: Any
    base: Any
    source_of: dict
    missing: dict
    threshold: dict  # task name (TaskKey.name) -> threshold
    tasks: dict  # task name -> TaskKey
    #: what is suspect about the thresholds (:func:`threshold_warnings`), in the log and under the table
    warnings: list = dataclasses.field(default_factory=list)
    #: env steps of the source candidates and calibration runs this process trained (0 where all were cached)
    trained_steps: int = 0


def _arch_tag(net) -> str:
    return f"{'x'.join(map(str, net.hidden))}{'-drop' if net.dropout else ''}"


def base_config(s: Settings, tdef) -> "ej.PPOConfig":
    """Every run's ``PPOConfig`` before its method: the budget, the table's ``ppo_options`` and, over them, the
    learner flags given on the command line (``--policy``, ``--init-std``, ``--lr-decay``, ``--reward-norm``,
    ``--eval-group``)."""
    return ej.PPOConfig(total_steps=s.budget, with_bss=False,
                        **{"policy": s.policy, **tdef.ppo_options,
                           **({} if s.init_std is None else {"init_std": s.init_std}), **s.learner})


def prepare(s: Settings, tdef, log, crash) -> Prepared:
    """Phase 1: ``s.n_sources`` source policies per source task and architecture (cached; candidates trained in
    rounds of ``s.n_src`` until enough pass the class check, at most ``s.source_rounds`` rounds) and the success
    thresholds (Table 1: calibrated from ``n_cal`` from-scratch runs per task, cached; otherwise the paper's), one
    vmapped program per architecture and round."""

    env = tdef.make_env()
    base = base_config(s, tdef)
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
    warnings = []
    if s.calibrate and not s.quick:  # a quick sweep's thresholds are not a result
        warnings = threshold_warnings(tdef, env, threshold, tasks, s.columns, {
            (arch, skey): (phase.src_trainer[arch], found) for (arch, skey), found in phase.source_of.items()})
    for w in warnings:
        log(f"WARNING {w}")
    return Prepared(env=env, base=base, source_of=phase.source_of, missing=phase.missing, threshold=threshold,
                    tasks=tasks, warnings=warnings, trained_steps=phase.trained_steps)


#: a calibrated threshold further than this fraction of the paper's from it is reported (Table 1's calibrated
#: values are within 6 % of the paper's; Feeding's, whose env drops the reward's contact terms, within 22 %)
FAR_FROM_PAPER = 0.25


def threshold_warnings(tdef, env, threshold: dict, tasks: dict, columns, sources_of: dict) -> list[str]:
    """What is suspect about calibrated thresholds: one further than :data:`FAR_FROM_PAPER` from the paper's, and
    one that a source already reaches on a column's target task (its deterministic episode's return; a threshold
    that needs no transfer measures nothing). ``sources_of``: (arch, source key) -> (the trainer the sources were
    trained with, the sources)."""
    out = []
    for name, value in threshold.items():
        if not _has_paper(tdef, tasks[name]):
            continue
        paper = tdef.paper_threshold(tasks[name])
        off = abs(value - paper) / max(abs(paper), 1e-6)
        if off > FAR_FROM_PAPER:
            out.append(f"the calibrated threshold of {name} ({value:.2f}) is {off:.0%} "
                       f"{'below' if value < paper else 'above'} the paper's {paper:.2f}: check the calibration "
                       f"runs (--hp, --budget) or use --paper-thresholds")
    for (arch, skey), (trainer, found) in sources_of.items():
        for col in (c for c in columns if tdef.source_key(c) == skey):
            name = tdef.success_task(col).name
            success = threshold[name] - tdef.margin
            for j, src in enumerate(found):
                check = sources.policy_check(trainer, src.params, tdef.target_task(env, col), tdef.class_name)
                if check["return"] >= success:
                    out.append(f"source {_tag(skey)} #{j} ({trainer.config.network.hidden}) already reaches the "
                               f"success threshold of {tdef.column_label(col)} on its target task (return "
                               f"{check['return']:.2f} >= {success:.2f}, class {check['class']}): the calibrated "
                               f"{name} threshold measures no transfer; check the calibration runs or use "
                               f"--paper-thresholds")
    return out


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
    trained_steps: int = 0  # env steps of every candidate and calibration run trained so far

    def find_cached_sources(self) -> None:
        """Load the cached sources; every task without them goes to ``todo``."""

        s, tdef = self.s, self.tdef
        for arch_key, net in self.archs.items():
            trainer = self.src_trainer[arch_key]
            for skey in dict.fromkeys(tdef.source_key(c) for c in s.columns):
                spec = (self.env, trainer.config, skey, tdef.source_class_name(skey), s.n_src, s.n_sources,
                        s.source_rounds, tdef.hp, s.source_pick, tdef.source_bar, s.source_episodes)
                # schema 1 never had a bar or scoring episodes: with either, its digest names no old entry
                d1 = runkey_v1.source_digest(*spec[:-2])
                d1 += "" if tdef.source_bar is None else f"-bar{tdef.source_bar:g}"
                d1 += "" if s.source_episodes == 1 else f"-ep{s.source_episodes}"
                d = runkey.digest(runkey.source_key(*spec))
                like = trainer.network.init(jax.random.key(0), self.env.obs_size)
                found = sources.load_sources(s.cache / "sources" / d, like)
                if found is None:
                    found = _migrate_sources(s.cache / "sources", d1, d, like, self.log)
                if found is not None:
                    sources.check_sweep_sources(s.cache / "sources" / d, found)
                why = sources.unusable_for(found, s.quick) if found is not None else None
                if why:  # a full sweep never builds on a quick sweep's or an unverified source: it trains its own
                    self.log(f"WARNING cached sources {s.cache / 'sources' / d} of {skey} ({net.hidden}): {why}; "
                             f"training them again for this full sweep (the new ones replace them)")
                    found = None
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
            self.trained_steps += len(specs) * trainer.config.n_updates * trainer.config.batch_size
            self._collect(arch_key, trainer, specs, result, calibrated)

    def _collect(self, arch_key, trainer, specs, result, calibrated: dict) -> None:


        for i, spec in enumerate(specs):
            if spec.meta["kind"] == "source":
                # on the host, like a cached source: not committed to the phase-1 program's devices
                params = jax.tree.map(lambda x: np.asarray(x[i]), result.final.best_params)
                skey = spec.meta["key"]
                task = self.tdef.source_task(self.env, skey)
                check = sources.policy_check(trainer, params, task, self.tdef.class_name)
                cand = {"seed": spec.meta["seed"], "key": skey, "params": params, "check": check,
                        "best_return": float(result.final.best_return[i]), "diverged": bool(result.final.failed[i])}
                if self.s.source_episodes > 1:
                    cand["score"] = sources.score_episodes(trainer, params, task, self.tdef.class_name,
                                                           self.tdef.source_class_name(skey), self.s.source_episodes)
                self.candidates[(arch_key, skey)].append(cand)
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
            passed = sum(sources.passes(c, want, self.tdef.source_bar) for c in cands)
            if passed < s.n_sources and rnd < s.source_rounds - 1:
                seen = [(c["seed"], "diverged" if c.get("diverged") else c["check"]["class"],
                         round(c["best_return"], 1)) for c in cands]
                self.log(f"source {skey} ({hidden}): {passed} of {len(cands)} candidates pass on the {want} side"
                         + (f" with a best evaluation >= {self.tdef.source_bar:g}" if self.tdef.source_bar is not None
                            else "")
                         + f" (seed, class, best return: {seen}), {s.n_sources} wanted: another round of {s.n_src}")
                continue
            d, d1 = self.todo.pop((arch_key, skey))
            del self.candidates[(arch_key, skey)]
            try:
                chosen = sources.pick_sources(cands, want, s.n_sources, require_class=not s.quick, by=s.source_pick,
                                              bar=None if s.quick else self.tdef.source_bar)
            except RuntimeError as e:  # the other sources' columns go on; this one is reported, not run
                self.missing[(arch_key, skey)] = str(e)
                self.log(f"ERROR source {skey} ({hidden}): {e}; its columns are skipped for transfer methods")
                continue
            self.log(f"source {skey} ({hidden}): {passed} of {len(cands)} candidates passed ({rnd + 1} round(s) of "
                     f"{s.n_src}); keeping {len(chosen)} of the {s.n_sources} wanted")
            summary = [{k: c[k] for k in ("seed", "best_return", "check", "score") if k in c} for c in cands]
            found = []
            for j, c in enumerate(chosen):
                # class_ok and quick: a full sweep refuses a cached source that failed the check or came from a
                # --quick sweep (sources.unusable_for)
                meta = {"key": _tag(skey), "index": j, "seed": c["seed"], "best_return": c["best_return"],
                        "check": c["check"], "class_ok": c["class_ok"], "quick": s.quick, "digest": f"{d}/s{j}",
                        "digest_v1": f"{d1}/s{j}", "candidates": summary, "rounds": rnd + 1,
                        **({"score": c["score"]} if "score" in c else {})}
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
        + (f", over {meta['score']['episodes']} episodes {meta['score']}" if "score" in meta else "")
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
    #: schema-1 or schema-2 run id -> run id, for the runs whose old name can be rebuilt and whose method is
    #: defined as it was then (the one-time migrations, :func:`experiments.pipeline.runkey.renamable`)
    renames: dict = dataclasses.field(default_factory=dict)
    #: the ids a planned run has in programs of another padding -> its id
    #: (:func:`experiments.pipeline.runkey.padding_variants`: a table built in parts with other methods per part)
    aliases: dict = dataclasses.field(default_factory=dict)

    @property
    def other_ids(self) -> dict:
        """Every other id a record of a planned run may carry -> the run's id (:attr:`aliases`, :attr:`renames`)."""
        return {**self.aliases, **self.renames}

    def metas(self) -> dict:
        """Run id -> the metadata its record will carry (its run key included), for every planned run."""
        out = {p.run_id: p.meta for p in self.auto_specs}
        for _, specs in self.groups.values():
            out.update({spec.run_id: spec.meta for spec in specs})
        return out


def stage_protocol(s: Settings, spec, plan, stage_thr: list, success: float):
    """A curriculum method's stage thresholds, caps, rule and budget under the sweep's protocol.

    online: the relaxed stage trains to a plateau (its threshold only gates the plateau, see
    ``StageRule.relax_gate``), the other stages keep theirs; every stage is capped at ``stage_cap × budget``;
    :meth:`~eieo_jax.curriculum.StageRule.online`.
    threshold: every stage ends at its threshold only (earlier versions). reference: fixed steps per stage
    (``spec.reference_steps``, the table's ``reference_steps``), no thresholds, the run's budget is their sum.
    ``spec``: the :class:`~experiments.pipeline.tablespec.TableSpec`. Returns
    (thresholds, caps, rule, budget)."""

    n = len(stage_thr)
    scale = max(abs(success), 1e-6)
    if s.protocol == "reference" and plan.kind == "auto-barrier":
        raise ValueError("the reference protocol has no automatic barrier curriculum (the paper's code has none); "
                         "drop --curriculum auto-barrier or use --protocol online")
    if s.protocol == "reference":
        caps = list(spec.reference_steps[n]) if not s.quick else [max(128, s.budget // n // 128 * 128)] * n
        return [float("inf")] * n, caps, StageRule.reference(scale=scale), int(sum(caps))
    if s.protocol == "threshold":
        gate = "none" if s.return_only else "left"
        return stage_thr, [0] * n, StageRule.threshold_only(stage_gate=gate, scale=scale), s.budget
    # --stage-cap 0 is no cap (0 in the table), not the 128-step floor of a small fraction
    cap = max(128, int(s.stage_cap * s.budget) // 128 * 128) if s.stage_cap > 0 else 0
    rule = StageRule.online(scale=scale, **s.rule)
    gated = int(rule.relax_gate) != RELAX_GATES["none"]
    relax_thr = stage_thr[0] if gated else float("inf")  # a gate of the relaxed plateau (relax_return), +inf: none
    return [relax_thr] + list(stage_thr[1:]), [cap] * n, rule, s.budget


def plan_grid(s: Settings, tdef, prep: Prepared) -> GridPlan:
    """Every run of the grid columns × methods × seeds, grouped by compiled program. The table is called once,
    for its :class:`~experiments.pipeline.tablespec.TableGrid` (``tdef.grid``: the columns as data, the env, the
    target tasks, the curriculum-row hook); everything else is planned from that."""

    kinds = tuple(dict.fromkeys(schedule_kind(m) for m in s.methods if ej.get_method(m).curriculum))
    grid = tdef.grid(s.columns, kinds, s.budget, reference=s.protocol == "reference")
    spec, env = grid.spec, grid.env
    n_stages = max([p.rows for c in spec.columns for p in c.plans.values() if p.kind != "auto-barrier"] or [1])
    # with several evaluation episodes the class rule needs more than half of them in the class
    # (eieo_jax.ppo.MAJORITY; until 2026-12-22 the last episode's class): another rule, so another id, and no record
    # of the old rule migrates
    rule_name = ("return" if s.return_only else
                 "return+class" if prep.base.eval_episodes == 1 else "return+class-majority")
    groups: dict[str, tuple] = {}
    auto_specs, wanted, renames, aliases = [], [], {}, {}
    for m in s.methods:
        method = ej.get_method(m)
        schedule = schedule_kind(m) if method.curriculum else None
        for col in spec.columns:
            target = grid.targets[col.tag]
            success = prep.threshold[col.success.name] - spec.margin
            src_arch = repr(method.network if method.network.kind == "mlp" else ej.NetworkConfig())
            if method.from_source and (src_arch, col.source_key) in prep.missing:
                continue
            srcs = prep.source_of.get((src_arch, col.source_key)) if method.from_source else None
            plan = col.plans[schedule] if schedule else None
            tgt_code, src_code = (None, None) if s.return_only else (list(col.target_codes), list(col.source_codes))
            budget, rule, caps = s.budget, StageRule.online(scale=max(abs(success), 1e-6), **s.rule), None
            stage_thr, count_thr = None, [success]
            if plan:
                count_thr = [prep.threshold[n] - spec.margin for n in plan.threshold_names]
                stage_thr, caps, rule, budget = stage_protocol(s, spec, plan, count_thr, success)
            gname, cfg = _group_of(method, prep.base, n_stages, budget, merge=spec.merge_groups)
            if gname not in groups:
                groups[gname] = (ej.make_train(env, cfg), [])
            trainer, specs = groups[gname]
            for seed in range(s.seeds):
                src = srcs[seed % len(srcs)] if srcs else None  # seeds spread over the column's sources
                run_spec = (stage_thr, rule_name, plan, s.protocol, caps, rule, spec.hp)
                head = f"{spec.name}/{col.tag}/{m}/s{seed}/{budget}"
                source = src.meta["digest"] if src else None
                key_data = runkey.canonical(runkey.run_key(env, cfg, method, schedule, source, *run_spec))
                rid = f"{head}/{runkey.digest(key_data)}"
                for alt in runkey.padding_variants(cfg, plan.rows if plan else 1, bool(method.hp.get("bss_eta"))):
                    # the same run in a program of another padding (e.g. an earlier part with other methods)
                    alt_key = runkey.run_key(env, alt, method, schedule, source, *run_spec)
                    aliases[f"{head}/{runkey.digest(alt_key)}"] = rid
                if runkey.renamable(method, schedule):  # the one-time migrations (their ids did not name the method)
                    renames[f"{head}/{runkey.digest(runkey.run_key_v2(env, cfg, source, *run_spec))}"] = rid
                    if src is None or "digest_v1" in src.meta:
                        v1 = runkey_v1.run_setting(env, cfg, src.meta["digest_v1"] if src else None, *run_spec)
                        renames[f"{head}/{v1}"] = rid
                wanted.append(rid)
                key = _key(f"{spec.name}/{col.tag}/s{seed}")  # paired across methods
                meta = {"table": spec.name, **col.describe, "column": col.tag, "method": m,
                        "seed": seed, "threshold": success, "target_class": tgt_code, "success_rule": rule_name,
                        "protocol": s.protocol, "stage_thresholds": stage_thr, "stage_caps": caps,
                        "count_thresholds": count_thr,
                        "stage_rule": runkey.canonical(rule), "source": src.meta["digest"] if src else None,
                        "source_index": src.meta.get("index", 0) if src else None,
                        "curriculum": dataclasses.asdict(plan) if plan else None,
                        # the key the id's digest names, so that --reuse can check a record against its id
                        "run_key": key_data}
                if cfg.n_updates * cfg.batch_size != budget:
                    meta["requested_budget"] = budget  # the id's budget; the record's "budget" is what it trained
                if plan and plan.kind == "auto-barrier":
                    auto_specs.append(autobarrier.Pending(rid, meta, key, col.column, plan, target, success, src,
                                                          tgt_code, src_code, rule))
                    continue
                cur = None
                if plan:
                    cur = grid.stage_rows(_curriculum(plan, target, stage_thr).with_caps(caps), col, plan)
                run = ej.make_run(trainer, key, method, target, success,
                                  source_params=src.params if src else None, curriculum=cur,
                                  target_class=tgt_code, source_class=src_code,
                                  stage_budget=plan.stage_budget if plan else 0,
                                  max_stages=plan.rows if plan else None, rule=rule, base_hp=spec.hp)
                specs.append(RunSpec(rid, meta, key, run))
    return GridPlan(groups=groups, auto_specs=auto_specs, wanted=wanted, renames=renames, aliases=aliases)


def _tag(column) -> str:

    return column_tag(column)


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
