"""Run pools: early stop at success, a queued run taking each freed slot (``sweep --stop-at-success``).

:func:`run_pool` trains every run of a :class:`~experiments.pipeline.runner.Group` in a fixed number of vmapped slots.
Between
chunks a run that has succeeded (``solved_at`` set) or failed leaves, as does one that has spent its budget, and the
next queued run takes its slot, so no compute is spent on a run after its first success. Each run's maths is the
same as in :func:`~experiments.pipeline.runner.run_group` (runs never interact under ``vmap``, and a run computes the
same
chunks whenever it starts). The pool's state is the slot batch's ``TrainState`` plus a :class:`PoolBook` (which run
sits where, the histories, the finished runs' final states), checkpointed together through orbax.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any, Callable, Collection

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec as P

from eieo_jax.tracking import Tracker, check_tracker, log_history
from experiments.pipeline.runner import (Group, GroupResult, Interrupted, _chunk_size, _pad, _programs, _record,
                                         _trajectories, _with_fallback, multi_process, restore_or_discard, run_mesh)
from experiments.pipeline.store import Checkpoint, from_raw, to_raw
from experiments.pipeline.timing import Timer


@dataclasses.dataclass(frozen=True)
class PoolPrograms:
    """A pool's chunk programs compiled ahead for one slot count (:func:`compile_pool_programs`)."""

    size: int
    init: Any  # jax.stages.Compiled: (keys, runs) -> (state, first record)
    updates: Any  # jax.stages.Compiled: (state, runs) -> (state, records)
    seconds: float


def pool_size(group: Group, slots: int | None, skip: Collection[str] = ()) -> int:
    """The slot count :func:`run_pool` starts a fresh pool of ``group`` with."""
    n_todo = sum(spec.run_id not in set(skip) for spec in group.specs)
    n_dev = jax.device_count()
    return -(-min(max(1, slots or n_todo), max(1, n_todo)) // n_dev) * n_dev


def compile_pool_programs(group: Group, size: int, chunk_updates: int = 100) -> PoolPrograms:
    """Lower and compile ``group``'s pool programs (``init`` and one chunk of ``updates``) for ``size`` slots from
    abstract shapes, without running anything (``sweep --compile-ahead`` does this for the next program in a
    background thread while the current one trains)."""
    trainer, cfg = group.trainer, group.trainer.config
    every = cfg.eval_every
    chunk = _chunk_size(cfg.n_evals, max(1, chunk_updates // every))
    init, updates = _programs(trainer, chunk * every)
    sharding = NamedSharding(run_mesh(), P("runs"))
    batched = lambda x: jax.ShapeDtypeStruct((size,) + tuple(np.shape(x)), x.dtype, sharding=sharding)  # noqa: E731
    keys, runs = batched(group.specs[0].key), jax.tree.map(batched, group.specs[0].run)
    with Timer() as t:
        init_c = init.lower(keys, runs).compile()
        state, _ = jax.eval_shape(init, keys, runs)
        state = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), state)
        updates_c = updates.lower(state, runs).compile()
    return PoolPrograms(size, init_c, updates_c, t.seconds)


@dataclasses.dataclass
class PoolBook:
    """Everything the pool needs to resume, all fixed shapes (NumPy, on the host; checkpointed as a dict).

    slot_run: i32[size] the run in each slot (an index in program order; −1: free). slot_chunks: i32[size] chunks
    that run has trained. next_run: i32[] the next run to hand over. hist: ``UpdateRecord`` ``[n_runs, length]``
    and hist_len: i32[n_runs] each run's history so far. finals: each finished run's final ``TrainState`` (raw:
    PRNG keys as key data) ``[n_runs]``. finished, emitted: bool[n_runs] the run has left; its record was handed
    over."""

    slot_run: np.ndarray
    slot_chunks: np.ndarray
    next_run: np.ndarray
    hist: Any
    hist_len: np.ndarray
    finals: Any
    finished: np.ndarray
    emitted: np.ndarray

    def as_tree(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def write_history(self, r: int, recs) -> None:
        """Append ``recs`` (records ``[n, ...]``) to run ``r``'s history."""
        n = jax.tree.leaves(recs)[0].shape[0]
        start = int(self.hist_len[r])

        def put(buf, x):
            buf[r, start:start + n] = x
            return buf

        self.hist = jax.tree.map(put, self.hist, recs)
        self.hist_len[r] = start + n

    def busy(self) -> np.ndarray:
        """The slots that hold a run."""
        return np.nonzero(self.slot_run >= 0)[0]


class Pool:
    """One pool's state between chunks: the slot batch (``state`` on the devices; ``slot_keys``, ``slot_runs`` on
    the host), the :class:`PoolBook`, the compiled programs by slot count, and the timing the shrink rule reads.
    :func:`run_pool` documents the behaviour; each method here is one step of its loop."""

    def __init__(self, group: Group, size: int, skipped: np.ndarray, ckpt: Checkpoint | None, sizes: dict,
                 chunk_updates: int, log: Callable[[str], None], compiled: PoolPrograms | None,
                 tracker: Tracker | None = None):
        cfg = group.trainer.config
        self.tracker = tracker
        self.group, self.size, self.skipped, self.ckpt, self.sizes, self.log = group, size, skipped, ckpt, sizes, log
        self.n_runs = len(group.specs)
        self.queue = [r for r in range(self.n_runs) if not skipped[r]]  # in the program's order
        self.all_keys = jnp.stack([s.key for s in group.specs])
        self.all_runs = jax.tree.map(lambda *x: np.stack([np.asarray(a) for a in x]), *[s.run for s in group.specs])
        self.sharding = NamedSharding(run_mesh(), P("runs"))
        self.chunk = _chunk_size(cfg.n_evals, max(1, chunk_updates // cfg.eval_every))
        self.n_chunks = cfg.n_evals // self.chunk
        self.init, self.updates = _programs(group.trainer, self.chunk * cfg.eval_every)
        self.program = {}  # slot count -> compiled chunk program
        self.compile_s = None
        if compiled is not None and compiled.size == size:
            self.program[size] = compiled.updates
            self.init = _with_fallback(compiled.init, self.init)
            self.compile_s = compiled.seconds
            log(f"[{group.name}] programs for {size} slots compiled ahead ({compiled.seconds:.0f}s, in the "
                f"background)")
        self.records, self.chunk_s, self.chunks_here, self.chunks_run = {}, [], 0, 0

    def next_queued(self, start: int) -> int:
        return next((r for r in range(start, self.n_runs) if not self.skipped[r]), self.n_runs)

    def on_device(self, keys, runs):
        return jax.device_put((from_raw(keys, self.all_keys[:self.size]), runs), self.sharding)

    def start(self) -> None:
        """Fill the slots with the first queued runs and evaluate them, or resume from the checkpoint."""
        first_runs = self.queue[:self.size]
        self.slot_keys = to_raw(_pad(self.all_keys[np.asarray(first_runs)], self.size))
        self.slot_runs = jax.tree.map(lambda x: np.array(_pad(x[np.asarray(first_runs)], self.size)), self.all_runs)
        self.t0 = time.perf_counter()
        state, first = self.init(*self.on_device(self.slot_keys, self.slot_runs))
        host = to_raw(state)
        length = self.n_chunks * self.chunk + 1
        self.book = PoolBook(
            slot_run=np.asarray(first_runs + [-1] * (self.size - len(first_runs)), np.int32),
            slot_chunks=np.zeros(self.size, np.int32),
            next_run=np.asarray(self.next_queued(first_runs[-1] + 1), np.int32),
            hist=jax.tree.map(lambda x: np.zeros((self.n_runs, length) + np.shape(x)[1:], np.asarray(x).dtype),
                              first),
            hist_len=np.zeros(self.n_runs, np.int32),
            finals=jax.tree.map(lambda x: np.zeros((self.n_runs,) + x.shape[1:], x.dtype), host),
            finished=np.zeros(self.n_runs, bool), emitted=np.zeros(self.n_runs, bool))
        for s, r in enumerate(self.book.slot_run):
            if r >= 0:
                self.book.write_history(r, jax.tree.map(lambda x: np.asarray(x)[s:s + 1], first))
        ckpt = self.ckpt
        restored = (restore_or_discard(ckpt, (host, self.book.as_tree()), self.log, self.group.name)
                    if ckpt is not None and ckpt.exists() else None)
        if restored is not None:
            _, (host, tree) = restored
            host, self.book = to_raw(host), PoolBook(**tree)
            for s, r in enumerate(self.book.slot_run):  # the slots' runs as they were
                if r >= 0:
                    self.slot_keys[s] = to_raw(self.all_keys[r])
                    self.slot_runs = _set_slot(self.slot_runs, s, self.all_runs, r)
            self.chunks_run = ckpt.latest_step() or 0
            self.log(f"[{self.group.name}] resumed pool from {ckpt.directory.name}: {int(self.book.finished.sum())} "
                     f"of {self.n_runs} runs done")
        else:
            self.track(self.book.busy(), first, evaluation=True)
        # recorded elsewhere: never handed over again (one that sat in a slot when the pool stopped trains on until
        # it leaves, unrecorded)
        self.book.finished |= self.skipped
        self.book.emitted |= self.skipped
        self.state = jax.device_put(from_raw(host, state), self.sharding)
        _, self.runs_dev = self.on_device(self.slot_keys, self.slot_runs)
        self.t_start = self.last_save = time.perf_counter()

    def train_chunk(self) -> None:
        """One chunk of every slot (compiling the program for this slot count first when needed); the busy slots'
        records go to their runs' histories."""
        size, name = self.size, self.group.name
        if size not in self.program:
            with Timer() as tc:
                self.program[size] = self.updates.lower(self.state, self.runs_dev).compile()
            self.compile_s = tc.seconds
        with Timer() as tk:
            try:
                self.state, recs = self.program[size](self.state, self.runs_dev)
            except (TypeError, ValueError) as e:  # a program compiled ahead for other shardings or layouts
                self.log(f"[{name}] the program compiled ahead refused its arguments ({type(e).__name__}); "
                         f"compiling in place")
                self.program[size] = self.updates.lower(self.state, self.runs_dev).compile()
                self.state, recs = self.program[size](self.state, self.runs_dev)
            recs = jax.tree.map(np.asarray, recs)
        self.chunk_s.append(tk.seconds)
        self.chunks_run += 1
        self.chunks_here += 1
        active = self.book.busy()
        self.track(active, recs)
        for s in active:
            self.book.write_history(int(self.book.slot_run[s]), jax.tree.map(lambda x: x[s], recs))
        self.book.slot_chunks[active] += 1

    def leave_and_refill(self) -> None:
        """Runs that succeeded, failed or spent their budget leave (their final state to the book); queued runs
        take their slots and are evaluated (one ``init`` of the whole slot batch, the new slots' part kept)."""
        book = self.book
        solved, failed = np.asarray(self.state.solved_at) >= 0, np.asarray(self.state.failed)
        leave = [s for s in book.busy() if solved[s] or failed[s] or book.slot_chunks[s] >= self.n_chunks]
        if not leave:
            return
        host = to_raw(self.state)
        fill = []
        for s in leave:
            r = int(book.slot_run[s])
            book.finals = jax.tree.map(lambda f, h: _set_row(f, r, h[s]), book.finals, host)
            book.finished[r] = True
            nxt = self.next_queued(int(book.next_run))
            if nxt < self.n_runs:
                book.slot_run[s], book.slot_chunks[s] = nxt, 0
                book.next_run = np.int32(self.next_queued(nxt + 1))
                self.slot_keys[s] = to_raw(self.all_keys[nxt])
                self.slot_runs = _set_slot(self.slot_runs, s, self.all_runs, nxt)
                fill.append(s)
            else:
                book.slot_run[s] = -1
        if fill:
            keys_dev, self.runs_dev = self.on_device(self.slot_keys, self.slot_runs)
            fresh, first = self.init(keys_dev, self.runs_dev)
            fresh, mask = to_raw(fresh), np.isin(np.arange(self.size), fill)
            host = jax.tree.map(lambda h, f: np.where(mask.reshape((-1,) + (1,) * (h.ndim - 1)), f, h), host, fresh)
            for s in fill:
                book.write_history(int(book.slot_run[s]), jax.tree.map(lambda x: np.asarray(x)[s:s + 1], first))
            self.track(fill, first, evaluation=True)
        self.state = jax.device_put(from_raw(host, self.state), self.sharding)

    def track(self, slots, recs, evaluation: bool = False) -> None:
        """The records ``[size, n]`` of ``slots`` (``evaluation``: one record ``[size]``, ``init``'s) to the
        tracker, each under its run's id."""
        if self.tracker is not None and len(slots):
            idx = np.asarray(slots)
            labels = [self.group.specs[int(self.book.slot_run[s])].run_id for s in idx]
            pick = (lambda x: np.asarray(x)[idx, None]) if evaluation else (lambda x: np.asarray(x)[idx])
            log_history(self.tracker, labels, jax.tree.map(pick, recs))

    def emit(self, on_record: Callable[[dict], None] | None, trajectories: bool) -> None:
        """Each finished run's record, once, as its run leaves (its wall time: its share of the chunks it sat in
        a slot for)."""
        book = self.book
        for r in np.nonzero(book.finished & ~book.emitted)[0]:
            held = ((int(book.hist_len[r]) - 1) / self.chunk * (time.perf_counter() - self.t_start)
                    / self.chunks_here / self.size)
            self.records[int(r)] = _pool_record(self.group, int(r), book, held, self.state, self.all_runs,
                                                trajectories)
            if on_record is not None:
                on_record(self.records[int(r)])
            book.emitted[r] = True

    def queued(self) -> int:
        return int(np.sum(~self.skipped[int(self.book.next_run):]))

    def maybe_shrink(self, shrink: str) -> None:
        """With the queue empty and at most half the slots busy, move the busy runs into a smaller batch when the
        chunks left, at the chunk time saved, outweigh twice the compile time (``shrink="auto"``)."""
        busy, n_dev = self.book.busy(), jax.device_count()
        smaller = -(-len(busy) // n_dev) * n_dev
        if not len(busy) or self.queued() or smaller > self.size // 2 or shrink == "never":
            return
        left_chunks = int(np.max(self.n_chunks - self.book.slot_chunks[busy]))
        saved = left_chunks * float(np.median(self.chunk_s[-3:])) * (1 - smaller / self.size)
        if shrink != "always" and saved <= 2 * (self.compile_s or 0.0):
            return
        self.log(f"[{self.group.name}] pool shrinks from {self.size} to {smaller} slots ({len(busy)} busy, ≤ "
                 f"{left_chunks} chunks left; compile {self.compile_s or 0:.0f}s)")
        self.state, self.book, self.slot_keys, self.slot_runs = _compact(self.state, self.book, self.slot_keys,
                                                                         self.slot_runs, busy, smaller)
        self.size = smaller
        self.state = jax.device_put(self.state, self.sharding)
        _, self.runs_dev = self.on_device(self.slot_keys, self.slot_runs)
        if self.ckpt is not None:
            self.sizes[str(self.chunks_run)] = self.size
            _size_file(self.ckpt).write_text(json.dumps({"slots_from_step": self.sizes}))

    def maybe_save(self, every_s: float) -> None:
        if (self.ckpt is not None and len(self.book.busy())
                and time.perf_counter() - self.last_save >= every_s):
            self.ckpt.save(self.chunks_run, (self.state, self.book.as_tree()))
            self.last_save = time.perf_counter()

    def log_progress(self) -> None:
        book = self.book
        busy, queued = len(book.busy()), self.queued()
        left = int(np.sum(self.n_chunks - book.slot_chunks[book.slot_run >= 0])) + queued * self.n_chunks
        rate = self.chunks_here / (time.perf_counter() - self.t_start)
        self.log(f"[{self.group.name}] pool chunk {self.chunks_run}  done {int(book.finished.sum())}/{self.n_runs}  "
                 f"active {busy}  queued {queued}  elapsed {time.perf_counter() - self.t0:.0f}s  "
                 f"ETA ≤ {left / max(1, self.size) / rate:.0f}s")

    def result(self) -> GroupResult:
        """The finished runs' final states and records (the runs not skipped, in program order)."""
        if getattr(self.init, "fell_back", 0):
            self.log(f"[{self.group.name}] the init program compiled ahead refused its arguments "
                     f"{self.init.fell_back} time(s)")
        final = jax.tree.map(jnp.asarray, from_raw(self.book.finals, self.state))
        # runs that left before a resume were recorded (and handed to ``on_record``) by the earlier process
        out = [self.records.get(i) or _pool_record(self.group, i, self.book, 0.0, self.state, self.all_runs, False)
               for i in self.queue]
        return GroupResult(final=final, records=out)


def run_pool(
    group: Group,
    slots: int | None = None,
    ckpt_dir: str | Path | None = None,
    chunk_updates: int = 100,
    log: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True),
    record_trajectories: bool = True,
    crash_after_chunks: dict | None = None,
    on_record: Callable[[dict], None] | None = None,
    skip: Collection[str] = (),
    shrink: str = "auto",
    ckpt_every_s: float = 0.0,
    compiled: PoolPrograms | None = None,
    tracker: Tracker | None = None,
) -> GroupResult:
    """Train every run of ``group`` (except the run ids in ``skip``: already recorded) in a pool of ``slots``
    vmapped slots (default: all runs to train, padded to the device count) with early stop (the module
    docstring). Records say where a run stopped (``stopped_early``, ``steps_spent``) and their history ends
    there. ``on_record`` receives each record as soon as its run has left (the sweep appends it to its store at
    once). The pool is checkpointed after a chunk through orbax; a killed pool resumes where it was.

    A refill resets and evaluates the whole slot batch once (``trainer.init``) and keeps the new slots' part: one
    evaluation's cost, at most once per chunk.

    **Shrinking.** Once the queue is empty, slots that runs have left would still be computed (a vmapped batch has
    a fixed size). When at most half the slots are busy, the pool can move its runs into a smaller batch (the
    next multiple of the device count), at the cost of compiling the chunk program for that size: ``shrink``
    ``"auto"`` does it when the busy runs' remaining chunks, at the chunk time saved, outweigh twice the measured
    compile time; ``"always"`` whenever at most half are busy (tests); ``"never"`` keeps the size. A run computes
    the same chunks in any batch size (up to float rounding of a different vectorised shape).

    Resuming a killed sweep: pass the *whole* program as ``group`` and its recorded run ids as ``skip``. The
    checkpoint is named by the whole program's digest and remembers its slot count, so the pool picks up its
    in-progress runs where they were; records come back only for the runs not skipped.

    ``ckpt_every_s``: checkpoint after a chunk only when at least this many seconds have passed since the last
    save (0: after every chunk). A pool resumed from an older checkpoint would hand over again the records of
    runs that left after it, so with a positive interval pass the recorded run ids as ``skip`` on resume (the
    sweep does: its records are in its store).

    ``compiled``: programs from :func:`compile_pool_programs`, used when their slot count is the pool's (else,
    or should they refuse the arguments, the pool compiles its own). ``tracker``: every evaluation of every run,
    under its run id, as its chunk comes back (as :func:`~experiments.pipeline.runner.run_group`'s)."""
    if multi_process():
        raise ValueError("run pools (--stop-at-success) need one process: their slots are refilled on one host; "
                         "drop --stop-at-success or --distributed")
    if shrink not in ("auto", "always", "never"):
        raise ValueError(f"run_pool: shrink must be 'auto', 'always' or 'never', got {shrink!r}")
    skipped = np.asarray([spec.run_id in set(skip) for spec in group.specs])
    if not np.any(~skipped):
        raise ValueError(f"[{group.name}] run_pool: every run is in skip; nothing to train")
    ckpt = Checkpoint(Path(ckpt_dir) / f"{group.name}-{group.digest}-pool") if ckpt_dir else None
    size, sizes = _slot_count(group, slots, skip, ckpt)
    pool = Pool(group, size, skipped, ckpt, sizes, chunk_updates, log, compiled, check_tracker(tracker))
    pool.start()
    cfg = group.trainer.config
    log(f"[{group.name}] pool of {size} slots for {pool.n_runs} runs (early stop at success), {cfg.n_updates} "
        f"updates of {cfg.batch_size} steps per run at most, chunks of {pool.chunk * cfg.eval_every}, evaluation "
        f"every {cfg.eval_every}")
    while len(pool.book.busy()):
        pool.train_chunk()
        pool.leave_and_refill()
        pool.emit(on_record, record_trajectories)
        pool.maybe_shrink(shrink)
        pool.maybe_save(ckpt_every_s)
        if crash_after_chunks and crash_after_chunks.get("left") is not None:
            crash_after_chunks["left"] -= 1
            if crash_after_chunks["left"] < 0:
                raise Interrupted(f"[{group.name}] interrupted after pool chunk {pool.chunks_run} (test hook)")
        pool.log_progress()
    result = pool.result()
    if ckpt is not None:
        ckpt.delete()
        _size_file(ckpt).unlink(missing_ok=True)
    return result


def _size_file(ckpt: Checkpoint) -> Path:
    """The checkpoint's sidecar: the slot count from each checkpoint step on."""
    return ckpt.directory.with_name(ckpt.directory.name + ".json")


def _slot_count(group: Group, slots: int | None, skip, ckpt: Checkpoint | None) -> tuple[int, dict]:
    """The pool's slot count and the sidecar's map (a resumed pool keeps the count of its latest checkpoint). The
    sidecar is written before a step's save, so the latest complete checkpoint always has its size on record."""
    size_file = _size_file(ckpt) if ckpt is not None else None
    sizes = json.loads(size_file.read_text())["slots_from_step"] if size_file is not None and size_file.exists() else {}
    if ckpt is not None and ckpt.exists() and sizes:
        latest = ckpt.latest_step()
        return int(sizes[max((k for k in sizes if int(k) <= latest), key=int)]), sizes
    size = pool_size(group, slots, skip)
    sizes = {"0": size}
    if size_file is not None:  # written before the first checkpoint, so a checkpoint never lacks it
        size_file.parent.mkdir(parents=True, exist_ok=True)
        size_file.write_text(json.dumps({"slots_from_step": sizes}))
    return size, sizes


def _compact(state, book: PoolBook, slot_keys, slot_runs, busy: np.ndarray, size: int):
    """Move the busy slots' runs into the first ``len(busy)`` of ``size`` slots (the rest: copies of the last busy
    slot, marked free)."""
    idx = np.concatenate([busy, np.repeat(busy[-1:], size - len(busy))])
    host = jax.tree.map(lambda x: x[idx], to_raw(state))
    free = np.arange(size) >= len(busy)
    book = dataclasses.replace(book, slot_run=np.where(free, -1, book.slot_run[idx]).astype(np.int32),
                               slot_chunks=np.where(free, 0, book.slot_chunks[idx]).astype(np.int32))
    return (from_raw(host, state), book, np.array(slot_keys[idx]),
            jax.tree.map(lambda x: np.array(x[idx]), slot_runs))


def _set_row(buf: np.ndarray, r: int, value) -> np.ndarray:
    buf[r] = value
    return buf


def _set_slot(slot_runs, s: int, all_runs, r: int):
    return jax.tree.map(lambda slot, src: _set_row(slot, s, src[r]), slot_runs, all_runs)


def _pool_record(group: Group, i: int, book: PoolBook, wall: float, like_state, all_runs, trajectories: bool) -> dict:
    """Run ``i``'s record from the pool's books (its history cut where it stopped); ``trajectories``: roll out
    its policies now (a one-run program, compiled once)."""
    cfg = group.trainer.config
    n = int(book.hist_len[i])
    final = jax.tree.map(jnp.asarray, from_raw(jax.tree.map(lambda x: x[i:i + 1], book.finals), like_state))
    hist = jax.tree.map(lambda x: x[i:i + 1, :n], book.hist)
    one = Group(group.name, group.trainer, [group.specs[i]])
    traj = None
    if trajectories:
        traj = _trajectories(group.trainer, jax.tree.map(lambda x: jnp.asarray(x[i:i + 1]), all_runs), final, 1)
    record = _record(one, 0, hist, final, wall, traj)
    record["stopped_early"] = n < cfg.n_evals + 1
    record["steps_spent"] = int(np.asarray(hist.steps)[0, -1])
    return record
