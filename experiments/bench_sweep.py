"""Wall time of a whole paper table, sources and threshold calibration included.

    python -m experiments.bench_sweep [--table nav1] [--seeds 5 10 30] [--timeout 3600] [--out PATH]

Each case runs ``python -m experiments.sweep <table> --seeds N`` in a fresh process with a fresh cache and
output directory (so sources and calibration are trained, not loaded), under a timeout. Prints a Markdown table
and writes JSON (wall time, records, the per-phase times from the sweep log). Extra arguments after ``--`` are
passed to the sweep (e.g. ``-- --sizes 1 7``)."""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--table", default="nav1")
    ap.add_argument("--seeds", type=int, nargs="+", default=[5, 10, 30])
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per case before it is killed")
    ap.add_argument("--workdir", default="bench_results/sweep_runs")
    ap.add_argument("--out", default="bench_results/bench_sweep.json")
    args = ap.parse_args(argv)

    from experiments.benchlib import print_table, write_json

    rows = []
    for seeds in args.seeds:
        work = Path(args.workdir) / f"{args.table}-s{seeds}"
        shutil.rmtree(work, ignore_errors=True)
        cmd = [sys.executable, "-m", "experiments.sweep", args.table, "--seeds", str(seeds), "--out",
               str(work / "out"), "--cache-dir", str(work / "cache"), "--no-plots", *extra]
        print("$ " + " ".join(cmd), flush=True)
        work.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        with open(work / "stderr.log", "w") as log:  # streamed: a killed or timed-out case keeps its log
            try:
                proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=log, timeout=args.timeout)
                status = "ok" if proc.returncode == 0 else f"exit {proc.returncode}"
            except subprocess.TimeoutExpired:
                status = f"timeout after {args.timeout:.0f}s"
        wall = time.perf_counter() - t0
        summary_path = work / "out" / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        rows.append({"seeds": seeds, "status": status, "wall_s": wall, "wall_min": wall / 60,
                     "records": summary.get("n_records"), "sweep_wall_s": summary.get("wall_time_s"),
                     "command": " ".join(cmd)})
        print(f"seeds={seeds}: {status}, {wall:.0f}s", flush=True)
    base = next((r["wall_s"] for r in rows if r["status"] == "ok"), None)
    for r in rows:
        r["vs_first"] = r["wall_s"] / base if base else None
    table = print_table(rows, [("seeds", "seeds", "d"), ("status", "status", "s"), ("wall_min", "wall (min)", ".1f"),
                               ("vs_first", "× first", ".2f"), ("records", "runs", "d")])
    write_json(args.out, {"benchmark": "sweep", "table": args.table, "rows": rows, "markdown": table,
                          "argv": vars(args), "extra": extra})


if __name__ == "__main__":
    main()
