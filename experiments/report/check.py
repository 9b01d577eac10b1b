"""Does a committed snapshot reproduce at HEAD? Rerun its command and compare the success counts and means.

    python -m experiments.report.check table2_online            # rerun into results/check/table2_online
    python -m experiments.report.check table1_online --out DIR  # elsewhere (a rerun there resumes)
    python -m experiments.report.check table1_online --compare DIR   # compare a finished sweep, run nothing
    python -m experiments.report.check table2_online --with='--source-pick return'  # a default changed since

The snapshot's ``<name>_summary.json`` holds the command that made it (``command``, written by
``snapshot.py``) and its cells. The rerun runs that command with its own ``--out`` in a child process (sources and
thresholds come from the cache, as for any sweep; the report never imports the sweep above it, issue 44). A cell
reproduces when

* its success count is within ``--successes`` runs of the committed one (default: 2, or 20 % of the runs when
  that is more — seeds are paired across the two runs, but a source trained afresh at HEAD is another source), and
* its mean steps-to-threshold (failures at the budget) do not differ by a two-sided Welch t-test on the two
  cells' summary statistics at ``--alpha`` (0.01; ``scipy.stats.ttest_ind_from_stats``).

Prints one line per cell and a verdict, writes ``<out>/check.json`` and exits 1 when a cell does not reproduce.
The snapshot's commit is printed beside HEAD's, with the files of ``eieo_jax/`` and ``envs/`` changed between them
(a snapshot made before such a change is stale: its numbers need not reproduce).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path

from scipy import stats

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "experiments" / "results"  # the committed snapshots


def load_snapshot(name: str) -> dict:
    path = RESULTS / f"{name}_summary.json"
    if not path.exists():
        known = sorted(p.name.removesuffix("_summary.json") for p in RESULTS.glob("*_summary.json"))
        raise SystemExit(f"no snapshot {name!r} ({path} does not exist); snapshots: {known}")
    snap = json.loads(path.read_text())
    if not snap.get("command"):
        raise SystemExit(f"snapshot {name!r} records no command (made before snapshot.py stored it); regenerate it")
    return snap


def changed_since(commit: str | None) -> list[str]:
    """Files of ``eieo_jax/`` and ``envs/`` that differ between ``commit`` and the working tree."""
    if not commit:
        return ["(the snapshot records no commit)"]
    out = subprocess.run(["git", "diff", "--name-only", commit, "--", "eieo_jax", "envs"], capture_output=True,
                         text=True, cwd=ROOT)
    return out.stdout.split() if out.returncode == 0 else [f"(git diff failed: {out.stderr.strip()})"]


def rerun_argv(command: str, out: Path) -> list[str]:
    """The snapshot's sweep command as argv, with ``--out`` replaced."""
    argv = shlex.split(command)
    if "experiments.sweep" not in argv:
        raise SystemExit(f"the snapshot's command is not a sweep: {command!r}")
    argv = argv[argv.index("experiments.sweep") + 1:]
    if "--out" in argv:
        i = argv.index("--out")
        del argv[i:i + 2]
    return argv + ["--out", str(out)]


def rerun_command(sweep_argv: list[str]) -> list[str]:
    """The child process that reruns the sweep: ``python -m experiments.sweep *sweep_argv`` with this Python, as a
    sweep called from code runs (no persistent XLA cache unless the command names one: ``--no-xla-cache`` added)."""
    named = {a.split("=", 1)[0] for a in sweep_argv} & {"--xla-cache", "--no-xla-cache"}
    return [sys.executable, "-m", "experiments.sweep", *sweep_argv, *([] if named else ["--no-xla-cache"])]


def compare_cells(old: dict, new: dict, successes: int | None, alpha: float) -> list[dict]:
    """One row per (method, column) in the snapshot: the committed and the rerun cell and whether they agree."""
    rows = []
    for method, by_col in old.items():
        for col, a in by_col.items():
            b = new.get(method, {}).get(col)
            row = {"method": method, "column": col, "committed": a.get("text"), "rerun": b.get("text") if b else None}
            if not b or not b.get("n"):
                rows.append({**row, "ok": False, "why": "not in the rerun"})
                continue
            tol = successes if successes is not None else max(2, round(0.2 * a["n"]))
            d_succ = abs(a["successes"] - b["successes"])
            p = 1.0
            if a.get("std_k") is not None and b.get("std_k") is not None and (a["std_k"] > 0 or b["std_k"] > 0):
                p = float(stats.ttest_ind_from_stats(a["mean_k"], a["std_k"], a["n"], b["mean_k"], b["std_k"],
                                                     b["n"], equal_var=False).pvalue)
            elif a.get("mean_k") != b.get("mean_k"):
                p = 0.0 if a.get("std_k") == 0 and b.get("std_k") == 0 else 1.0
            ok = d_succ <= tol and p >= alpha
            why = [] if ok else ([f"successes differ by {d_succ} > {tol}"] * (d_succ > tol)
                                 + [f"means differ (Welch p = {p:.3g} < {alpha})"] * (p < alpha))
            rows.append({**row, "ok": ok, "successes_tolerance": tol, "welch_p": p, "why": "; ".join(why)})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.report.check", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("name", help="snapshot name, e.g. table2_online (experiments/results/<name>_summary.json)")
    ap.add_argument("--out", default=None, help="where the rerun writes (default results/check/<name>)")
    ap.add_argument("--compare", default=None, metavar="DIR", help="compare this finished sweep instead of rerunning")
    ap.add_argument("--successes", type=int, default=None, help="allowed difference in a cell's success count")
    ap.add_argument("--alpha", type=float, default=0.01, help="Welch test level for the means (0.01)")
    ap.add_argument("--with", dest="extra", default="", metavar="OPTIONS",
                    help="sweep options appended to the snapshot's command, for a default that changed since it was "
                         "made (its label says which), e.g. --with='--source-pick return'")
    args = ap.parse_args(argv)
    snap = load_snapshot(args.name)
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                          cwd=ROOT).stdout.strip()
    stale = changed_since(snap.get("commit"))
    print(f"snapshot {args.name}: commit {snap.get('commit')}, HEAD {head}; command: {snap['command']}")
    if stale:
        print(f"  note: eieo_jax/ or envs/ changed since the snapshot's commit ({', '.join(stale[:8])}"
              f"{' …' if len(stale) > 8 else ''}): the snapshot is stale, a mismatch is expected")
    out = Path(args.compare or args.out or ROOT / "results" / "check" / args.name)
    if not args.compare:
        sweep_argv = rerun_argv(snap["command"], out) + shlex.split(args.extra)
        print(f"  rerun: python -m experiments.sweep {shlex.join(sweep_argv)}", flush=True)
        code = subprocess.run(rerun_command(sweep_argv)).returncode  # this directory and environment
        if code:
            raise SystemExit(code)  # the sweep's own error is above
    summary_path = out / "summary.json"
    if not summary_path.exists():
        raise SystemExit(f"{summary_path} does not exist: the sweep did not finish")
    new = json.loads(summary_path.read_text())
    rows = compare_cells(snap["cells"], new["cells"], args.successes, args.alpha)
    width = max(len(r["method"]) for r in rows)
    for r in rows:
        mark = "ok  " if r["ok"] else "DIFF"
        print(f"  {mark} {r['method']:<{width}} {r['column']:>8}  committed {r['committed']:<24} rerun "
              f"{r['rerun']}" + (f"   ({r['why']})" if r["why"] else ""))
    bad = [r for r in rows if not r["ok"]]
    verdict = "reproduces" if not bad else f"does NOT reproduce ({len(bad)} of {len(rows)} cells differ)"
    print(f"snapshot {args.name} {verdict} at {head}")
    (out / "check.json").write_text(json.dumps({"snapshot": args.name, "snapshot_commit": snap.get("commit"),
                                                "head": head, "stale_files": stale, "rows": rows,
                                                "reproduces": not bad}, indent=2))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
