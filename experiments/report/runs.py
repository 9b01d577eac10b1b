"""The compact per-run file (``runs.jsonl.gz``): what the survival analysis and its figure need of each run, small
enough to commit beside a snapshot.

A sweep's ``results.jsonl`` holds one record per run (about 140 KB, mostly its per-update history and
trajectories). :func:`compact` keeps, per run, who it is (table, column, method, seed, source, run id), its
outcome as time-to-event data and a learning curve subsampled to at most :data:`CURVE_POINTS` evaluations:

* ``success`` / ``event``: the run reached the success rule. The rule is the tables' own
  (:func:`experiments.report.scoring.steps_to_threshold` on the record's ``threshold`` and ``target_class``; a
  failed run never succeeds), so a compact run and a table cell count alike.
* ``time``: env steps to the first success when ``event``; otherwise the *censoring* time, the env steps the run
  was observed for: ``steps_spent`` for a run the pool stopped (``--stop-at-success`` records it, e.g. a diverged
  run that left early), else the last evaluation's steps for a failed run, else the budget.
* ``diverged``: the run met a non-finite loss (the record's ``failed``); ``class_fraction``: the record's, None
  where the record has none.
* ``curve``: ``steps`` (env steps), ``return`` (target return, None where non-finite) and ``best`` (the running
  best target return over the *full* history, so it is exact at the kept points); floats to 4 significant digits.
  The first evaluation, the last and the first success are always kept.

:func:`write_runs` writes one compact run per line, sorted by run id, gzip with mtime 0: the same records give the
same bytes. :func:`load` reads either file.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import Iterable


from experiments.pipeline.tablespec import column_tag  # noqa: F401  (a column's text: the report reads it here)
from eieo_jax.transfers import COMPACT_KEYS, CURVE_POINTS, curve, round4  # noqa: F401  (public here too)
from experiments.report.scoring import steps_to_threshold

#: the keys of a compact run, in file order (one definition, the library's: eieo_jax.transfers writes them too)
KEYS = COMPACT_KEYS


def success_time(record: dict) -> int | None:
    """Env steps of ``record``'s first success by the tables' rule (:func:`scoring.cell`: a failed run never
    succeeds), None if it never succeeded."""
    if record.get("failed"):
        return None
    return steps_to_threshold(record["history"], record["threshold"], record.get("target_class"))


def censor_time(record: dict) -> int:
    """Env steps a run that did not succeed was observed for (the module docstring)."""
    if record.get("steps_spent") is not None:
        return int(record["steps_spent"])
    if record.get("failed") and record["history"]["steps"]:
        return int(record["history"]["steps"][-1])
    return int(record["budget"])


def compact(record: dict) -> dict:
    """The compact form of one full record of ``results.jsonl`` (keys :data:`KEYS`; the module docstring)."""
    hit = success_time(record)
    return {
        "run_id": record["run_id"], "table": record.get("table"), "column": record["column"],
        "method": record["method"], "seed": int(record["seed"]), "source": record.get("source"),
        "source_index": record.get("source_index"), "budget": int(record["budget"]),
        "threshold": round4(record.get("threshold")), "success": hit is not None, "event": hit is not None,
        "time": int(hit) if hit is not None else censor_time(record), "diverged": bool(record.get("failed")),
        "stopped_early": bool(record.get("stopped_early")), "class_fraction": round4(record.get("class_fraction")),
        "curve": curve(record["history"], hit),
    }


def is_compact(record: dict) -> bool:
    return "event" in record and "history" not in record


def write_runs(path: str | Path, records: Iterable[dict]) -> Path:
    """Write full or compact records to ``path`` (``runs.jsonl.gz``): compact JSON lines sorted by run id, gzip
    with mtime 0 (deterministic bytes)."""
    path = Path(path)
    rows = sorted((r if is_compact(r) else compact(r) for r in records), key=lambda r: r["run_id"])
    text = "".join(json.dumps({k: r.get(k) for k in KEYS}, separators=(",", ":")) + "\n" for r in rows)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as gz:
        gz.write(text.encode())
    return path


def read_runs(path: str | Path) -> list[dict]:
    """The compact runs of a ``runs.jsonl.gz``."""
    with gzip.open(path, "rt") as f:
        return [json.loads(line) for line in f if line.strip()]


def load(path: str | Path) -> list[dict]:
    """Compact runs from a ``runs.jsonl.gz`` or a sweep's ``results.jsonl`` (compacted on the way)."""
    path = Path(path)
    if path.name.endswith(".gz"):
        return read_runs(path)
    with open(path) as f:
        return [compact(json.loads(line)) for line in f if line.strip()]
