"""Tables built in parts (``python -m experiments.sweep <table> ... --parts DIR``): a long table run in pieces, on
one machine or several, joined into one table.

``DIR`` is a folder meant to be committed (e.g. ``experiments/results/parts/table3_lunar5``). It holds

* ``part-<UTC time>-<host>.runs.jsonl.gz``: the compact records (:func:`experiments.report.runs.compact`) of the
  runs one sweep process trained, rewritten after every stored record, so a killed or preempted part keeps what it
  finished; beside it ``part-<…>.json``, its manifest (command, commit, host, start, runs);
* ``sources/<digest>/``: the source policies the grid uses (orbax, as in the source cache) and
  ``thresholds/<digest>.json``: its calibrated thresholds. A run id names its source and thresholds by their
  settings, not their contents, so a part made on another machine must start from *these* files: they are copied
  into ``--cache-dir`` before phase 1 (a cache entry of the same name with other contents is refused, exit 2), and
  the sources and thresholds a part trains are copied here after phase 1.

A sweep with ``--parts DIR`` counts every run recorded in ``DIR``'s parts as done (the same run id: the same table,
column, method, seed, budget and everything its key names), trains the others, and reports the joined table: the
paper-style cells and the verdicts over every run, the stage, per-source and figure blocks over the runs trained
in this process (their full histories stay out of git). ``summary.json["parts"]`` lists the parts it joins.
This is also what a preempted cluster job needs: rerun the same command with the same ``--parts`` anywhere.
"""

from __future__ import annotations

import dataclasses
import datetime
import filecmp
import json
import os
import shutil
import socket
import subprocess
from pathlib import Path

from experiments.pipeline.sources import CacheDamaged
from experiments.report import runs as runs_file


class PartsConflict(CacheDamaged):
    """A cache entry and a part's file of the same name differ (another source or threshold under one id): the
    sweep ends with one line, exit 2."""


@dataclasses.dataclass
class Parts:
    """The parts folder of one table build: the runs finished in earlier parts and this process's own part."""

    directory: Path
    #: run id -> compact record, from every earlier part file
    earlier: dict[str, dict]
    #: the manifests of the earlier parts
    manifests: list[dict]
    #: this process's part: file stem, manifest and the compact records it has stored so far
    stem: str
    manifest: dict
    mine: dict[str, dict] = dataclasses.field(default_factory=dict)

    @classmethod
    def open(cls, directory: str | Path, argv: list[str]) -> "Parts":
        """Read ``directory``'s parts (created when missing) and start this process's part."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        earlier, manifests = {}, []
        for path in sorted(directory.glob("part-*.runs.jsonl.gz")):
            for run in runs_file.read_runs(path):
                earlier.setdefault(run["run_id"], run)
            meta = path.with_name(path.name.removesuffix(".runs.jsonl.gz") + ".json")
            if meta.exists():
                manifests.append(json.loads(meta.read_text()))
        now = datetime.datetime.now(datetime.timezone.utc)
        host = socket.gethostname().split(".")[0] or "host"
        stem = f"part-{now:%Y%m%dT%H%M%S}-{host}"
        manifest = {"part": stem, "host": host, "started": now.isoformat(timespec="seconds"),
                    "command": "python -m experiments.sweep " + " ".join(argv), "commit": _commit(), "runs": 0}
        return cls(directory, earlier, manifests, stem, manifest)

    # -- runs --
    def adopt_renames(self, renames: dict[str, str]) -> int:
        """Count an earlier part's run recorded under another id of the same run (``renames``: old id -> the id
        planned now, :attr:`experiments.pipeline.plan.GridPlan.other_ids`: a one-time schema migration, or another
        program padding, :func:`experiments.pipeline.runkey.padding_variants`) as done under the planned id, the
        old id kept as ``renamed_from``; how many."""
        n = 0
        for old, new in renames.items():
            if old in self.earlier and new not in self.earlier:
                self.earlier[new] = {**self.earlier[old], "run_id": new, "renamed_from": old}
                n += 1
        return n

    def done(self, wanted) -> set[str]:
        """The run ids of ``wanted`` that an earlier part recorded."""
        return set(wanted) & set(self.earlier)

    def imported(self, wanted, trained_here: set[str]) -> list[dict]:
        """Compact records of the earlier parts' runs of ``wanted`` that this process did not train itself."""
        return [self.earlier[r] for r in wanted if r in self.earlier and r not in trained_here]

    def record(self, records) -> None:
        """Add this process's stored full records to its part file (rewritten whole, then renamed: a crash leaves
        the old file or the new one)."""
        for r in records:
            if r["run_id"] not in self.earlier:
                self.mine[r["run_id"]] = runs_file.compact(r)
        if not self.mine:
            return
        path = self.directory / f"{self.stem}.runs.jsonl.gz"
        tmp = path.with_name(path.name + ".tmp")
        runs_file.write_runs(tmp, list(self.mine.values()))
        os.replace(tmp, path)
        self.manifest["runs"] = len(self.mine)
        (self.directory / f"{self.stem}.json").write_text(json.dumps(self.manifest, indent=1) + "\n")

    def wrap(self, store) -> "PartStore":
        """``store`` whose finished runs include the earlier parts' and whose appends also go to this part."""
        return PartStore(store, self)

    def summary(self) -> list[dict]:
        """The manifests of every part this table joins (earlier ones, then this process's if it trained any)."""
        return self.manifests + ([self.manifest] if self.mine else [])

    # -- sources and thresholds --
    def import_caches(self, cache: Path, log) -> None:
        """Copy the parts' sources and thresholds into ``cache`` (``PartsConflict`` where an entry differs)."""
        n = 0
        for kind in ("sources", "thresholds"):
            for item in sorted((self.directory / kind).glob("*")):
                target = cache / kind / item.name
                n += _copy_new(item, target, f"{target} differs from the parts' {item}: a run id names its "
                               f"{kind[:-1]} by its settings, so the parts and this cache hold two different ones "
                               f"under one name; move the cache entry away (mv {target} {target}.local) and rerun")
        if n:
            log(f"parts {self.directory}: {n} source(s)/threshold file(s) copied into {cache}")

    def export_caches(self, cache: Path, source_digests, log) -> None:
        """Copy the grid's sources (``source_digests``) and every cached threshold file into the parts folder;
        ``PartsConflict`` where this process's phase 1 replaced one the earlier parts used (their runs and this
        part's would come from two different sources under one name)."""
        n = 0
        items = [cache / "sources" / d for d in sorted(source_digests)] + sorted((cache / "thresholds").glob("*.json"))
        for item in items:
            target = self.directory / item.parent.name / item.name
            if item.exists():
                n += _copy_new(item, target, f"{item} was trained again by this part and differs from the earlier "
                               f"parts' {target}; their runs would mix two sources under one run id: rerun without "
                               f"the cache entry's replacement (the parts' copy is authoritative), or start a new "
                               f"parts folder")
        if n:
            log(f"parts {self.directory}: {n} source(s)/threshold file(s) saved for later parts")


@dataclasses.dataclass
class PartStore:
    """A :class:`~experiments.pipeline.store.ResultStore` seen through the parts: ``finished`` adds the runs of
    earlier parts (they are not trained again), ``append`` also writes this process's part. Everything else is
    the store's."""

    store: object
    parts: Parts

    def finished(self) -> set[str]:
        return self.store.finished() | set(self.parts.earlier)

    def append(self, records) -> None:
        records = list(records)
        self.store.append(records)
        if not getattr(self.store, "read_only", False):  # process 0 writes (the others' stores drop appends)
            self.parts.record(records)

    def __getattr__(self, name):
        return getattr(self.store, name)


def _copy_new(item: Path, target: Path, conflict: str) -> bool:
    """Copy ``item`` (a file or a folder) to ``target`` unless it is there already; ``PartsConflict(conflict)``
    where ``target`` holds other contents. Whether it copied."""
    if target.exists():
        if not _same(item, target):
            raise PartsConflict(conflict)
        return False
    target.parent.mkdir(parents=True, exist_ok=True)
    (shutil.copytree if item.is_dir() else shutil.copy2)(item, target)
    return True


def _same(a: Path, b: Path) -> bool:
    """Whether two files, or two folders file by file, have the same contents."""
    if a.is_file() or b.is_file():
        return a.is_file() and b.is_file() and filecmp.cmp(a, b, shallow=False)
    cmp = filecmp.dircmp(a, b)
    if cmp.left_only or cmp.right_only or cmp.funny_files:
        return False
    _, mismatch, errors = filecmp.cmpfiles(a, b, cmp.common_files, shallow=False)
    return not mismatch and not errors and all(_same(a / d, b / d) for d in cmp.common_dirs)


def _commit() -> str:
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=root)
    return out.stdout.strip() or "unknown"


def adopt(out: Path, directory: Path, cache: Path, command: str, commit: str, log=print) -> Parts:
    """A part made from a sweep that ran without ``--parts``: the records of ``out/results.jsonl`` and the sources
    they name (and every threshold file) from ``cache``, as one part of ``directory``, so that a later sweep with
    ``--parts directory`` continues that table. ``command``/``commit``: what made the records (for the manifest)."""
    from experiments.pipeline.store import ResultStore

    records = ResultStore(Path(out) / "results.jsonl").load()
    parts = Parts.open(directory, [])
    parts.manifest.update(command=command, commit=commit, adopted_from=str(out))
    parts.export_caches(Path(cache), {r["source"].split("/")[0] for r in records if r.get("source")}, log)
    parts.record(records)
    log(f"{parts.directory / parts.stem}: {len(parts.mine)} run(s) of {out} adopted as a part")
    return parts


def main(argv=None) -> None:
    """``python -m experiments.parts OUT PARTS_DIR --cache-dir C --command CMD --commit SHA``: :func:`adopt`."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m experiments.parts", description=adopt.__doc__)
    ap.add_argument("out", type=Path, help="a sweep's --out directory (its results.jsonl)")
    ap.add_argument("parts", type=Path, help="the parts folder to add the part to")
    ap.add_argument("--cache-dir", type=Path, default=Path("results/cache"))
    ap.add_argument("--command", required=True, help="the command that made the records")
    ap.add_argument("--commit", required=True, help="the commit that made them")
    args = ap.parse_args(argv)
    if not (args.out / "results.jsonl").exists():
        ap.error(f"{args.out / 'results.jsonl'} does not exist")
    adopt(args.out, args.parts, args.cache_dir, args.command, args.commit)


if __name__ == "__main__":
    main()
