"""Evidence for the online stage rule's defaults: Ours under several plateau windows, deltas and rollback
settings, on the hardest Table 2 pair (LL→LR) and Table 1's size 7, few seeds.

    python -m experiments.probes.stage_rule_probe [--seeds 4] [--out results/stage_rule_probe]

Every setting is one ``experiments.sweep`` invocation (the rule is traced, so they reuse one compiled program per
table); the script prints a Markdown table of success counts and mean steps (failures count as the budget) and
writes it with a JSON summary to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from experiments.pipeline.hostdevices import use_host_devices

#: (name, sweep options) — the default is W 20, δ 1 %, no rollback, the relaxed stage must leave the source class
SETTINGS = (
    ("W 5", ["--plateau-window", "5"]),
    ("W 20, rollback 10 × 25 %, relaxed stage by return alone", ["--rollback-window", "10", "--relax-gate", "none"]),
    ("W 20, relaxed stage by return alone", ["--relax-gate", "none"]),
    ("W 20, rollback 10 × 25 %", ["--rollback-window", "10"]),
    ("W 20 (default)", []),
    ("W 50", ["--plateau-window", "50"]),
    ("W 20, δ 5 %", ["--plateau-delta", "0.05"]),
    ("W 20, watching the target", ["--plateau-watch", "stage+target"]),
    ("relaxed plateau gated by class and threshold", []),
    ("gated relaxed plateau, no rollback", ["--rollback-window", "0"]),
    ("W 50, watching the target", ["--plateau-watch", "stage+target", "--plateau-window", "50"]),
    ("W 20, δ 0.3 %", ["--plateau-delta", "0.003"]),
    ("W 20, δ 0.1 %", ["--plateau-delta", "0.001"]),
    ("W 50, δ 0.1 %", ["--plateau-window", "50", "--plateau-delta", "0.001"]),
    ("threshold only (earlier rule)", ["--protocol", "threshold"]),
)
TASKS = (
    ("nav2 LL→LR", ["nav2", "--pairs", "LL-LR", "--source-pick", "return", "--methods", "ours-backward",
                    "ours-reward"]),
    ("nav1 size 7", ["nav1", "--sizes", "7", "--methods", "ours"]),
)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m experiments.probes.stage_rule_probe", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--out", default="results/stage_rule_probe")
    ap.add_argument("--cache-dir", default="results/cache")
    ap.add_argument("--tasks", nargs="+", default=[t for t, _ in TASKS], choices=[t for t, _ in TASKS])
    ap.add_argument("--settings", nargs="+", default=None, help="names of SETTINGS to run (default: all)")
    args = ap.parse_args(argv)
    use_host_devices()
    from experiments import sweep

    out = Path(args.out)
    rows = []
    for task, task_args in TASKS:
        if task not in args.tasks:
            continue
        for name, extra in SETTINGS:
            if args.settings and name not in args.settings:
                continue
            d = out / f"{task.split()[0]}-{SETTINGS.index((name, extra))}"
            summary = sweep.main(task_args + extra + ["--seeds", str(args.seeds), "--out", str(d), "--cache-dir",
                                                      args.cache_dir, "--no-plots"])
            for m, by_col in summary["cells"].items():
                for c, cell in by_col.items():
                    rows.append({"task": task, "setting": name, "method": m, **cell})
                    print(f"{task} | {name} | {m} | {cell['text']}", file=sys.stderr, flush=True)
    lines = ["| task | setting | method | steps ×1000 (successes) |", "|---|---|---|---|"]
    lines += [f"| {r['task']} | {r['setting']} | {r['method']} | {r['text']} |" for r in rows]
    md = "\n".join(lines) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "probe.md").write_text(md)
    (out / "probe.json").write_text(json.dumps(rows, indent=2))
    print(md)
    return {"rows": rows}


if __name__ == "__main__":
    main()
