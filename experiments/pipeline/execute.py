"""The sweep's execution: :func:`run_table` takes one table from the resolved settings through
:func:`~experiments.pipeline.plan.prepare`, :func:`~experiments.pipeline.plan.plan_grid` and :func:`run_grid` (fixed
batches, or pools with ``--stop-at-success``; records appended as runs finish), then hands the records up
(:class:`Finished`) to the caller's report step. :mod:`experiments.sweep` parses the command line, sets the host
devices, then imports this module (JAX starts here, once), and passes its report step
(:func:`experiments.sweep.report_table`: :func:`experiments.report.summary.report`, the wall time and the all-in
:func:`throughput`). Records go up, the report never comes down (issue 44): nothing here imports the report.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable

import jax

from eieo_jax.tracking import open_tracker
from experiments.pipeline import autobarrier
from experiments.pipeline.plan import GridPlan, Prepared, Settings, plan_grid, prepare, resolve
from experiments.pipeline.pool import compile_pool_programs, pool_size, run_pool
from experiments.pipeline.runkey import migrate_records
from experiments.pipeline.runner import Group, run_group, split_batches
from experiments.pipeline.sources import CacheDamaged
from experiments.pipeline.store import Locked, NoSpace, OutLock, ResultStore, no_space

_STOP = {"requested": False}


def request_stop(signum=None, frame=None) -> None:
    """SIGTERM's handler (:func:`experiments.sweep.main` installs it): ask the sweep to stop at its next log line
    (after every chunk), which raises ``KeyboardInterrupt`` there. It does not raise itself: Python runs a handler
    at the main thread's next bytecode, which can be a callback from native code (an XLA compile), and an exception
    raised there is swallowed with an "Exception ignored" traceback while the sweep runs on (seen in CI)."""
    _STOP["requested"] = True


@dataclasses.dataclass
class Finished:
    """One table's grid once it has run, as process 0 hands it up to the report step (:func:`run_table`'s
    ``report``): the command line's values, the table, the resolved settings, phase 1's results, the plan, the
    result store (every record of the grid in it), its run ids recorded before the grid started (not trained
    here), the sweep's start (``time.perf_counter``), its log (stderr and ``sweep.log``) and the parts, if any."""

    args: Any
    tdef: Any
    settings: Settings
    prep: Prepared
    plan: GridPlan
    store: Any
    before: set
    t_start: float
    log: Callable[[str], None]
    parts: Any = None


def run_table(args, tdef, parts=None, report: Callable[[Finished], dict] | None = None) -> dict | Finished:
    """The whole sweep of one table: :func:`prepare` (sources, thresholds), :func:`plan_grid`, :func:`run_grid`,
    then ``report`` on the :class:`Finished` grid (process 0, with the output directory still locked and a full
    disk still one line), whose dict it returns (None: the :class:`Finished` itself, unreported). ``parts``: an
    :class:`experiments.parts.Parts` (``--parts DIR``): its sources and thresholds seed the cache, its finished runs
    are not trained again, and this process's runs are added to it."""
    t_start = time.perf_counter()
    s = resolve(args, tdef)
    s.out.mkdir(parents=True, exist_ok=True)



    lock = OutLock(s.out)
    if jax.process_index() == 0:  # the process that writes the records holds the lock
        try:
            lock.acquire()
        except Locked as e:
            print(f"error: {e}", file=sys.stderr)
            raise SystemExit(2) from None
        why = _unappendable(s.out / "results.jsonl")
        if why:
            lock.release()
            print(f"error: {why}; make it writable or give another --out (nothing was trained)", file=sys.stderr)
            raise SystemExit(2)

    try:
        return _run_table(args, tdef, s, t_start, parts, report)
    except CacheDamaged as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    except Exception as e:  # a full disk anywhere (records, checkpoints, caches, the log) ends in one line
        if not no_space(e):
            raise
        if not isinstance(e, NoSpace):
            where = getattr(e, "filename", None) or f"under {s.out} or {s.cache}"
            e = NoSpace(where)
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(1) from None
    finally:
        lock.release()


def throughput(records: list[dict], before: set, source_steps: int, wall_s: float) -> dict:
    """The sweep's all-in throughput: env steps this process trained (its new runs' steps spent, plus the source
    candidates and calibration runs of phase 1) over the whole wall time (planning, compiles, evaluation, figures
    and the report included). ``before``: the run ids already finished when the grid started (not trained here)."""
    runs = [r for r in records if r["run_id"] not in before]
    run_steps = sum(_spent(r) for r in runs)
    total = run_steps + int(source_steps)
    return {"runs_trained": len(runs), "run_steps": run_steps, "source_steps": int(source_steps),
            "env_steps": total, "wall_s": wall_s, "steps_per_s": total / wall_s if wall_s > 0 else None}


def throughput_line(t: dict) -> str:
    rate = f"{t['steps_per_s']:,.0f}" if t["steps_per_s"] else "n/a"
    return (f"throughput (all-in): {t['env_steps']:,} env steps trained ({t['runs_trained']} runs: "
            f"{t['run_steps']:,}; sources and calibration: {t['source_steps']:,}) in {t['wall_s']:.0f} s of wall "
            f"time = {rate} env steps/s, compiles, evaluation and the report included")


def _spent(record: dict) -> int:
    """Env steps one record's run trained: where it stopped, else the end of its history, else its budget."""
    if record.get("steps_spent") is not None:
        return int(record["steps_spent"])
    steps = record.get("history", {}).get("steps") or []
    return int(steps[-1]) if steps else int(record["budget"])


def _unappendable(path: Path) -> str:
    """Why the records cannot be appended to ``path`` ("" if they can), checked before any training."""
    try:
        with path.open("a"):
            pass
    except OSError as e:
        return f"cannot append to {path} ({e.strerror or type(e).__name__})"
    return ""


def _run_table(args, tdef, s: Settings, t_start: float, parts=None, report=None) -> dict | Finished:

    logfile = (s.out / "sweep.log").open("a")
    rank = jax.process_index()

    def log(msg: str) -> None:
        if _STOP["requested"]:
            raise KeyboardInterrupt
        if rank:  # another process of a multi-process sweep: process 0 keeps the log
            print(f"[process {rank}] {msg}", file=sys.stderr, flush=True)
            return
        print(msg, file=sys.stderr, flush=True)
        logfile.write(msg + "\n")
        logfile.flush()

    crash = {"left": args.crash_after_chunks}
    period = tdef.eval_period()
    trained = s.budget // period * period
    budget = f"budget {s.budget}" + (f" ({trained} trained per run: whole evaluation periods of {period} env steps)"
                                     if trained != s.budget else "")
    log(f"== sweep {tdef.name} ({s.protocol} protocol): columns {[tdef.column_label(c) for c in s.columns]}, "
        f"methods {s.methods}, {s.seeds} seeds, {budget}, {jax.device_count()} device(s), out {s.out}")
    if parts is not None:
        parts.import_caches(s.cache, log)
    prep = prepare(s, tdef, log, crash)
    plan = plan_grid(s, tdef, prep)
    if parts is not None and rank == 0:
        used = {m["source"].split("/")[0] for m in plan.metas().values() if m.get("source")}
        parts.export_caches(s.cache, used, log)

    store = ResultStore(s.out / "results.jsonl", read_only=rank > 0)
    n_done = len(store.load())
    if store.torn:
        log(f"WARNING {store.path}: skipped {len(store.torn)} torn or non-record line(s) (line {store.torn}; a crash "
            f"mid-write, or JSON that is not a record): those runs are redone; {n_done} records kept")
    migrate_store(store, plan.other_ids, log)
    reuse_records(store, [Path(d) for d in args.reuse], plan.wanted, log, plan.other_ids, expected=plan.metas())
    if parts is not None:
        renamed = parts.adopt_renames(plan.other_ids)
        done = parts.done(plan.wanted)
        log(f"parts {parts.directory}: {len(done)} of {len(plan.wanted)} runs recorded by earlier parts "
            f"({len(parts.manifests)} part(s)" + (f"; {renamed} of them under another id of the same run: another "
                                                 f"program padding or an older schema" if renamed else "") +
            f"); training the others, this process's part is {parts.stem}")
        store = parts.wrap(store)
    before = store.finished()
    run_grid(s, tdef, plan, store, log, crash, prep.base)
    if rank:  # process 0 writes the records, the table and the figures
        return {"process": rank, "n_records": len(store.load())}
    done = Finished(args=args, tdef=tdef, settings=s, prep=prep, plan=plan, store=store, before=before,
                    t_start=t_start, log=log, parts=parts)
    return report(done) if report is not None else done


def migrate_store(store, renames: dict, log) -> int:
    """The one-time migration of a result store from schemas 1 and 2 (:mod:`experiments.pipeline.runkey`): its
    records found under their old run ids get their new ones, where the run's method is defined as it was then
    (the store is rewritten once; the old id is kept as ``renamed_from``)."""

    records, n = migrate_records(store.load(), renames)
    if n:
        store.rewrite(records)
        log(f"{store.path}: {n} record(s) renamed from their schema-1 or schema-2 run ids")
    return n


def reuse_records(store, dirs: list, wanted: list, log, renames: dict | None = None,
                  expected: dict | None = None) -> int:
    """Copy into ``store`` the records of ``dirs``' stores whose run ids this sweep wants and has not recorded
    (a run id pins every input of the run, so the record is the one this sweep would compute); a record under
    its schema-1 or schema-2 id (``renames``) is copied under its new one.

    ``expected``: run id -> the metadata this sweep gives that run (``GridPlan.metas``). Each candidate record is
    checked against it first (:func:`reuse_mismatch`: its stored run key must digest to its id and equal this
    sweep's, its identity fields must be this sweep's) and refused with a log line naming the field otherwise.
    What a record reports (steps, returns) cannot be checked: the directories are trusted for that."""

    have, want = store.finished(), set(wanted)
    copied, refused = [], []
    for d in dirs:
        for r in migrate_records(ResultStore(d / "results.jsonl").load(), renames or {})[0]:
            if r["run_id"] in want and r["run_id"] not in have:
                why = reuse_mismatch(r, expected[r["run_id"]]) if expected and r["run_id"] in expected else None
                if why:
                    refused.append(f"{d}: {r['run_id']} ({why})")
                    continue
                copied.append({**r, "reused_from": str(d)})
                have.add(r["run_id"])
    for line in refused[:5]:
        log(f"WARNING --reuse refused {line}: that run is trained here")
    if len(refused) > 5:
        log(f"WARNING --reuse refused {len(refused) - 5} more record(s) the same way")
    if copied:
        store.append(copied)
        log(f"reused {len(copied)} finished run(s) from {[str(d) for d in dirs]}")
    return len(copied)


#: the metadata a reused record must share with the run this sweep plans under its id (what a record says of
#: its own identity; its results are not among them)
REUSE_FIELDS = ("table", "column", "method", "seed", "threshold", "target_class", "success_rule", "protocol",
                "stage_thresholds", "stage_caps", "count_thresholds", "source", "source_index")


def reuse_mismatch(record: dict, meta: dict) -> str | None:
    """Why ``record`` is not the run this sweep plans under its id (``meta``: that run's metadata), None if it is.

    A record written since run keys were stored (``run_key``) must carry a key whose digest is its id's last part
    (the id is this sweep's, so the key is then this sweep's key for the run: what it trained is what this sweep
    would train); every record (older ones have no key) must agree with ``meta`` on :data:`REUSE_FIELDS`, what
    the run key does not name (the success threshold) included."""
    from experiments.pipeline import runkey

    key = record.get("run_key")
    if key is not None and (not isinstance(key, dict) or runkey.digest(key) != record["run_id"].rsplit("/", 1)[-1]):
        return "its stored run key does not digest to its id"
    for field in REUSE_FIELDS:
        if field in meta and _as_json(record.get(field)) != _as_json(meta[field]):
            return f"its {field} {record.get(field)!r} is not this sweep's {meta[field]!r}"
    return None


def _as_json(x):
    """``x`` as a record holds it once written and read back (tuples as lists, NumPy scalars as numbers)."""
    from experiments.pipeline.store import _jsonable

    return json.loads(json.dumps(x, default=_jsonable))


def run_grid(s: Settings, tdef, plan: GridPlan, store, log, crash, base) -> None:
    """Run every group in fixed batches (finished runs skipped, records appended after each batch); ``base``:
    phase 1's base ``PPOConfig`` (the two-phase auto-barrier runs build their programs from it)."""

    finished = store.finished()
    skipped = len(set(plan.wanted) & finished)
    if skipped:
        log(f"resuming: {skipped} of {len(plan.wanted)} runs already recorded in {store.path}")
    # process 0 writes the event files (the others' records are gathered to it)
    with open_tracker(f"tensorboard:{s.tracking}" if s.tracking and jax.process_index() == 0 else None) as tracker:
        _run_groups(s, plan, store, log, crash, finished, tracker)
    if plan.auto_specs and not all(p.run_id in finished for p in plan.auto_specs):
        records = autobarrier.run(tdef, plan.auto_specs, base, s.out, s.chunk, log, crash, s.max_batch)
        store.append([r for r in records if r["run_id"] not in finished])


def _run_groups(s: Settings, plan: GridPlan, store, log, crash, finished: set, tracker) -> None:
    """Every group of ``plan``: pools (``--stop-at-success``) or fixed batches; ``tracker``: None or an open
    :class:`eieo_jax.tracking.Tracker` every evaluation goes to."""
    n_dev = jax.device_count()
    if s.stop_at_success:  # one pool per program: each record is stored as its run leaves
        # the whole program with its recorded runs skipped, so a killed pool resumes its in-progress runs
        pools = [Group(gname, trainer, specs) for gname, (trainer, specs) in plan.groups.items()
                 if any(sp.run_id not in finished for sp in specs)]
        for group, compiled in _compiled_ahead(pools, s, finished, log):
            run_pool(group, slots=s.max_batch, ckpt_dir=s.out / "checkpoints", chunk_updates=s.chunk, log=log,
                     crash_after_chunks=crash, on_record=lambda r: store.append([r]), skip=finished,
                     ckpt_every_s=s.ckpt_every, compiled=compiled, tracker=tracker)
    else:
        for gname, (trainer, specs) in plan.groups.items():
            # Fixed batches over the *whole* group (finished runs included) keep every batch's composition, and so its
            # results, the same across reruns; batches of at most --max-batch runs run faster than one huge batch.
            batches, size = split_batches(specs, s.max_batch, n_dev)
            for i, batch in enumerate(batches):
                if all(sp.run_id in finished for sp in batch):
                    continue
                name = gname if len(batches) == 1 else f"{gname}-{i + 1}of{len(batches)}"
                run_group(Group(name, trainer, batch), ckpt_dir=s.out / "checkpoints", chunk_updates=s.chunk,
                          log=log, crash_after_chunks=crash, pad_to=size, ckpt_every_s=s.ckpt_every,
                          on_records=lambda recs: store.append([r for r in recs if r["run_id"] not in finished]),
                          tracker=tracker)


def _compiled_ahead(pools: list, s: Settings, finished, log):
    """Yield ``(group, PoolPrograms or None)`` for each pool in turn; with ``s.compile_ahead``, compiling the
    *next* pool's programs in a background thread while the current one trains (worth it where the compute leaves
    host cores idle: an accelerator, or many cores; not on this 2-core CPU, where a compile already keeps ~1.5
    cores busy). A failed background compile is logged and the pool compiles its own."""

    if not s.compile_ahead:
        yield from ((group, None) for group in pools)
        return
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="compile-ahead") as ex:
        def submit(k):
            return ex.submit(compile_pool_programs, pools[k], pool_size(pools[k], s.max_batch, finished), s.chunk)

        ahead = {1: submit(1)} if len(pools) > 1 else {}  # beside the first pool's own compile
        for k, group in enumerate(pools):
            compiled = None
            if k in ahead:
                try:
                    compiled = ahead.pop(k).result()
                except Exception as e:  # noqa: BLE001  the pool compiles its own
                    log(f"[{group.name}] compiling ahead failed ({type(e).__name__}: {e}); compiling in place")
            if k + 1 < len(pools) and k + 1 not in ahead:
                ahead[k + 1] = submit(k + 1)
            yield group, compiled
