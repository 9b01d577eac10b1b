"""Which ``Box`` policy should be the default? Source quality and transfer, per policy, from ordinary sweeps.

    python -m experiments.probes.policy_compare                       # runs the sweeps below, then the table
    python -m experiments.probes.policy_compare --summarise-only      # only the table, from sweeps already run

For every task (Navigation 1 size 7, Navigation 2 LL→RL, Fetch L→R) and policy (``--policies``) it runs

    python -m experiments.sweep <table> <column> --methods ours finetune random --seeds 3 --sources 1
        --policy <policy> --stop-at-success --out <root>/<task>-<policy>

and reads back, per cell: the source's deterministic return and its action saturation (fraction of steps pinned at
the bound, stuck more than 2 σ past it, mean σ past the edge; ``experiments.pipeline.sources.policy_check``), the
success
threshold (Navigation 1 calibrates it from three from-scratch runs *with the same policy*, so it also measures the
policy as a learner; Navigation 2 and Fetch use the paper's), each method's successes and mean steps (failures at
the budget), and when Ours' relaxed stage first reached the target class. Writes ``<root>/policy_compare.md`` and
``.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

#: the sweeps it compares the policies on (Navigation 2 with the pick by return it was measured with)
TASKS = {"nav1": ["nav1", "--sizes", "7"], "nav2": ["nav2", "--pairs", "LL-RL", "--source-pick", "return"],
         "fetch": ["fetch", "--pairs", "L-R"]}
POLICIES = ("tanh", "bounded", "capg", "gaussian")
METHODS = ("ours", "finetune", "random")


def sweep_argv(task: str, policy: str, out: Path, seeds: int) -> list[str]:
    return [*TASKS[task], "--methods", *METHODS, "--seeds", str(seeds), "--sources", "1", "--policy", policy,
            "--stop-at-success", "--no-plots", "--out", str(out)]


def summarise_one(out: Path) -> dict | None:
    """The comparison's row of one finished sweep directory (None if it has not finished)."""
    from experiments.report import scoring

    if not (out / "summary.json").exists():
        return None
    summary = json.loads((out / "summary.json").read_text())
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines() if line.strip()]
    records = [r for r in records if r.get("method")]
    src = next(iter(summary.get("sources", {}).values()), [{}])
    src = [src] if isinstance(src, dict) else src  # one source per column (a summary of before --sources)
    check = src[0].get("check") if src else None
    row = {"dir": str(out), "thresholds": summary["thresholds"], "source": check, "cells": {}}
    for m in METHODS:
        c = summary["cells"].get(m, {}).get(summary["columns"][0])
        row["cells"][m] = c
    ours = [r for r in records if r["method"] == "ours"]
    row["relaxed_crossing_k"] = [None if x is None else round(x / 1000, 1)
                                 for x in (scoring.relaxed_crossing(r) for r in ours)]
    row["relaxed_cap_k"] = ours[0]["stage_caps"][0] / 1000 if ours and ours[0].get("stage_caps") else None
    return row


def markdown(rows: dict) -> str:
    lines = ["| task | policy | source return | pinned / stuck (share of steps) | σ past the edge | threshold | "
             "Ours | Fine-tune | Random | Ours' relaxed stage in the target class at (k steps) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for (task, policy), row in rows.items():
        if row is None:
            lines.append(f"| {task} | {policy} | (not run) |||||||")
            continue
        s = row["source"] or {}
        fmt = lambda xs: "/".join(f"{x:.2f}" for x in xs) if xs else "–"  # noqa: E731
        thr = row["thresholds"]
        target_thr = list(thr.values())[-1]
        cells = [row["cells"][m]["text"] if row["cells"][m] else "–" for m in METHODS]
        lines.append(f"| {task} | {policy} | {s.get('return', float('nan')):.1f} | {fmt(s.get('pinned'))} / "
                     f"{fmt(s.get('stuck'))} | {fmt(s.get('excess_sigma'))} | {target_thr:.2f} | "
                     + " | ".join(cells) + f" | {row['relaxed_crossing_k']} of a {row['relaxed_cap_k']} k cap |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m experiments.probes.policy_compare", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", choices=sorted(TASKS), default=list(TASKS))
    ap.add_argument("--policies", nargs="+", choices=POLICIES, default=list(POLICIES))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--root", default="results/policy_compare")
    ap.add_argument("--summarise-only", action="store_true")
    args = ap.parse_args(argv)
    root = Path(args.root)
    rows = {}
    for task in args.tasks:
        for policy in args.policies:
            out = root / f"{task}-{policy}"
            if not args.summarise_only and summarise_one(out) is None:
                from experiments import sweep

                sweep.main(sweep_argv(task, policy, out, args.seeds))
            rows[(task, policy)] = summarise_one(out)
    md = markdown(rows)
    root.mkdir(parents=True, exist_ok=True)
    (root / "policy_compare.md").write_text(md)
    (root / "policy_compare.json").write_text(json.dumps(
        {f"{t}/{p}": r for (t, p), r in rows.items()}, indent=2, default=lambda x: float(np.asarray(x))))
    print(md)


if __name__ == "__main__":
    main()
