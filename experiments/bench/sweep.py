"""Wall time of a whole paper table, sources and threshold calibration included.

    python -m experiments.bench.sweep [--table nav1] [--seeds 5 10 30] [--timeout 3600] [--out PATH]

Each case runs ``python -m experiments.sweep <table> --seeds N`` in a fresh process with a fresh cache and
output directory (so sources and calibration are trained, not loaded), under a timeout. The sweep's log is
streamed to ``<workdir>/<table>-s<N>/stderr.log`` with each line stamped by its second since the start, and split
into phases (:func:`phases`): the preparation (start-up and planning) up to the first program, then each program
(its ``[group]`` lines; the sources' training is one, ``phase1-…``) from the end of the phase before to its last
line, compile included.
Prints a Markdown table (wall time, the preparation, the programs' sum) and writes JSON (those and each
program's seconds). Extra arguments after ``--`` are passed to the sweep (e.g. ``-- --sizes 1 7``)."""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

_GROUP = re.compile(r"^\[([^\]]+)\] ")


def phases(lines: list[tuple[float, str]]) -> dict:
    """``lines``: (seconds since start, log line). Returns ``{"prep_s", "programs": {name: s}, "programs_s"}``.
    Each program is timed from the line before its first ``[group]`` line (the end of whatever ran before it) to
    its own last line, so its compile counts whether its first line is logged before or after it; the
    preparation is everything before the first program."""
    spans, prev = {}, 0.0
    for t, line in lines:
        m = _GROUP.match(line)
        if m:
            spans.setdefault(m.group(1), [prev, t])[1] = t
        prev = t
    programs = {name: end - start for name, (start, end) in spans.items()}
    prep = next(iter(spans.values()))[0] if spans else prev
    return {"prep_s": prep, "programs": programs, "programs_s": sum(programs.values())}


def _run_logged(cmd: list[str], log_path: Path, timeout: float) -> tuple[str, list[tuple[float, str]]]:
    """Run ``cmd``, stream its stderr to ``log_path`` stamped with seconds since the start (a killed or
    timed-out case keeps its log); ``(status, stamped lines)``."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, bufsize=1)
    timer = threading.Timer(timeout, proc.kill)
    timer.start()
    lines = []
    with open(log_path, "w") as log:
        for line in proc.stderr:
            t = time.perf_counter() - t0
            lines.append((t, line.rstrip("\n")))
            log.write(f"[{t:7.1f}s] {line}")
            log.flush()
    code = proc.wait()
    timed_out = not timer.is_alive() and code != 0
    timer.cancel()
    status = f"timeout after {timeout:.0f}s" if timed_out else ("ok" if code == 0 else f"exit {code}")
    return status, lines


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

    from experiments.bench.lib import print_table, write_json

    rows = []
    for seeds in args.seeds:
        work = Path(args.workdir) / f"{args.table}-s{seeds}"
        shutil.rmtree(work, ignore_errors=True)
        cmd = [sys.executable, "-m", "experiments.sweep", args.table, "--seeds", str(seeds), "--out",
               str(work / "out"), "--cache-dir", str(work / "cache"), "--no-plots", *extra]
        print("$ " + " ".join(cmd), flush=True)
        work.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        status, lines = _run_logged(cmd, work / "stderr.log", args.timeout)
        wall = time.perf_counter() - t0
        summary_path = work / "out" / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        split = phases(lines)
        rows.append({"seeds": seeds, "status": status, "wall_s": wall, "wall_min": wall / 60,
                     "records": summary.get("n_records"), "sweep_wall_s": summary.get("wall_time_s"),
                     "prep_s": split["prep_s"], "programs_s": split["programs_s"], "programs": split["programs"],
                     "command": " ".join(cmd)})
        print(f"seeds={seeds}: {status}, {wall:.0f}s (preparation {split['prep_s']:.0f}s, programs "
              + ", ".join(f"{k} {v:.0f}s" for k, v in split["programs"].items()) + ")", flush=True)
    base = next((r["wall_s"] for r in rows if r["status"] == "ok"), None)
    for r in rows:
        r["vs_first"] = r["wall_s"] / base if base else None
    table = print_table(rows, [("seeds", "seeds", "d"), ("status", "status", "s"), ("wall_min", "wall (min)", ".1f"),
                               ("vs_first", "× first", ".2f"), ("prep_s", "preparation (s)", ".0f"),
                               ("programs_s", "programs (s)", ".0f"), ("records", "runs", "d")])
    write_json(args.out, {"benchmark": "sweep", "table": args.table, "rows": rows, "markdown": table,
                          "argv": vars(args), "extra": extra})


if __name__ == "__main__":
    main()
