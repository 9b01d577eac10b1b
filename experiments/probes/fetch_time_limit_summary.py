"""``python -m experiments.probes.fetch_time_limit_summary DIR …``: what the time limit does to Fetch's learners.

Reads Fetch sweep directories (run without ``--stop-at-success``, so every run trains to its budget) and prints, per
method and pair: runs solved, the first success (k steps), the last evaluation's return, the mean of the last 20,
and the share of evaluations after the first success that still pass (return ≥ 10 in the target class); then each
source's path (Fine-tune seed 0's initial trajectory): the gripper's x per step and the step at which it first
reaches the success face (x ≥ 1.49).
"""

from __future__ import annotations

import json
import sys

import numpy as np

THRESHOLD = 10.0
FACE = 1.49


def run_row(record: dict) -> dict:
    """One run's numbers (see the module docstring)."""
    h = record["history"]
    ret = np.asarray(h["target_return"])
    cls = np.asarray(h["target_class"]).reshape(len(ret), -1)[:, 0]
    ok = (ret >= THRESHOLD) & (cls == record["target_class"][0])
    first = int(np.argmax(ok)) if ok.any() else None
    return {"solved": first is not None, "first_k": None if first is None else round(h["steps"][first] / 1e3, 1),
            "last": round(float(ret[-1]), 2), "last20": round(float(ret[-20:].mean()), 2),
            "held": 0.0 if first is None else round(float(ok[first:].mean()), 2)}


def main(dirs: list[str]) -> None:
    for d in dirs:
        records = [json.loads(line) for line in open(f"{d}/results.jsonl") if line.strip()]
        records = [r for r in records if r.get("method")]
        print(f"== {d}")
        cells: dict = {}
        for r in records:
            cells.setdefault((r["method"], r["pair"]), []).append(run_row(r))
        for (method, pair), rows in sorted(cells.items()):
            col = lambda name: [x[name] for x in rows]  # noqa: E731
            print(f"{method:10s} {pair}: solved {sum(col('solved'))}/{len(rows)}  first k {col('first_k')}  "
                  f"last {col('last')}  last 20 {col('last20')}  held after first {col('held')}")
        for r in records:
            if r["method"] == "finetune" and r["seed"] == 0:
                x = np.asarray(r["trajectories"]["initial"])[:, 0]
                at = int(np.argmax(x >= FACE)) + 1 if (x >= FACE).any() else None
                print(f"source of {r['pair']}: x per step {np.round(x, 3).tolist()}; first x >= {FACE} at step {at}")


if __name__ == "__main__":
    main(sys.argv[1:])
