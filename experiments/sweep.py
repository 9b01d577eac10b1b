"""Regenerate a paper table: ``python -m experiments.sweep <table> [options]``.

Tables: ``nav1`` (Table 1: Navigation 1, barrier sizes 1/3/5/7, Right → Left) and ``nav2`` (Table 2 and its
appendix: Navigation 2, the twelve ordered class pairs; ``--pairs LL-LR LL-RL LL-RR`` is Table 2 itself).

This module is the command line (parsed and checked before JAX starts); :mod:`experiments.pipeline.execute` runs it
and hands the records back up to this module's report step (:func:`report_table`).

Pipeline (DESIGN §5): (1) source policies per source task (PPO from scratch on the source class, best
checkpoint, verified by the homotopy oracle, cached with orbax) and success thresholds (Table 1: the paper's
rule, calibrated from 3 from-scratch runs per task, cached; Table 2: the paper's 3000) — all of this phase in one
vmapped program per network architecture; (2) the grid columns × methods × seeds, grouped by compiled program
(the Ours variants; the other reference-MLP methods: Fine-tune, L²-SP, entropy, Random; BSS; PNN; deeper;
dropout; Ours with Algorithm 2 in two phases), each group one vmapped jit run in chunks with progress and a
checkpoint after every chunk; (3) one record per run appended to ``<out>/results.jsonl`` (a rerun skips
finished runs), the Markdown/LaTeX table beside the paper's numbers, and PNG plots.

Curricula (``--curriculum``): ``auto-reward`` and ``auto-barrier`` add the automatic Ours variants
(``experiments.tables.tabledef``) to the methods.

With no arguments it runs the README's default job: a reduced Table 1 (sizes 1 and 7, 3 seeds).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

from experiments.pipeline.hostdevices import use_host_devices

from experiments.tables import COMPOSITES, TABLES, table_def  # noqa: F401  (table_def: public here)

CURRICULA = ("auto-reward", "auto-barrier")
PROTOCOLS = ("online", "threshold", "reference")
DEFAULT_ARGS = ["nav1", "--sizes", "1", "7", "--seeds", "3", "--out", "results/default"]


def parse_args(argv):
    """The command line, checked (``ap.error`` on bad input before JAX starts)."""
    from eieo_jax.methods import METHODS

    epilog = "tables:\n" + "\n".join(f"  {k:10s} {v}" for k, v in TABLES.items())
    epilog += "\n\nmethods:\n" + "\n".join(f"  {m.name:10s} {m.description}" for m in METHODS.values())
    ap = argparse.ArgumentParser(prog="python -m experiments.sweep", description=__doc__, epilog=epilog,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_grid_args(ap.add_argument_group("what to run: the table, its columns, methods, seeds and budgets"))
    _add_learner_args(ap.add_argument_group("the learner"))
    _add_rule_args(ap.add_argument_group("how curriculum stages end (the online protocol's stage rule)"))
    _add_source_args(ap.add_argument_group("sources and thresholds"))
    _add_run_args(ap.add_argument_group("where and how it runs"))
    args = ap.parse_args(argv)
    _check_paths(ap, args)
    _check_table_args(ap, args)
    _check_values(ap, args)
    _check_stage_flags(ap, args)
    _check_schedules(ap, args)
    _note_ignored(args)
    return args


def _note(text: str) -> None:
    print(f"note: {text}", file=sys.stderr)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _check_paths(ap, args) -> None:
    """Empty paths (``--out ""`` would write into the working directory), before anything reads them."""
    for flag, path in (("--out", args.out), ("--cache-dir", args.cache_dir), ("--xla-cache", args.xla_cache),
                       ("--parts", args.parts), *(("--reuse", d) for d in args.reuse)):
        if path is not None and not path.strip():
            ap.error(f"{flag} is empty: give a directory (an empty path would write into the working directory)")
    if args.xla_cache and args.no_xla_cache:
        ap.error(f"--xla-cache {args.xla_cache} and --no-xla-cache contradict each other: give one")
    if args.tracking is not None:
        if not args.tracking.strip():
            ap.error("--tracking is empty: give the directory for the TensorBoard event files")
        import importlib.util

        if importlib.util.find_spec("tensorboardX") is None:
            ap.error("--tracking needs tensorboardX: pip install 'eieo-jax[tracking]'")


def _check_table_args(ap, args) -> None:
    """Methods, columns, hyperparameters and env options against the table; sets ``args.columns`` and the table
    definition's ``hp`` and ``env_options``."""
    from eieo_jax.methods import METHODS

    unknown = sorted(set(args.methods or []) - set(METHODS))
    if unknown:
        ap.error(f"unknown method(s) {unknown}; known: {sorted(METHODS)}")
    if args.table in COMPOSITES:
        ap.error(f"{args.table} is a composite table: give its name first (python -m experiments.sweep {args.table} "
                 "[options])")
    tdef = table_def(args.table)
    tdef.hp = {**type(tdef).hp, **(type(tdef).online_hp if args.protocol != "reference" else {}),
               **_parse_hp(ap, args.hp)}
    tdef.env_options = _parse_env_options(ap, tdef, args.env_option)
    runnable = table_methods(tdef)
    bad = sorted(set(args.methods or []) - set(runnable))
    if bad:
        ap.error(f"table {args.table} has no method(s) {bad}; it has {runnable}")
    flags = {"sizes": args.sizes, "pairs": args.pairs}
    for flag, value in flags.items():
        if value and flag != tdef.column_flag:
            ap.error(f"--{flag} does not apply to table {args.table} (it takes --{tdef.column_flag})")
    try:
        args.columns = _columns(tdef, flags[tdef.column_flag])
    except ValueError as e:
        ap.error(str(e))


def _check_values(ap, args) -> None:
    """Counts, budgets, fractions and paths."""
    tdef = table_def(args.table)
    for name, value in (("seeds", args.seeds), ("budget", args.budget), ("source_budget", args.source_budget),
                        ("calibration_runs", args.calibration_runs), ("source_candidates", args.source_candidates),
                        ("sources", args.sources), ("source_rounds", args.source_rounds),
                        ("source_episodes", args.source_episodes),
                        ("chunk", args.chunk), ("max_batch", args.max_batch), ("devices", args.devices)):
        if value is not None and value < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    period = tdef.eval_period()  # a run trains whole evaluation periods of its budget
    for name, value in (("budget", args.budget), ("source_budget", args.source_budget)):
        if value is not None and value < period:
            ap.error(f"--{name.replace('_', '-')} = {value} is less than one evaluation period of table "
                     f"{args.table}'s PPO ({period} env steps)")
        if value is not None and value > MAX_BUDGET:
            ap.error(f"--{name.replace('_', '-')} = {value} exceeds the step counters' range ({MAX_BUDGET}); split "
                     f"the run or lower the budget")
        if value is not None and value % period:
            _note(f"{_flag(name)} {value} is not a whole number of table {args.table}'s evaluation periods "
                  f"({period} env steps): each {'run' if name == 'budget' else 'source candidate'} trains "
                  f"{value // period * period} (the run ids keep {value}; the log and every record's budget say "
                  f"{value // period * period}); {value // period * period + period} is the next whole budget")
    for name, (lo, hi) in FLOAT_RANGES.items():
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and lo <= value <= hi):
            allowed = f"in [{lo:g}, {hi:g}]" if math.isfinite(hi) else f">= {lo:g}"
            ap.error(f"{_flag(name)} must be a finite number {allowed}, got {value:g}")
    if not (math.isfinite(args.distributed_timeout) and args.distributed_timeout > 0):
        ap.error(f"--distributed-timeout must be a finite number of seconds > 0, got {args.distributed_timeout:g}")
    if args.devices is not None and args.devices > (os.cpu_count() or 1):
        print(f"note: --devices {args.devices} is more than the {os.cpu_count()} cores here: the devices share "
              f"them and each runs slower", file=sys.stderr)
    for d in args.reuse:
        if not (Path(d) / "results.jsonl").is_file():
            ap.error(f"--reuse {d}: no results.jsonl there (give a sweep's --out directory)")
    if args.eval_group is not None and args.eval_group < 0:
        ap.error(f"--eval-group must be >= 0 (0: every evaluation episode in one batch), got {args.eval_group}")
    if args.xla_cache and Path(args.xla_cache).exists() and not Path(args.xla_cache).is_dir():
        ap.error(f"--xla-cache {args.xla_cache} exists and is not a directory")
    if args.distributed:
        why = _distributed_error(args.distributed)
        if why:
            ap.error(f"--distributed {args.distributed!r}: {why}")
        n = _n_processes(args.distributed)
        if args.stop_at_success and n != 1:
            ap.error(f"--stop-at-success needs one process (a pool refills its slots on one host), and --distributed "
                     f"{args.distributed} runs {n or 'several'}: drop one of them")
    for name in ("plateau_window", "rollback_window", "relax_streak"):
        if getattr(args, name) is not None and getattr(args, name) < 0:
            ap.error(f"--{name.replace('_', '-')} must be >= 0 (0 = off), got {getattr(args, name)}")
    for flag, path in (("--out", args.out), ("--cache-dir", args.cache_dir)):
        why = _unwritable(Path(path)) if path else None
        if why:
            ap.error(f"cannot write {flag} {path}: {why}")


#: the online protocol's stage flags, one per ``StageRule`` field (``--protocol threshold`` and ``reference`` end
#: stages by their own rules); the rollback flags act on every method's single stage too, so they are not among them
ONLINE_FLAGS = ("stage_cap", "plateau_window", "plateau_delta", "from_best", "relax_gate", "relax_return",
                "relax_streak", "stage_gate", "plateau_watch")
ROLLBACK_FLAGS = ("rollback_window", "rollback_drop")
#: the spellings before 2026-12-25 (flag, value given -> new flag, its value)
LEGACY_STAGE_FLAGS = {("watch_target", True): ("plateau_watch", "stage+target"),
                      ("relax_by_return", True): ("relax_gate", "none"),
                      ("relax_left", True): ("relax_gate", "left"),
                      ("relax_gate", "class"): ("relax_return", "off"),
                      ("relax_gate", "class+return"): ("relax_return", "on")}


def _given(args, names) -> list[str]:
    return [_flag(n) for n in names if getattr(args, n, None) not in (None, False)]


def _legacy_stage_flags(ap, args) -> None:
    """Map the stage flags' spellings before 2026-12-25 onto the flags named after ``StageRule``'s fields, with a
    note naming the new spelling (an error where an old and a new flag disagree)."""
    gate = args.relax_gate
    if gate in ("class", "class+return"):  # the old --relax-gate: what the gate needs, now --relax-return
        args.relax_gate = None
    for (old, value), (new, new_value) in LEGACY_STAGE_FLAGS.items():
        given = gate == value if old == "relax_gate" else getattr(args, old) is True
        if not given:
            continue
        spelt = f"{_flag(old)} {value}" if old == "relax_gate" else _flag(old)
        now = getattr(args, new)
        if now is not None and now != new_value:
            ap.error(f"{spelt} (the old spelling of {_flag(new)} {new_value}) contradicts {_flag(new)} {now}: give one")
        setattr(args, new, new_value)
        _note(f"{spelt} is now spelt {_flag(new)} {new_value}")
    for old in ("watch_target", "relax_by_return", "relax_left"):
        setattr(args, old, False)


def _check_stage_flags(ap, args) -> None:
    """Stage flags that contradict each other (one would silently win)."""
    _legacy_stage_flags(ap, args)
    gated = _given(args, ("relax_return", "relax_streak"))
    if args.return_only and (gated or args.relax_gate is not None):
        clash = gated + _given(args, ("relax_gate",))
        verb = "gates" if len(clash) == 1 else "gate"
        ap.error(f"{' and '.join(clash)} {verb} the relaxed stage's plateau, and --return-only drops the homotopy "
                 f"class those flags read: give one or the other")
    if args.relax_gate == "none" and gated:
        verb = "needs" if len(gated) == 1 else "need"
        ap.error(f"{' and '.join(gated)} {verb} a relaxed gate, and --relax-gate none takes the gate of the relaxed "
                 f"plateau away: give one or the other")


def _check_schedules(ap, args) -> None:
    """Every curriculum method's schedule in every column, and the reference protocol's fixed stage steps, as
    phase 2 would build them (a table without the schedule, or the protocol without its steps, refuses here, not
    after phase 1 has trained)."""
    from eieo_jax.methods import METHODS

    from experiments.tables.tabledef import SCHEDULE_KINDS, schedule_kind

    tdef = table_def(args.table)
    budget = args.budget or (tdef.quick_budget if args.quick else tdef.budget)
    methods = tdef.run_methods(args.methods, args.curriculum)
    for m in (m for m in methods if METHODS[m].curriculum):
        given = (f"--methods {m}" if m in (args.methods or []) else
                 f"--curriculum {m[len('ours-'):]}" if m[len("ours-"):] in args.curriculum else f"method {m}")
        kind = schedule_kind(m)
        for col in args.columns:
            try:
                plan = tdef.plan(col, kind, budget)
            except ValueError:
                have = [k for k in dict.fromkeys(SCHEDULE_KINDS.values()) if _has_schedule(tdef, col, k, budget)]
                ap.error(f"{given}: table {args.table} has no {kind!r} schedule for {tdef.column_label(col)} (it "
                         f"has {', '.join(have)}); drop it")
            if args.protocol == "reference" and plan.kind == "auto-barrier":
                ap.error(f"{given}: the reference protocol has no automatic barrier curriculum (the paper's code has "
                         f"none); drop it or use --protocol online")
            if args.protocol == "reference" and not args.quick:
                try:
                    tdef.reference_steps(len(plan.threshold_names))
                except ValueError as e:
                    ap.error(f"--protocol reference with {given} on table {args.table}: {e}")


def _has_schedule(tdef, column, kind: str, budget: int) -> bool:
    try:
        tdef.plan(column, kind, budget)
        return True
    except ValueError:
        return False


def _note_ignored(args) -> None:
    """One line per flag (or set of flags) that the chosen protocol, methods or table ignore."""
    from eieo_jax.methods import METHODS

    tdef = table_def(args.table)
    staged = [m for m in tdef.run_methods(args.methods, args.curriculum) if METHODS[m].curriculum]
    online, rollback = _given(args, ONLINE_FLAGS), _given(args, ROLLBACK_FLAGS)
    if online and args.protocol != "online":
        _note(f"{', '.join(online)}: online-protocol stage flags, ignored under --protocol {args.protocol}")
    elif online and not staged:
        _note(f"{', '.join(online)}: stage flags, ignored (no method of this sweep has curriculum stages)")
    if rollback and args.protocol != "online" and staged:
        _note(f"{', '.join(rollback)}: the curriculum methods' stages ignore them under --protocol {args.protocol} "
              f"(they act on the other methods only)")
    window = args.rollback_window if args.rollback_window is not None else tdef.stage_rule.get("rollback_window", 0)
    if args.rollback_drop is not None and window == 0:
        _note("--rollback-drop is ignored while the rollback window is 0 (off): give --rollback-window too")
    plateau = args.plateau_window if args.plateau_window is not None else tdef.stage_rule.get("plateau_window")
    if plateau == 0 and (args.plateau_delta is not None or args.plateau_watch is not None):
        _note(f"{', '.join(_given(args, ('plateau_delta', 'plateau_watch')))}: ignored while the plateau window is 0 "
              f"(off)")
    if args.compile_ahead != "auto" and not args.stop_at_success:
        _note(f"--compile-ahead {args.compile_ahead} is ignored without --stop-at-success (it compiles the next pool)")
    if not tdef.calibrate and (args.paper_thresholds or args.calibration_runs is not None):
        _note(f"{', '.join(_given(args, ('paper_thresholds', 'calibration_runs')))}: ignored, table {args.table} "
              f"always uses the paper's thresholds")
    elif args.paper_thresholds and args.calibration_runs is not None:
        _note("--calibration-runs is ignored with --paper-thresholds (nothing is calibrated)")


def _add_grid_args(ap) -> None:
    ap.add_argument("table", choices=sorted(TABLES), help="which paper table to regenerate")
    ap.add_argument("--methods", nargs="+", default=None, help="methods to run (default: the table's)")
    ap.add_argument("--sizes", nargs="+", default=None, help="nav1: barrier sizes (default: 1 3 5 7)")
    ap.add_argument("--pairs", nargs="+", default=None,
                    help="nav2 / lunar: SOURCE-TARGET class pairs, e.g. LL-LR or L-R (nav2 default: all twelve; "
                         "'table2' = the LL row)")
    ap.add_argument("--curriculum", nargs="+", choices=CURRICULA, default=[],
                    help="add the automatic Ours curricula (methods ours-auto-reward / ours-auto-barrier)")
    ap.add_argument("--seeds", type=int, default=None,
                    help="seeds per method and column (nav1 5, nav2 10; quick 2). 3 seeds cannot show a "
                    "difference; the verdict section of a table says, per comparison, how many runs per cell would "
                    "detect the observed difference with 80%% power: choose from it")
    ap.add_argument("--budget", type=int, default=None,
                    help="env steps per run (nav1 256000, nav2 300000); a run trains the whole evaluation periods "
                         "of it (a note, the log and each record's budget say how many when that is fewer)")
    ap.add_argument("--quick", action="store_true", help="tiny budget for smoke tests (not a result)")


def _init_std(text: str) -> str | float:
    """``--init-std``'s value: ``box``, ``reference`` or a positive σ."""
    if text in ("box", "reference"):
        return text
    try:
        sigma = float(text)
    except ValueError:
        sigma = float("nan")
    if not sigma > 0 or sigma == float("inf"):
        raise argparse.ArgumentTypeError(f"expected box, reference or a positive number (σ), got {text!r}")
    return sigma


def _add_learner_args(ap) -> None:
    ap.add_argument("--policy", choices=["capg", "tanh", "bounded", "gaussian"], default=None,
                    help="the policy of a continuous action space (eieo_jax.distributions): capg (default: the "
                         "clipped-action likelihood), tanh (tanh-squashed Gaussian), bounded (bounded mean, clipped "
                         "sample) or gaussian (the reference's unbounded Gaussian; --protocol reference's default). "
                         "Ignored by the lander (discrete actions)")
    ap.add_argument("--init-std", type=_init_std, default=None, metavar="{box,reference,σ}",
                    help="the Gaussian's initial σ: box (default: 1 in the policy's units, half the box for the "
                         "bounded policies), reference (σ = 1 in the env's units, the reference's exploration; "
                         "--protocol reference's default) or a positive number, σ in the policy's units (e.g. "
                         "0.135, rl-baselines3-zoo's log_std_init = -2 for PPO on the Ant)")
    ap.add_argument("--lr-decay", choices=["on", "off"], default=None,
                    help="decay the learning rate linearly to 0 over each run (PPOConfig.lr_decay; default: the "
                         "table's, on for feeding, its reference's learner, off elsewhere)")
    ap.add_argument("--reward-norm", choices=["on", "off"], default=None,
                    help="divide the rewards the critic sees by the running std of the discounted return "
                         "(PPOConfig.normalize_reward, baselines' VecNormalize; default: the table's, on for ant, "
                         "off elsewhere)")
    ap.add_argument("--eval-group", type=int, default=None, metavar="W",
                    help="queue each device's evaluation episodes over W workers (PPOConfig.eval_group): the same "
                         "evaluations up to float rounding, cheaper where episode lengths vary (the lander); "
                         "default: the table's (0: every episode in one batch). Part of every run id when set")
    ap.add_argument("--hp", nargs="+", default=[], metavar="NAME=VALUE",
                    help="hyperparameters of every run (eieo_jax.ppo.Hyperparams names, e.g. gamma=0.995 "
                         "gae_lambda=0.97), over the table's; a method's own (entropy's ent_coef) still win")
    ap.add_argument("--env-option", nargs="+", default=[], metavar="NAME=VALUE",
                    help="static options of the table's env (one-barrier pair tables: fetch, ant, feeding), e.g. "
                         "wall_blocks=masked; they are part of the env's identity, so of every run id")


def _add_rule_args(ap) -> None:
    ap.add_argument("--protocol", choices=PROTOCOLS, default="online",
                    help="how curriculum stages end: online (default: threshold, plateau or cap; every step counted), "
                         "threshold (every stage at its threshold only, earlier versions), reference (the paper's "
                         "code: fixed steps per stage, counted afterwards; its table shows counted and spent steps)")
    ap.add_argument("--stage-cap", type=float, default=None,
                    help="online: a stage's step cap as a fraction of the budget, in [0, 1] (default 0.25; 0 = none)")
    ap.add_argument("--plateau-window", type=int, default=None,
                    help="online: evaluations without a gain that end a stage (default 20, the lander 5; 0 = off)")
    ap.add_argument("--plateau-delta", type=float, default=None,
                    help="online: a gain is above this fraction of |target threshold| (default 0.01)")
    ap.add_argument("--rollback-window", type=int, default=None,
                    help="online: evaluations below best − drop that roll back to the stage best (default 0 = off)")
    ap.add_argument("--rollback-drop", type=float, default=None,
                    help="online: the drop as a fraction of |target threshold| (default 0.25)")
    ap.add_argument("--from-best", choices=["on", "off"], default=None,
                    help="online: the next stage starts from the stage-best parameters (on, default) or the last ones "
                         "(StageRule.from_best)")
    # "class+return" and "class" are the flag's values before 2026-12-25 (now --relax-return on / off)
    ap.add_argument("--relax-gate", choices=["none", "target", "left", "class+return", "class"], default=None,
                    metavar="{none,target,left}",
                    help="online: what the relaxed stage's plateau waits for (StageRule.relax_gate): target (default: "
                         "an evaluation in the target class), left (one that has left the source class, through a "
                         "removed barrier included: the lander and the Ant) or none (it ends by plateau or cap "
                         "alone)")
    ap.add_argument("--relax-return", choices=["on", "off"], default=None,
                    help="online: with a relaxed gate, the relaxed plateau also needs the relaxed threshold reached "
                         "(on, default) or the class alone (off) (StageRule.relax_return)")
    ap.add_argument("--relax-streak", type=int, default=None, metavar="K",
                    help="online: the relaxed plateau also needs the last K evaluations in a row to pass its gate "
                         "(default 0 = the current one) (StageRule.relax_streak)")
    ap.add_argument("--stage-gate", choices=["none", "left"], default=None,
                    help="online: a non-target stage ends by threshold or plateau always (none, default) or only once "
                         "its evaluation has left the source class (left) (StageRule.stage_gate)")
    ap.add_argument("--plateau-watch", choices=["stage", "stage+target"], default=None,
                    help="online: a plateau is the stage evaluation's alone (stage, default) or needs the target "
                         "evaluation's too (stage+target) (StageRule.plateau_watch)")
    # the spellings before 2026-12-25, kept so that the commands of committed snapshots still run
    # (experiments.report.check); each is mapped onto the flag above by _legacy_stage_flags
    for name in ("--watch-target", "--relax-by-return", "--relax-left"):
        ap.add_argument(name, action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--return-only", action="store_true",
                    help="the reference's literal rule: success and stage convergence by return alone (default also "
                         "requires the target homotopy class, and stages to have left the source class)")


def _add_source_args(ap) -> None:
    ap.add_argument("--source-budget", type=int, default=None,
                    help="env steps per source candidate (nav1: the budget; nav2: 4 × the budget)")
    ap.add_argument("--paper-thresholds", action="store_true",
                    help="use the paper's thresholds instead of calibrating them (nav2 always does)")
    ap.add_argument("--calibration-runs", type=int, default=None, help="from-scratch runs per threshold (3)")
    ap.add_argument("--source-candidates", type=int, default=None,
                    help="source seeds per source task, best kept (nav1 2, nav2 6)")
    ap.add_argument("--sources", type=int, default=None, metavar="K",
                    help="independent source policies per source task (nav1, nav2: 3; the others 1): each transfer "
                         "method's seeds are spread over them (seed i uses source i mod K) and the table reports "
                         "success per source beside the pooled cells")
    ap.add_argument("--source-rounds", type=int, default=None,
                    help="rounds of --source-candidates trained until K candidates pass the source-class check "
                         "(3); a task with none after the last round has no source and its transfer cells stay empty")
    ap.add_argument("--source-episodes", type=int, default=None, metavar="N",
                    help="score each source candidate over N deterministic episodes (eieo_jax.inference.rollout) "
                         "and pass it when more than half are on the source side without touching the barrier "
                         "(eieo_jax.sources.SourceRule, the library's rule); default 1: its one deterministic check "
                         "episode (the reference's check). Where resets are random (the lander, the Ant, Feeding) "
                         "one episode can pass a policy that reaches the source side in a minority of them. Part of "
                         "the sources' cache key when set")
    ap.add_argument("--source-pick", choices=["return", "steerable"], default=None,
                    help="which of the candidates that pass the source-class check become the K sources: return "
                         "(the best returns) or steerable (the least saturated first: the smallest share of steps "
                         "with an action pinned at its bound, then the best return; a saturated source gives "
                         "fine-tuning no gradient toward the inside of the box). Default: the table's (nav2 "
                         "steerable, the others return; --protocol reference: return)")


def _add_run_args(ap) -> None:
    ap.add_argument("--out", default=None, help="output directory (default results/<table>[-quick])")
    ap.add_argument("--cache-dir", default="results/cache", help="where sources and thresholds are cached")
    ap.add_argument("--xla-cache", default=None, metavar="DIR",
                    help="JAX's persistent compilation cache: a rerun or a resumed sweep loads its compiled programs "
                         "instead of compiling them again (from the command line: <cache-dir>/xla unless "
                         "--no-xla-cache; main(argv) from Python leaves JAX's global config alone unless given). "
                         "It holds executable code that the sweep runs: it is kept private to the user (0700), and "
                         "one owned by another user is refused")
    ap.add_argument("--no-xla-cache", action="store_true", help="compile every program afresh")
    ap.add_argument("--chunk", type=int, default=None, help="updates per chunk between progress reports (100)")
    ap.add_argument("--devices", type=int, default=None, help="CPU host devices (default: one per core)")
    ap.add_argument("--max-batch", type=int, default=64,
                    help="runs per vmapped batch (larger groups run as several batches of one compiled program)")
    ap.add_argument("--distributed", default=None, metavar="HOST:PORT,N,I",
                    help="one sweep over several processes/hosts (jax.distributed): start the same command in every "
                         "process with its index I of N (process 0 listens on HOST:PORT and writes the records), or "
                         "'auto' under SLURM / Open MPI; --devices is then per process. JAX's coordinator has no "
                         "authentication: process 0 binds to HOST itself when HOST is a loopback or a specific "
                         "address (0.0.0.0 or :: binds every interface), so give a host that only the sweep's "
                         "machines reach")
    ap.add_argument("--distributed-timeout", type=float, default=60.0, metavar="SECONDS",
                    help="how long the processes wait for each other to join the coordinator before the sweep ends "
                         "with one line naming HOST:PORT (default 60)")
    ap.add_argument("--stop-at-success", action="store_true",
                    help="early stop: a run leaves its vmapped batch at its first success (or failure) and a queued "
                         "run of the same program takes the slot (experiments.pipeline.pool.run_pool); "
                         "steps-to-threshold are unchanged, learning curves end where runs stopped")
    ap.add_argument("--parts", default=None, metavar="DIR",
                    help="build the table in parts (experiments/parts.py): DIR (meant to be committed) holds the "
                         "compact records of runs finished by earlier parts, on this machine or others, and the "
                         "sources and thresholds they used; those runs count as done, the others are trained and "
                         "added to DIR as this process's part, and the table joins them all")
    ap.add_argument("--reuse", nargs="+", default=[],
                    help="result directories whose records of identical runs (same run id: table, column, method, "
                         "seed, budget, config, source, stage settings) are copied instead of rerun. Each record "
                         "is checked against the run it claims to be (its stored run key must be this sweep's key "
                         "for its id, its settings this sweep's) and refused otherwise; its results (steps, "
                         "returns) cannot be checked: the directories are trusted")
    ap.add_argument("--tracking", default=None, metavar="DIR",
                    help="write every evaluation of every run (target return, class fraction, stage, losses) to "
                         "TensorBoard event files under DIR, one tag prefix per run id, from the host between chunks "
                         "(off by default; needs the 'tracking' extra: pip install 'eieo-jax[tracking]'); view with "
                         "tensorboard --logdir DIR")
    ap.add_argument("--checkpoint-every", type=float, default=30.0, metavar="SECONDS",
                    help="write a group's or pool's checkpoint after a chunk only when this many seconds have passed "
                         "since the last (30; 0: after every chunk): a crash loses at most that much training, and "
                         "each orbax save costs ~0.2-0.5 s")
    ap.add_argument("--compile-ahead", choices=["auto", "on", "off"], default="auto",
                    help="with --stop-at-success, compile the next pool's programs in a background thread while the "
                         "current pool trains. auto: on unless the backend is a CPU of at most 4 cores (an XLA compile "
                         "here keeps ~1.5 of 2 cores busy, so overlapping it with training was no faster: Table 2 "
                         "639 s without, 670 s with)")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--crash-after-chunks", type=int, default=None, help=argparse.SUPPRESS)


def _n_processes(spec: str) -> int | None:
    """The number of processes of a valid ``--distributed`` spec (None: 'auto' without the launcher's count)."""
    if spec != "auto":
        return int(spec.split(",")[1])
    for var in ("SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE"):
        if os.environ.get(var, "").isdigit():
            return int(os.environ[var])
    return None


def _distributed_error(spec: str) -> str | None:
    """Why ``--distributed`` cannot be used as given (None if it can), checked before JAX starts."""
    if spec == "auto":
        if not any(v in os.environ for v in ("SLURM_JOB_ID", "OMPI_COMM_WORLD_SIZE")):
            return "'auto' needs SLURM or Open MPI in the environment (neither is set); give HOST:PORT,N,I"
        return None
    parts = spec.split(",")
    host, _, port = parts[0].rpartition(":")
    if len(parts) != 3 or not host or not port.isdigit() or not 0 < int(port) < 65536:
        return "it takes HOST:PORT,N,I with a port in 1..65535 (e.g. localhost:12355,2,0) or auto"
    try:
        n, i = int(parts[1]), int(parts[2])
    except ValueError:
        return "N and I must be integers (HOST:PORT,N,I)"
    if n < 1 or not 0 <= i < n:
        return f"the process index I = {i} must be in [0, N = {n})"
    import socket

    try:  # an unresolvable host would leave every process waiting in silence
        socket.getaddrinfo(host.strip("[]"), int(port), type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as e:
        return f"cannot resolve the host {host!r} ({getattr(e, 'strerror', None) or e})"
    return None


def _unwritable(path: Path) -> str | None:
    """Why ``path`` cannot be made into a writable directory (None if it can), without creating anything."""
    if path.exists() and not path.is_dir():
        return "it exists and is not a directory"
    probe = path
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        return f"{probe} is not a directory"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"{probe} is not writable"
    return None


def table_methods(tdef) -> list[str]:
    """The methods a table runs: the curricula it plans (``tdef.all_methods``: a curriculum needs the table's stage
    plan of its schedule kind) and every method without a curriculum (``eieo_jax.METHODS``: a baseline is a loss
    term, a network or a start, which any table runs), in ``METHODS``' order after the table's own."""
    from eieo_jax.methods import METHODS

    baselines = [n for n, m in METHODS.items() if not m.curriculum]
    return list(dict.fromkeys([*tdef.all_methods, *baselines]))


def _columns(tdef, given) -> list:
    if not given:
        return list(tdef.columns)
    if len(given) == 1 and given[0] in tdef.column_sets:
        return list(tdef.column_sets[given[0]])
    cols = [tdef.parse_column(t) for t in given]
    return list(dict.fromkeys(cols))


def main(argv=None) -> dict:
    from_command_line = argv is None
    argv = list(sys.argv[1:] if argv is None else argv) or DEFAULT_ARGS
    if argv[0] in COMPOSITES:  # sweeps of other tables (each run by this function), merged
        import importlib

        return importlib.import_module(COMPOSITES[argv[0]][0]).main(argv[1:], run_part=main)
    args = parse_args(argv)
    use_host_devices(args.devices)
    from experiments.pipeline.hostdevices import init_distributed

    init_distributed(args.distributed, timeout_s=args.distributed_timeout)
    xla_cache = args.xla_cache or (str(Path(args.cache_dir) / "xla") if from_command_line else None)
    if xla_cache and not args.no_xla_cache:
        use_compilation_cache(xla_cache)
    from experiments.pipeline import execute  # JAX's programs start here, on the devices set above

    parts = None
    if args.parts:
        from experiments.parts import Parts

        parts = Parts.open(args.parts, argv)
    if not from_command_line:
        return execute.run_table(args, table_def(args.table), parts, report_table)
    import signal

    signal.signal(signal.SIGTERM, execute.request_stop)  # a scheduler's SIGTERM ends the sweep like Ctrl-C
    try:
        return execute.run_table(args, table_def(args.table), parts, report_table)
    except KeyboardInterrupt:
        out = args.out or "the output directory"
        print(f"\ninterrupted: every finished run is in {out}/results.jsonl and unfinished batches keep their last "
              f"checkpoint (at most --checkpoint-every seconds of training lost); the same command resumes",
              file=sys.stderr)
        raise SystemExit(130) from None


def report_table(done) -> dict:
    """The report step of one table's sweep once its grid has run (an :class:`experiments.pipeline.execute.Finished`;
    process 0, called by ``run_table`` with the output directory still locked): the table, the figures and the
    summary (:func:`experiments.report.summary.report`), the sweep's wall time and its all-in throughput
    (:func:`experiments.pipeline.execute.throughput`, logged), ``summary.json``; returns the summary."""
    from experiments.pipeline.execute import throughput, throughput_line
    from experiments.report.summary import report

    s, log = done.settings, done.log
    summary = report(s, done.tdef, done.prep, done.plan, done.store, vars(done.args), parts=done.parts)
    summary["wall_time_s"] = time.perf_counter() - done.t_start
    summary["throughput"] = throughput(done.store.load(), done.before, done.prep.trained_steps,
                                       summary["wall_time_s"])
    log(throughput_line(summary["throughput"]))
    (s.out / "summary.json").write_text(json.dumps(summary, indent=2))
    log(f"== done in {summary['wall_time_s']:.0f}s: {s.out / 'table.md'}, {s.out / 'results.jsonl'}")
    return summary


def use_compilation_cache(directory: str) -> None:
    """Turn on JAX's persistent compilation cache in ``directory`` for this process (programs that took at least
    a second to compile). A cached program is the same executable, so results do not change.

    The directory holds executables that the sweep loads and runs: whoever can write it can run code as the sweep's
    user. It is created private to the user (0700), an existing one of the user's is narrowed to 0700, and one
    owned by another user is refused (exit 2)."""
    import jax

    path = Path(directory)
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    st = path.stat()
    if st.st_uid != os.getuid():
        print(f"error: the XLA cache {path} belongs to another user (uid {st.st_uid}) and its compiled programs run as "
              f"code in this sweep: give a directory of your own (--xla-cache DIR) or --no-xla-cache", file=sys.stderr)
        raise SystemExit(2)
    if st.st_mode & 0o077:
        path.chmod(0o700)  # only this user may write (or read) the programs this sweep will run
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _parse_env_options(ap, tdef, items: list) -> dict:
    """``["wall_blocks=masked", …]`` -> keyword arguments of the table's env (values read as Python literals,
    else kept as text); only tables that build a registered env by name (``PairTable.env_name``) take them."""
    import ast

    import inspect

    from envs import env_class

    if items and not getattr(tdef, "env_name", ""):
        ap.error(f"--env-option: table {tdef.name} does not take env options")
    options = {}
    accepted = set(inspect.signature(env_class(tdef.env_name)).parameters) if items else set()
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            ap.error(f"--env-option takes NAME=VALUE, got {item!r}")
        if name not in accepted:
            ap.error(f"--env-option {name}: {tdef.env_name} has no such option; it takes {sorted(accepted)}")
        try:
            options[name] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            options[name] = value
    if options:
        try:
            env_class(tdef.env_name)(**options)
        except (ValueError, TypeError) as e:
            ap.error(f"--env-option {' '.join(items)}: {e}")
    return options


def _parse_hp(ap, items: list) -> dict:
    """``["gamma=0.995", …]`` -> ``{"gamma": 0.995}``, checked against :class:`~eieo_jax.ppo.Hyperparams`'s
    fields (by name only: building arrays here would initialise JAX before ``--devices`` is applied)."""
    from eieo_jax.ppo import Hyperparams

    hp = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            hp[name] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            ap.error(f"--hp takes NAME=NUMBER, got {item!r}")
    unknown = sorted(set(hp) - set(Hyperparams.__dataclass_fields__))
    if unknown:
        ap.error(f"--hp: unknown hyperparameter(s) {unknown}; valid names are "
                 f"{sorted(Hyperparams.__dataclass_fields__)}")
    for name, value in hp.items():
        lo, hi, lo_open = HP_RANGES.get(name, (0.0, math.inf, False))
        ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
        if not ok:
            ap.error(f"--hp {name}={value:g} is out of range: it must be a finite number in "
                     f"{'(' if lo_open else '['}{lo:g}, {hi:g}]")
    return hp


#: (low, high, low excluded) of each hyperparameter ``--hp`` may set; the rest must be finite and >= 0
HP_RANGES = {"learning_rate": (0.0, 1.0, True), "gamma": (0.0, 1.0, True), "gae_lambda": (0.0, 1.0, False),
             "clip_eps": (0.0, math.inf, True), "max_grad_norm": (0.0, math.inf, True),
             "reward_scale": (0.0, math.inf, True)}
#: [low, high] of the float flags (every one finite)
FLOAT_RANGES = {"stage_cap": (0.0, 1.0), "plateau_delta": (0.0, math.inf), "rollback_drop": (0.0, math.inf),
                "checkpoint_every": (0.0, math.inf)}
#: env-step counters are int32 inside the jit: a budget must leave room for one more update
MAX_BUDGET = 2**31 - 2**20


if __name__ == "__main__":
    main()
