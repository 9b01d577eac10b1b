"""Compile time of each physics table's transfer program: trace (Python and vmap's batching), lower (StableHLO)
and XLA's compile, each case in a fresh process (nothing cached), optionally beside another checkout.

    python -m experiments.bench.compile                       # every case at HEAD
    python -m experiments.bench.compile --baseline /work/base # the same cases in another checkout, interleaved

A case is the table's own learner (``TABLE_ENVS`` of :mod:`experiments.bench.ppo`) with ``K`` curriculum rows
compiled in (the stage evaluation and the stage rule: the program the sweep's transfer methods run), its runs
split over the host devices as the sweep splits them. The target of issue 32 is ≤ 45 s from trace to executable.
Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

#: env -> (runs, K): the stage counts of the tables' Ours (relaxed stage + rows) and the run counts of the
#: committed stage profiles (experiments/results/bench/README.md)
CASES = {"lunar": (8, 5), "fetch": (8, 4), "feeding": (4, 4), "ant": (4, 5)}

_CHILD = r"""
import json, sys, time
from experiments.pipeline.hostdevices import use_host_devices
use_host_devices({devices})
import importlib
import jax
import eieo_jax as ej, envs
from jax.sharding import NamedSharding, PartitionSpec as P
from experiments.bench.ppo import TABLE_ENVS
from experiments.pipeline.runner import per_device, put, run_mesh
name, n_runs, stages = {name!r}, {runs}, {stages}
module, threshold, homotopy = TABLE_ENVS[name]
table = importlib.import_module("experiments.tables." + module).TABLE
env = envs.make(name, **getattr(table, "default_env_options", {{}}))
config = ej.PPOConfig(total_steps=table.budget, n_stages=stages, **table.ppo_options)
trainer = ej.make_train(env, config)
target = env.make_params(homotopy=homotopy)
keys = jax.random.split(jax.random.key(0), n_runs)
runs = ej.stack_runs([ej.make_run(trainer, k, "random", target, threshold, base_hp=table.hp) for k in keys])
keys, runs = put((keys, runs), NamedSharding(run_mesh(), P("runs")))
program = per_device(lambda k, r: trainer.train(k, r).history.target.ret)
t0 = time.perf_counter(); traced = program.trace(keys, runs)
t1 = time.perf_counter(); lowered = traced.lower()
t2 = time.perf_counter(); lowered.compile()
t3 = time.perf_counter()
print("RESULT " + json.dumps({{"trace_s": t1 - t0, "lower_s": t2 - t1, "compile_s": t3 - t2, "total_s": t3 - t0,
                              "hlo_mb": len(lowered.as_text()) / 1e6}}), flush=True)
"""


def _parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", nargs="+", choices=sorted(CASES), default=list(CASES))
    ap.add_argument("--baseline", default=None, help="another checkout: each case also runs there, interleaved")
    ap.add_argument("--repeats", type=int, default=1, help="rounds (each: HEAD then the baseline per case)")
    ap.add_argument("--devices", type=int, default=2, help="host devices (the sweep's: one per core)")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per case before it is abandoned")
    ap.add_argument("--out", default="bench_results/bench_compile.json")
    args = ap.parse_args(argv)
    if args.baseline and not (Path(args.baseline) / "experiments" / "bench" / "ppo.py").exists():
        ap.error(f"--baseline {args.baseline} is not a checkout of this project (no experiments/bench/ppo.py)")
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    return args


def measure(root: Path, name: str, devices: int, timeout: float) -> dict:
    """One case in a fresh process run from ``root``: its times, or ``{"error": …}``."""
    runs, stages = CASES[name]
    code = _CHILD.format(devices=devices, name=name, runs=runs, stages=stages)
    env = {**os.environ, "PYTHONPATH": str(root)}
    env.pop("XLA_FLAGS", None)  # the host-device flag is set by the child; no test-suite optimisation level
    try:
        done = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s"}
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    if done.returncode or not lines:
        return {"error": f"rc {done.returncode}: {done.stderr.strip().splitlines()[-1:] }"}
    return json.loads(lines[-1][len("RESULT "):])


def main(argv=None):
    args = _parse_args(argv)
    from experiments.bench.lib import machine_info, print_table, write_json

    head = Path(__file__).resolve().parents[2]
    roots = [("HEAD", head)] + ([("baseline", Path(args.baseline).resolve())] if args.baseline else [])
    rows = []
    for rnd in range(args.repeats):
        for name in args.envs:
            for label, root in roots:
                runs, stages = CASES[name]
                result = measure(root, name, args.devices, args.timeout)
                rows.append({"round": rnd, "env": name, "checkout": label, "runs": runs, "stages": stages,
                             **result})
                shown = (f"trace {result['trace_s']:.1f} s, lower {result['lower_s']:.1f} s, compile "
                         f"{result['compile_s']:.1f} s, total {result['total_s']:.1f} s" if "error" not in result
                         else result["error"])
                print(f"[round {rnd}] {name} ({runs} runs, K={stages}) at {label}: {shown}", flush=True)
    table = print_table([r for r in rows if "error" not in r], [
        ("round", "round", "d"), ("env", "env", "s"), ("checkout", "checkout", "s"), ("runs", "runs", "d"),
        ("stages", "K", "d"), ("trace_s", "trace (s)", ".1f"), ("lower_s", "lower (s)", ".1f"),
        ("compile_s", "XLA compile (s)", ".1f"), ("total_s", "total (s)", ".1f")])
    write_json(args.out, {"benchmark": "compile", "rows": rows, "table": table, "cases": CASES,
                          "roots": {label: str(root) for label, root in roots}, "machine": machine_info(),
                          "argv": vars(args)})


if __name__ == "__main__":
    main()
