"""The paper's appendix table of regularisers (Cobbe et al.): a deeper network (4×64), dropout 0.5 and an entropy
bonus 0.05 beside Ours, PNN, L²-SP, BSS, Fine-tune and Random, on Lunar Lander (both directions) and Navigation 1
size 7, 5 seeds: ``python -m experiments.sweep regularisers``.

It is two ordinary sweeps (``lunar`` and ``nav1 --sizes 7``, each with the nine methods, into
``<out>/lunar`` and ``<out>/nav1``; reruns skip finished runs, and the lunar part reuses the identical runs of a
finished Table 3 sweep, ``--reuse-lunar results/lunar``) and one merged table (``<out>/table.md``) with the
columns L→R, R→L and size 7. The paper gives no numbers for it in the summary we have, so there is no paper column.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

METHODS = ("ours", "pnn", "l2sp", "bss", "finetune", "random", "deeper", "dropout", "entropy")
SEEDS = 5
#: (table, its columns, whether a finished table's identical runs are reused: --reuse-lunar)
PARTS = (("lunar", ["--pairs", "L-R", "R-L"], True), ("nav1", ["--sizes", "7"], False))


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="python -m experiments.sweep regularisers", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=SEEDS)
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    ap.add_argument("--out", default="results/regularisers")
    ap.add_argument("--quick", action="store_true", help="tiny budgets for smoke tests (not a result)")
    ap.add_argument("--parts", nargs="+", choices=[p for p, *_ in PARTS], default=[p for p, *_ in PARTS])
    ap.add_argument("--max-batch", type=int, default=None)
    ap.add_argument("--reuse-lunar", default="results/lunar",
                    help="a Table 3 result directory whose identical runs (seeds < --seeds) are reused")
    args, rest = ap.parse_known_args(argv)
    if args.seeds < 1:
        ap.error(f"--seeds must be >= 1, got {args.seeds}")
    return args, rest


def main(argv, run_part) -> dict:
    """The composite's sweeps and its merged table. ``run_part(argv) -> summary``: one table's sweep
    (``experiments.sweep.main``, which calls this; the composite does not import the sweep)."""
    args, rest = parse_args(argv)
    out = Path(args.out)
    summaries = {}
    for table, cols, reuses in PARTS:
        if table not in args.parts:
            continue
        part = [table, *cols, "--methods", *args.methods, "--seeds", str(args.seeds), "--out", str(out / table),
                *(["--quick"] if args.quick else []),
                *(["--max-batch", str(args.max_batch)] if args.max_batch else []),
                *(["--reuse", args.reuse_lunar] if reuses and args.reuse_lunar else []), *rest]
        summaries[table] = run_part(part)
    md = merged_markdown(summaries, args.methods)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(md)
    (out / "summary.json").write_text(json.dumps({"parts": summaries, "methods": args.methods}, indent=2,
                                                 default=str))
    print(md, flush=True)
    return {"parts": summaries}


def merged_markdown(summaries: dict, methods) -> str:
    """One Markdown table: a row per method, a column per (table, column), cells as the parts' tables print."""
    cols = [(t, c) for t, s in summaries.items() for c in s["columns"]]
    head = "| method | " + " | ".join(f"{t} {c}" for t, c in cols) + " |"
    lines = ["**Regularisers (appendix)** — steps ×1000 to the threshold as each part's table prints them", "", head,
             "|---" * (len(cols) + 1) + "|"]
    for m in methods:
        cells = [(summaries[t]["cells"].get(m, {}).get(c) or {}).get("text", "–") for t, c in cols]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
