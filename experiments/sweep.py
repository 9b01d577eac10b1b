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
import math
import os
import sys
import time
import zlib
from pathlib import Path
from typing import Any

from experiments.hostdevices import use_host_devices

TABLES = {"nav1": "Table 1 — Navigation 1, barrier sizes 1/3/5/7, Right → Left",
          "nav2": "Table 2 + appendix — Navigation 2, the 12 ordered class pairs (Table 2 = LL-LR LL-RL LL-RR)",
          "lunar": "Table 3 — Lunar Lander (MJX), L → R and R → L",
          "fetch": "Table 4 — Fetch Reach around a wall (contact-free kinematic arm), L → R and R → L",
          "feeding": "Table 5, Feeding column — Assistive Feeding (contact-free PR2 arm), spoon-roll band, Up → "
                     "Down (CPU-sized budget)",
          "ant": "Table 5, Ant column — MuJoCo Ant (MJX), hip-angle band, Down → Up (CPU-sized budget)",
          "regularisers": "Appendix — deeper net, dropout, entropy bonus beside the baselines: Lunar Lander (both "
                          "directions) and Navigation 1 size 7"}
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
    _check_table_args(ap, args)
    _check_values(ap, args)
    return args


def _check_table_args(ap, args) -> None:
    """Methods, columns, hyperparameters and env options against the table; sets ``args.columns`` and the table
    definition's ``hp`` and ``env_options``."""
    from eieo_jax.methods import METHODS

    unknown = sorted(set(args.methods or []) - set(METHODS))
    if unknown:
        ap.error(f"unknown method(s) {unknown}; known: {sorted(METHODS)}")
    if args.table == "regularisers":
        ap.error("regularisers is a composite table: give its name first (python -m experiments.sweep regularisers "
                 "[options])")
    tdef = table_def(args.table)
    tdef.hp = {**type(tdef).hp, **(type(tdef).online_hp if args.protocol != "reference" else {}),
               **_parse_hp(ap, args.hp)}
    tdef.env_options = _parse_env_options(ap, tdef, args.env_option)
    bad = sorted(set(args.methods or []) - set(tdef.all_methods))
    if bad:
        ap.error(f"table {args.table} has no method(s) {bad}; it has {list(tdef.all_methods)}")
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
                        ("chunk", args.chunk), ("max_batch", args.max_batch), ("devices", args.devices)):
        if value is not None and value < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    opts = tdef.ppo_options  # one evaluation period of the table's PPO (the PPOConfig defaults: 1 env × 128 steps)
    period = opts.get("n_envs", 1) * opts.get("n_steps", 128) * opts.get("eval_every", 1)
    for name, value in (("budget", args.budget), ("source_budget", args.source_budget)):
        if value is not None and value < period:
            ap.error(f"--{name.replace('_', '-')} = {value} is less than one evaluation period of table "
                     f"{args.table}'s PPO ({period} env steps)")
        if value is not None and value > MAX_BUDGET:
            ap.error(f"--{name.replace('_', '-')} = {value} exceeds the step counters' range ({MAX_BUDGET}); split "
                     f"the run or lower the budget")
    if args.devices is not None and args.devices > (os.cpu_count() or 1):
        print(f"note: --devices {args.devices} is more than the {os.cpu_count()} cores here: the devices share "
              f"them and each runs slower", file=sys.stderr)
    for d in args.reuse:
        if not (Path(d) / "results.jsonl").is_file():
            ap.error(f"--reuse {d}: no results.jsonl there (give a sweep's --out directory)")
    if args.xla_cache and Path(args.xla_cache).exists() and not Path(args.xla_cache).is_dir():
        ap.error(f"--xla-cache {args.xla_cache} exists and is not a directory")
    if args.distributed:
        why = _distributed_error(args.distributed)
        if why:
            ap.error(f"--distributed {args.distributed!r}: {why}")
    for name in ("plateau_window", "rollback_window", "relax_streak"):
        if getattr(args, name) is not None and getattr(args, name) < 0:
            ap.error(f"--{name.replace('_', '-')} must be >= 0 (0 = off), got {getattr(args, name)}")
    for name in ("plateau_delta", "rollback_drop", "stage_cap"):
        if getattr(args, name) is not None and not getattr(args, name) >= 0:
            ap.error(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    for flag, path in (("--out", args.out), ("--cache-dir", args.cache_dir)):
        why = _unwritable(Path(path)) if path else None
        if why:
            ap.error(f"cannot write {flag} {path}: {why}")


def _add_grid_args(ap) -> None:
    ap.add_argument("table", choices=sorted(TABLES), help="which paper table to regenerate")
    ap.add_argument("--methods", nargs="+", default=None, help="methods to run (default: the table's)")
    ap.add_argument("--sizes", nargs="+", default=None, help="nav1: barrier sizes (default: 1 3 5 7)")
    ap.add_argument("--pairs", nargs="+", default=None,
                    help="nav2 / lunar: SOURCE-TARGET class pairs, e.g. LL-LR or L-R (nav2 default: all twelve; "
                         "'table2' = the LL row)")
    ap.add_argument("--curriculum", nargs="+", choices=CURRICULA, default=[],
                    help="add the automatic Ours curricula (methods ours-auto-reward / ours-auto-barrier)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per method and column (nav1 5, nav2 10; quick 2)")
    ap.add_argument("--budget", type=int, default=None, help="env steps per run (nav1 256000, nav2 300000)")
    ap.add_argument("--quick", action="store_true", help="tiny budget for smoke tests (not a result)")


def _add_learner_args(ap) -> None:
    ap.add_argument("--policy", choices=["capg", "tanh", "bounded", "gaussian"], default=None,
                    help="the policy of a continuous action space (eieo_jax.distributions): capg (default: the "
                         "clipped-action likelihood), tanh (tanh-squashed Gaussian), bounded (bounded mean, clipped "
                         "sample) or gaussian (the reference's unbounded Gaussian; --protocol reference's default). "
                         "Ignored by the lander (discrete actions)")
    ap.add_argument("--init-std", choices=["box", "reference"], default=None,
                    help="the Gaussian's initial σ: box (default: 1 in the policy's units, half the box for the "
                         "bounded policies) or reference (σ = 1 in the env's units, the reference's exploration; "
                         "--protocol reference's default)")
    ap.add_argument("--lr-decay", choices=["on", "off"], default=None,
                    help="decay the learning rate linearly to 0 over each run (PPOConfig.lr_decay; default: the "
                         "table's, on for feeding, its reference's learner, off elsewhere)")
    ap.add_argument("--reward-norm", choices=["on", "off"], default=None,
                    help="divide the rewards the critic sees by the running std of the discounted return "
                         "(PPOConfig.normalize_reward, baselines' VecNormalize; default: the table's, on for ant, "
                         "off elsewhere)")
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
    ap.add_argument("--stage-cap", type=float, default=0.25,
                    help="online: a stage's step cap as a fraction of the budget (default 0.25; 0 = none)")
    ap.add_argument("--plateau-window", type=int, default=None,
                    help="online: evaluations without a gain that end a stage (default 20, the lander 5; 0 = off)")
    ap.add_argument("--plateau-delta", type=float, default=None,
                    help="online: a gain is above this fraction of |target threshold| (default 0.01)")
    ap.add_argument("--rollback-window", type=int, default=None,
                    help="online: evaluations below best − drop that roll back to the stage best (default 0 = off)")
    ap.add_argument("--rollback-drop", type=float, default=None,
                    help="online: the drop as a fraction of |target threshold| (default 0.25)")
    ap.add_argument("--watch-target", action="store_true",
                    help="online: a stage plateaus only once the target evaluation has plateaued too")
    ap.add_argument("--relax-by-return", action="store_true",
                    help="online: the relaxed stage ends by plateau or cap without first leaving the source class")
    ap.add_argument("--relax-gate", choices=["class+return", "class"], default=None,
                    help="online: what the relaxed stage's plateau needs before it may end it: class+return "
                         "(default: the target class and the relaxed threshold) or class (the target class alone)")
    ap.add_argument("--relax-left", action="store_true",
                    help="online: the relaxed plateau needs the evaluation to have left the source class (any other "
                         "class, through a removed barrier included) instead of being in the target class")
    ap.add_argument("--relax-streak", type=int, default=None, metavar="K",
                    help="online: the relaxed plateau also needs the last K evaluations in a row in the target class "
                         "(default 0 = the current one)")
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
                         "--no-xla-cache; main(argv) from Python leaves JAX's global config alone unless given)")
    ap.add_argument("--no-xla-cache", action="store_true", help="compile every program afresh")
    ap.add_argument("--chunk", type=int, default=None, help="updates per chunk between progress reports (100)")
    ap.add_argument("--devices", type=int, default=None, help="CPU host devices (default: one per core)")
    ap.add_argument("--max-batch", type=int, default=64,
                    help="runs per vmapped batch (larger groups run as several batches of one compiled program)")
    ap.add_argument("--distributed", default=None, metavar="HOST:PORT,N,I",
                    help="one sweep over several processes/hosts (jax.distributed): start the same command in every "
                         "process with its index I of N (process 0 listens on PORT and writes the records), or "
                         "'auto' under SLURM / Open MPI; --devices is then per process")
    ap.add_argument("--stop-at-success", action="store_true",
                    help="early stop: a run leaves its vmapped batch at its first success (or failure) and a queued "
                         "run of the same program takes the slot (experiments.pool.run_pool); steps-to-threshold "
                         "are unchanged, learning curves end where runs stopped")
    ap.add_argument("--reuse", nargs="+", default=[],
                    help="result directories whose records of identical runs (same run id: table, column, method, "
                         "seed, budget, config, source, stage settings) are copied instead of rerun")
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


def table_def(name: str):
    from experiments import table1, table2, table3, table4, table5, table5_feeding

    if name == "regularisers":
        raise ValueError("regularisers is a composite of the lunar and nav1 tables (experiments.regularisers)")
    return {"nav1": table1.TABLE, "nav2": table2.TABLE, "lunar": table3.TABLE, "fetch": table4.TABLE,
            "ant": table5.TABLE, "feeding": table5_feeding.TABLE}[name]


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
    if argv[0] == "regularisers":  # a composite table: sweeps of two tables (run by this function), merged
        from experiments import regularisers

        return regularisers.main(argv[1:], run_part=main)
    args = parse_args(argv)
    use_host_devices(args.devices)
    from experiments.hostdevices import init_distributed

    init_distributed(args.distributed)
    xla_cache = args.xla_cache or (str(Path(args.cache_dir) / "xla") if from_command_line else None)
    if xla_cache and not args.no_xla_cache:
        use_compilation_cache(xla_cache)
    if not from_command_line:
        return run_table(args, table_def(args.table))
    import signal

    signal.signal(signal.SIGTERM, _terminate)  # a scheduler's SIGTERM ends the sweep like Ctrl-C
    try:
        return run_table(args, table_def(args.table))
    except KeyboardInterrupt:
        out = args.out or "the output directory"
        print(f"\ninterrupted: every finished run is in {out}/results.jsonl and unfinished batches keep their last "
              f"checkpoint (at most --checkpoint-every seconds of training lost); the same command resumes",
              file=sys.stderr)
        raise SystemExit(130) from None


_STOP = {"requested": False}


def _terminate(signum, frame):
    """SIGTERM's handler: ask the sweep to stop at its next log line (after every chunk), which raises
    ``KeyboardInterrupt`` there. It does not raise itself: Python runs a handler at the main thread's next bytecode,
    which can be a callback from native code (an XLA compile), and an exception raised there is swallowed with an
    "Exception ignored" traceback while the sweep runs on (seen in CI)."""
    _STOP["requested"] = True


def use_compilation_cache(directory: str) -> None:
    """Turn on JAX's persistent compilation cache in ``directory`` for this process (programs that took at least
    a second to compile). A cached program is the same executable, so results do not change."""
    import jax

    Path(directory).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _key(text: str):
    import jax

    return jax.random.key(zlib.crc32(text.encode()))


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
#: env-step counters are int32 inside the jit: a budget must leave room for one more update
MAX_BUDGET = 2**31 - 2**20


def _group_of(method, base, n_stages, budget=None, merge=False):
    """(group name, PPOConfig) of a method: one compiled program per architecture / loss set / env / budget
    (``merge``: every reference-MLP method in one program, ``TableDef.merge_groups``)."""
    import eieo_jax as ej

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
    import os

    import jax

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

    import jax

    from experiments.store import Locked, OutLock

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
    from experiments.sources import CacheDamaged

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
    import jax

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
    from experiments.store import ResultStore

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
    import eieo_jax as ej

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
        import jax

        from experiments import sources

        from experiments import runkey, runkey_v1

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
        import shutil

        import eieo_jax as ej
        from experiments import runkey, runkey_v1, sources
        from experiments.runner import RunSpec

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
        import eieo_jax as ej
        from experiments.runner import Group, RunSpec, run_group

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
        import jax
        import numpy as np

        from experiments import sources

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
        from experiments import sources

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
        import numpy as np

        from experiments import sources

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
    from experiments import sources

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
    from experiments import sources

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
    from eieo_jax.curriculum import RELAX_GATES, StageRule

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
    import eieo_jax as ej
    from eieo_jax.curriculum import StageRule
    from experiments import autobarrier, runkey, runkey_v1
    from experiments.runner import RunSpec
    from experiments.tabledef import schedule_kind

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
                spec = (env, cfg, src.meta["digest"] if src else None, stage_thr, rule_name, plan, s.protocol, caps,
                        rule, tdef.hp)
                head = f"{tdef.name}/{_tag(col)}/{m}/s{seed}/{budget}"
                rid = f"{head}/{runkey.digest(runkey.run_key(*spec))}"
                if src is None or "digest_v1" in src.meta:  # the run's schema-1 name, for the one-time migration
                    v1 = (src.meta["digest_v1"] if src else None,) + spec[3:]
                    renames[f"{head}/{runkey_v1.run_setting(env, cfg, *v1)}"] = rid
                wanted.append(rid)
                key = _key(f"{tdef.name}/{_tag(col)}/s{seed}")  # paired across methods
                meta = {"table": tdef.name, **tdef.describe_column(col), "column": _tag(col), "method": m,
                        "seed": seed, "threshold": success, "target_class": tgt_code, "success_rule": rule_name,
                        "protocol": s.protocol, "stage_thresholds": stage_thr, "stage_caps": caps,
                        "count_thresholds": count_thr,
                        "stage_rule": jax_tree_dict(rule), "source": src.meta["digest"] if src else None,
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
    from experiments.runkey import migrate_records

    records, n = migrate_records(store.load(), renames)
    if n:
        store.rewrite(records)
        log(f"{store.path}: {n} record(s) renamed from their schema-1 run ids")
    return n


def reuse_records(store, dirs: list, wanted: list, log, renames: dict | None = None) -> int:
    """Copy into ``store`` the records of ``dirs``' stores whose run ids this sweep wants and has not recorded
    (a run id pins every input of the run, so the record is the one this sweep would compute); a record under
    its schema-1 id (``renames``) is copied under its new one."""
    from experiments.runkey import migrate_records
    from experiments.store import ResultStore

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


def jax_tree_dict(tree) -> dict:
    """A flax struct of scalars as a JSON-able dict (for records and digests)."""
    return {f.name: getattr(tree, f.name).item() for f in dataclasses.fields(tree)}


def jax_tree_text(tree) -> str:
    return json.dumps(jax_tree_dict(tree), sort_keys=True)


def run_grid(s: Settings, tdef, plan: GridPlan, store, log, crash, base) -> None:
    """Run every group in fixed batches (finished runs skipped, records appended after each batch); ``base``:
    phase 1's base ``PPOConfig`` (the two-phase auto-barrier runs build their programs from it)."""
    import jax

    from experiments import autobarrier
    from experiments.pool import run_pool
    from experiments.runner import Group, run_group, split_batches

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
    from concurrent.futures import ThreadPoolExecutor

    from experiments.pool import compile_pool_programs, pool_size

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
    import jax

    from experiments import plots, tables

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
    from experiments import sources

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
    from experiments.tabledef import TableDef

    return TableDef.tag(column)


def _has_paper(tdef, task) -> bool:
    try:
        tdef.paper_threshold(task)
        return True
    except ValueError:
        return False


def _curriculum(plan, target, stage_thr):
    from eieo_jax import curriculum

    if plan.kind == "scale":
        if getattr(target, plan.field).ndim == 0:
            return curriculum.barrier_scale(target, plan.values, stage_thr, field=plan.field)
        return curriculum.barrier_widths(target, plan.values, stage_thr, field=plan.field)
    if plan.kind == "reward":
        return curriculum.reward_weight(target, plan.values, stage_thr)
    raise ValueError(f"no curriculum builder for plan kind {plan.kind!r}")

if __name__ == "__main__":
    main()
