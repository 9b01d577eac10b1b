"""Multi-process throughput: the same jitted, vmapped PPO (``experiments.bench.ppo``) in one process with ``N``
host devices and in ``N`` loopback processes with one device each (``jax.distributed``, the run axis sharded
over every process's device), side by side in one invocation.

    python -m experiments.bench.distributed [--processes 2] [--timeout 900] [--out PATH] [-- <bench_ppo args>]

Default bench_ppo arguments: ``--runs 32 --steps 128000`` (Navigation 1, the paper's PPO settings). Each case is
a fresh ``bench_ppo`` process (or process group) under a timeout, so a hung collective cannot hang the benchmark;
a case that fails or times out is reported as such. Prints a Markdown table (env steps/s, compile, ratio to one
process) and writes JSON with both cases' bench_ppo outputs."""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

DEFAULT_PPO_ARGS = ["--runs", "32", "--steps", "128000"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def run_case(name: str, commands: list[list[str]], out: Path, timeout: float, log_dir: Path,
             cpus: list[set[int]] | None = None) -> dict:
    """Start every command at once (command i pinned to ``cpus[i]`` if given), wait for all (killing all at
    ``timeout``), read ``out`` (bench_ppo's JSON)."""
    out.unlink(missing_ok=True)
    logs = [open(log_dir / f"{name}-{i}.log", "w") for i in range(len(commands))]
    t0 = time.perf_counter()
    pin = lambda i: (lambda: os.sched_setaffinity(0, cpus[i])) if cpus else None  # noqa: E731
    procs = [subprocess.Popen(c, stdout=f, stderr=subprocess.STDOUT, preexec_fn=pin(i))
             for i, (c, f) in enumerate(zip(commands, logs))]
    status = "ok"
    try:
        for p in procs:
            p.wait(timeout=max(1.0, timeout - (time.perf_counter() - t0)))
            if p.returncode != 0:
                status = f"exit {p.returncode}"
    except subprocess.TimeoutExpired:
        status = f"timeout after {timeout:.0f}s"
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for f in logs:
            f.close()
    result = json.loads(out.read_text()) if status == "ok" and out.exists() else {}
    print(f"{name}: {status}, {time.perf_counter() - t0:.0f}s (logs: {log_dir}/{name}-*.log)", flush=True)
    return {"case": name, "status": status, "bench_ppo": result, "commands": [" ".join(c) for c in commands]}


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    ppo_args = argv[argv.index("--") + 1:] if "--" in argv else list(DEFAULT_PPO_ARGS)
    argv = argv[: argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--processes", type=int, default=2, help="N: loopback processes (and host devices of the one)")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per case before it is killed")
    ap.add_argument("--workdir", default="bench_results/distributed")
    ap.add_argument("--out", default="bench_results/bench_distributed.json")
    args = ap.parse_args(argv)
    if args.processes < 2:
        ap.error(f"--processes must be >= 2, got {args.processes}")
    if any(a in ppo_args for a in ("--devices", "--distributed", "--out", "--profile")):
        ap.error("the bench_ppo arguments must not set --devices, --distributed, --out or --profile")

    from experiments.bench.lib import machine_info, print_table, write_json

    work = Path(args.workdir)
    work.mkdir(parents=True, exist_ok=True)
    base = [sys.executable, "-m", "experiments.bench.ppo", *ppo_args]
    n = args.processes
    one_out, many_out = work / "one_process.json", work / "processes.json"
    cases = [run_case("one-process", [base + ["--devices", str(n), "--out", str(one_out)]], one_out, args.timeout,
                      work)]
    cores = sorted(os.sched_getaffinity(0))
    for pinned in (False, True):
        if pinned and len(cores) < n:
            continue
        address = f"localhost:{free_port()}"
        share = [set(cores[i::n]) for i in range(n)] if pinned else None  # process i: every n-th core from i
        cases.append(run_case(f"{n}-processes" + ("-pinned" if pinned else ""),
                              [base + ["--devices", "1", "--distributed", f"{address},{n},{i}", "--out", str(many_out)]
                               for i in range(n)], many_out, args.timeout, work, cpus=share))
    rows = []
    for case in cases:
        for r in case["bench_ppo"].get("rows", [{}]) if case["status"] == "ok" else [{}]:
            rows.append({"case": case["case"], "status": case["status"], "runs": r.get("runs"),
                         "processes": r.get("processes"), "devices": r.get("devices"),
                         "compile_s": r.get("compile_s"), "steps_per_s": r.get("steps_per_s")})
    ref = {r["runs"]: r["steps_per_s"] for r in rows if r["case"] == "one-process" and r["steps_per_s"]}
    for r in rows:
        r["vs_one_process"] = r["steps_per_s"] / ref[r["runs"]] if r["steps_per_s"] and r["runs"] in ref else None
    table = print_table(rows, [("case", "case", "s"), ("status", "status", "s"), ("runs", "runs", "d"),
                               ("processes", "processes", "d"), ("devices", "devices", "d"),
                               ("compile_s", "compile (s)", ".1f"), ("steps_per_s", "env steps/s", ",.0f"),
                               ("vs_one_process", "× one process", ".2f")])
    write_json(args.out, {"benchmark": "distributed", "rows": rows, "table": table, "cases": cases,
                          "bench_ppo_args": ppo_args, "machine": machine_info(), "argv": vars(args)})
    return rows


if __name__ == "__main__":
    main()
