"""Run a group of runs that share one compiled program: vmapped, sharded over devices, in chunks.

A :class:`Group` is a trainer (one ``PPOConfig``, one architecture) plus the host-side :class:`RunSpec` of each
run. :func:`run_group` pads the run axis to a multiple of the device count, shards it over a 1-D mesh
(DESIGN §6), runs ``trainer.updates`` in chunks so the host can print progress (runs, updates, ETA) and save the
whole group's state after every chunk, and turns the result into one JSON record per run. A killed sweep
restarts the group from its last chunk with the same batch, so the records equal an uninterrupted run's.

**No cross-device work.** The programs are ``jit(shard_map(vmap(f)))`` (:func:`per_device`): each device runs
its own shard of runs as a local vmap. (A plain ``jit(vmap(f))`` of a sharded batch lets the partitioner treat the
batch as one: a vmapped ``while_loop`` — the evaluation episode, which stops when every episode of the batch has
ended — then all-reduces its predicate over every device at every step, a loopback round trip per step across
processes.)

**Several processes** (``jax.distributed``, :func:`experiments.hostdevices.init_distributed`): the mesh spans every
process's devices, every process runs the same program on its shard of the run axis (the runs never
communicate), inputs are placed with ``jax.make_array_from_callback`` and outputs gathered to every host with
``process_allgather``; the caller lets process 0 write the records. Chunk checkpoints are off there (each process
would need to write its shard; a killed multi-process sweep restarts its unfinished batches).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Any, Callable, Collection

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from eieo_jax.curriculum import END_NAMES
from eieo_jax.loop import CurriculumTrainer, Run, TrainState, UpdateRecord
from envs.core import run_episode
from experiments.timing import Timer
from experiments.store import Checkpoint, from_raw, is_key, to_raw


class Interrupted(RuntimeError):
    """Raised by the test hook ``crash_after_chunks`` to simulate a sweep killed between chunks."""


@dataclasses.dataclass
class RunSpec:
    """One run: a stable id, descriptive metadata (table, size, method, seed, ...), its key and traced ``Run``."""

    run_id: str
    meta: dict
    key: jax.Array
    run: Run


@dataclasses.dataclass
class Group:
    """Runs that share ``trainer`` (hence one compiled program)."""

    name: str
    trainer: CurriculumTrainer
    specs: list[RunSpec]

    @property
    def digest(self) -> str:
        text = repr(self.trainer.config) + repr(self.trainer.env) + "|".join(s.run_id for s in self.specs)
        return hashlib.sha1(text.encode()).hexdigest()[:12]


@dataclasses.dataclass
class GroupResult:
    """``final``: the stacked final ``TrainState`` (unpadded); ``records``: one dict per run."""

    final: TrainState
    records: list[dict]


def split_batches(specs: list, max_batch: int, n_dev: int) -> tuple[list[list], int]:
    """Split into the fewest batches of at most ``max_batch`` runs, all padded to one size (a multiple of
    ``n_dev``) so they share one compiled program. Returns (batches, padded size)."""
    n = len(specs)
    if n == 0:
        return [], 0
    k = -(-n // max(1, max_batch))
    size = -(-(-(-n // k)) // n_dev) * n_dev
    return [specs[i:i + size] for i in range(0, n, size)], size


def _chunk_size(n_updates: int, target: int) -> int:
    """Largest divisor of ``n_updates`` not above ``target`` (so every chunk has the same static length)."""
    target = max(1, min(target, n_updates))
    return max(d for d in range(1, target + 1) if n_updates % d == 0)


def multi_process() -> bool:
    """True when the run axis spans several processes (``jax.distributed``)."""
    return jax.process_count() > 1


def run_mesh() -> Mesh:
    """The 1-D mesh of every device (every process's, under ``jax.distributed``) over the run axis."""
    return Mesh(np.asarray(jax.devices()), ("runs",))


def per_device(fn: Callable, mesh: Mesh | None = None) -> Callable:
    """``jit(shard_map(vmap(fn)))`` over the run axis of ``mesh`` (default :func:`run_mesh`): every argument and
    output has a leading run axis, a multiple of the device count, and each device vmaps ``fn`` over its own
    shard with no collective (runs never interact)."""
    mesh = mesh or run_mesh()
    return jax.jit(jax.shard_map(jax.vmap(fn), mesh=mesh, in_specs=P("runs"), out_specs=P("runs"),
                                 check_vma=False))


def put(tree: Any, sharding: NamedSharding) -> Any:
    """Host data (the same full arrays in every process) onto ``sharding``, also when it spans processes."""
    if not multi_process():
        return jax.device_put(tree, sharding)

    def one(x):
        if is_key(x):
            return jax.random.wrap_key_data(one(jax.random.key_data(x)))
        host = np.asarray(x)
        return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])

    return jax.tree.map(one, tree)


def fetch(tree: Any) -> Any:
    """A program's outputs readable on this host: unchanged in one process; gathered from every process (as NumPy,
    keys re-wrapped) when the run axis spans several."""
    if not multi_process():
        return tree
    from jax.experimental import multihost_utils

    def one(x):
        if is_key(x):
            return jax.random.wrap_key_data(jnp.asarray(one(jax.random.key_data(x))))
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))

    return jax.tree.map(one, tree)


def _pad(tree: Any, n: int) -> Any:
    """Pad the leading axis to ``n`` by repeating the last element."""
    return jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], n - x.shape[0], axis=0)]), tree)


def run_group(
    group: Group,
    ckpt_dir: str | Path | None = None,
    chunk_updates: int = 100,
    log: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True),
    record_trajectories: bool = True,
    crash_after_chunks: dict | None = None,
    pad_to: int | None = None,
    ckpt_every_s: float = 0.0,
    on_records: Callable[[list], None] | None = None,
) -> GroupResult:
    """Train every run of ``group``; see the module docstring. ``on_records`` receives the batch's records
    before its checkpoint is deleted (a store that fails to write them leaves the checkpoint, and the rerun resumes
    from it instead of training again). ``ckpt_dir``: where chunk checkpoints go
    (``None``: no checkpoints); ``ckpt_every_s``: write one after a chunk only when at least this many seconds
    have passed since the last (0: after every chunk; a crash then loses at most that much training, and an
    orbax save costs ~0.2 s + 4 ms per MB here). ``pad_to``: pad the run axis to at least this many runs (so
    batches of one group share a compiled program). Returns the final states and per-run records.

    ``crash_after_chunks``: test hook, ``{"left": n}`` raises :class:`Interrupted` after ``n`` more chunks
    (counted across calls sharing the dict), right after a checkpoint was written."""
    trainer, cfg = group.trainer, group.trainer.config
    n_runs = len(group.specs)
    n_dev = jax.device_count()
    padded = -(-max(n_runs, pad_to or 0) // n_dev) * n_dev
    keys = jnp.stack([s.key for s in group.specs])
    # via the host: runs may mix leaves committed to different devices (a source just trained on the sharded
    # phase-1 program next to fresh parameters), which one jitted stack would refuse
    runs = jax.tree.map(lambda *x: jnp.asarray(np.stack([np.asarray(a) for a in x])), *[s.run for s in group.specs])
    keys, runs = _pad(keys, padded), _pad(runs, padded)
    sharding = NamedSharding(run_mesh(), P("runs"))
    keys, runs = put((keys, runs), sharding)
    if multi_process():
        ckpt_dir = None  # see the module docstring

    # chunks are whole evaluation periods: ``chunk`` records (evaluations) of ``eval_every`` updates each
    every = cfg.eval_every
    chunk = _chunk_size(cfg.n_evals, max(1, chunk_updates // every))
    n_chunks = cfg.n_evals // chunk
    init, updates = _programs(trainer, chunk * every)

    ckpt = Checkpoint(Path(ckpt_dir) / f"{group.name}-{group.digest}") if ckpt_dir else None
    t0 = time.perf_counter()
    state, first = init(keys, runs)
    history: list[UpdateRecord] = [jax.tree.map(lambda x: np.asarray(x)[:, None], fetch(first))]
    done_chunks = 0
    if ckpt is not None and ckpt.exists():
        length = n_chunks * chunk + 1
        like = (state, jax.tree.map(lambda x: np.zeros((x.shape[0], length) + x.shape[2:], x.dtype), history[0]))
        restored = restore_or_discard(ckpt, like, log, group.name)
        if restored is not None:
            done_chunks, (state, full_history) = restored
            state = jax.device_put(state, sharding)
            history = [jax.tree.map(lambda x: np.asarray(x)[:, : done_chunks * chunk + 1], full_history)]
            log(f"[{group.name}] resumed from {ckpt.directory.name} at update {done_chunks * chunk * every}/"
                f"{cfg.n_updates}")

    log(f"[{group.name}] {n_runs} runs (padded to {padded} over {n_dev} device(s)), {cfg.n_updates} updates of "
        f"{cfg.batch_size} steps, chunks of {chunk * every}, evaluation every {every}")
    t_start = last_save = time.perf_counter()
    for c in range(done_chunks, n_chunks):
        state, recs = updates(state, runs)
        history.append(jax.tree.map(np.asarray, fetch(recs)))
        done = (c + 1) * chunk * every
        if ckpt is not None and c + 1 < n_chunks and time.perf_counter() - last_save >= ckpt_every_s:
            ckpt.save(c + 1, (state, _stack_history(history, n_chunks * chunk + 1)))
            last_save = time.perf_counter()
        if crash_after_chunks and crash_after_chunks.get("left") is not None:
            crash_after_chunks["left"] -= 1
            if crash_after_chunks["left"] < 0:
                raise Interrupted(f"[{group.name}] interrupted after update {done} (test hook)")
        elapsed = time.perf_counter() - t_start
        rate = (c + 1 - done_chunks) / elapsed
        eta = (n_chunks - c - 1) / rate if rate > 0 else float("nan")
        solved = int(np.sum(np.asarray(fetch(state.solved_at))[:n_runs] >= 0))
        failed = int(np.sum(np.asarray(fetch(state.failed))[:n_runs]))
        log(f"[{group.name}] update {done}/{cfg.n_updates}  runs {n_runs}  solved {solved}  failed {failed}  "
            f"elapsed {time.perf_counter() - t0:.0f}s  ETA {eta:.0f}s")
    wall = time.perf_counter() - t0

    hist = jax.tree.map(lambda x: x[:n_runs], _stack_history(history, n_chunks * chunk + 1))
    final = jax.tree.map(lambda x: x[:n_runs], fetch(state))
    trajectories = _trajectories(trainer, runs, state, n_runs) if record_trajectories else None
    records = [_record(group, i, hist, final, wall / n_runs, trajectories) for i in range(n_runs)]
    if on_records is not None:
        on_records(records)
    if ckpt is not None:
        ckpt.delete()
    return GroupResult(final=final, records=records)


def restore_or_discard(ckpt: Checkpoint, like: Any, log: Callable, name: str):
    """``ckpt.restore(like)``, or None after discarding a checkpoint that cannot be read (a crash mid-save, a disk
    error, another code version): its batch then restarts from the beginning, which gives the same records."""
    try:
        return ckpt.restore(like)
    except Exception as e:  # noqa: BLE001 - any unreadable checkpoint is handled the same way
        log(f"WARNING [{name}] the checkpoint {ckpt.directory} cannot be read ({type(e).__name__}: "
            f"{str(e).splitlines()[0] if str(e) else ''}); discarded, this batch restarts from its start")
        ckpt.delete()
        return None


@functools.lru_cache(maxsize=32)
def _programs(trainer: CurriculumTrainer, chunk: int):
    """The per-device ``init`` and ``updates`` of a trainer (:func:`per_device`; cached: equal trainers reuse
    compilations)."""
    return per_device(trainer.init), per_device(lambda s, r: trainer.updates(s, r, chunk))


def _with_fallback(compiled_fn: Callable, jitted: Callable) -> Callable:
    """``compiled_fn``, or ``jitted`` for arguments the compiled program refuses (other shardings or layouts);
    ``call.fell_back`` counts those calls."""

    def call(*args):
        try:
            return compiled_fn(*args)
        except (TypeError, ValueError):
            call.fell_back += 1
            return jitted(*args)

    call.fell_back = 0

    return call


@functools.lru_cache(maxsize=32)
def _trajectory_program(trainer: CurriculumTrainer):
    def traj(params, env_params):
        _, t = run_episode(trainer.env, trainer.deterministic_policy(params), jax.random.key(0), env_params,
                           record=True)
        return jnp.where(t.valid[:, None], t.feature[:, :2], jnp.nan)

    return jax.jit(jax.vmap(traj))


def _stack_history(chunks: list, length: int):
    """Concatenate chunk records along the update axis and pad to ``length`` (zeros) for a fixed shape."""
    hist = jax.tree.map(lambda *x: np.concatenate(x, axis=1), *chunks)
    return jax.tree.map(lambda x: np.pad(x, [(0, 0), (0, length - x.shape[1])] + [(0, 0)] * (x.ndim - 2)), hist)


def _trajectories(trainer: CurriculumTrainer, runs: Run, state: TrainState, n_runs: int) -> dict[str, np.ndarray]:
    """Deterministic trajectories (x, y per step, NaN after the end) of each run's initial policy, the policy
    that completed each stage, and the final policy. Navigation dynamics do not depend on the barrier, so the
    target's params are used for all of them."""
    batched = _trajectory_program(trainer)
    out = {"initial": batched(runs.init_params, runs.target), "final": batched(state.params, runs.target)}
    for k in range(trainer.config.n_stages - 1):
        out[f"stage_{k}_end"] = batched(jax.tree.map(lambda x: x[:, k], state.stage_end_params), runs.target)
    return {name: np.asarray(fetch(v))[:n_runs] for name, v in out.items()}


def _record(group: Group, i: int, hist: UpdateRecord, final: TrainState, wall: float, trajectories) -> dict:
    spec = group.specs[i]
    h = jax.tree.map(lambda x: x[i], hist)
    failed = bool(final.failed[i])
    failure = None
    if failed:
        first_bad = int(np.argmax(h.failed))
        failure = f"non-finite loss, gradient or update during update {first_bad} (steps {int(h.steps[first_bad])})"
    record = {
        "run_id": spec.run_id,
        **spec.meta,
        "group": group.name,
        "config": repr(group.trainer.config),
        "env": repr(group.trainer.env),
        "budget": int(group.trainer.config.n_updates * group.trainer.config.batch_size),
        "solved_at": int(final.solved_at[i]) if int(final.solved_at[i]) >= 0 else None,
        "best_return": _finite(final.best_return[i]),
        "final_stage": int(final.stage[i]),
        "inserted_stages": int(final.inserted[i]),
        "stage_end_steps": [int(x) for x in final.stage_end_step[i]],
        "stage_end_reasons": [END_NAMES[int(x)] for x in final.stage_end_reason[i]],
        "rollbacks": int(final.rollbacks[i]),
        "failed": failed,
        "failure_reason": failure,
        "wall_time_s": wall,
        "history": {
            "steps": h.steps.tolist(),
            "target_return": [_finite(x) for x in h.target.ret],
            "target_collided": [bool(x) for x in h.target.collided],
            "target_class": _classes(h.target.homotopy_class),
            "stage": h.stage.tolist(),
            "stage_return": [_finite(x) for x in h.stage_return],
            "stage_class": _classes(h.stage_class),
            "inserted": [int(k) for k in np.nonzero(np.asarray(h.inserted))[0]],
            "end_reason": [int(x) for x in h.end_reason],
            "rolled_back": [int(k) for k in np.nonzero(np.asarray(h.rolled_back))[0]],
        },
    }
    if trajectories is not None:
        record["trajectories"] = {
            name: np.round(v[i][~np.isnan(v[i][:, 0])], 3).tolist() for name, v in trajectories.items()}
    return record


def _classes(codes) -> list:
    """Per-update homotopy class: an int per update for one barrier, a list of per-barrier codes for several."""
    codes = np.asarray(codes)
    return [int(c[0]) for c in codes] if codes.shape[1] == 1 else [[int(x) for x in c] for c in codes]


def _finite(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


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
) -> GroupResult:
    """Train every run of ``group`` (except the run ids in ``skip``: already recorded) in a pool of ``slots``
    vmapped slots (default: all runs to train, padded to the device count) with **early stop**: between chunks a
    run that has succeeded (``solved_at`` set) or failed leaves, as does one that has spent its budget, and the
    next queued run takes its slot, so no compute is spent on a run after its first success. Each run's maths is
    the same as in :func:`run_group` (runs never interact under ``vmap``, and a run computes the same chunks
    whenever it starts). Records say where a run stopped
    (``stopped_early``, ``steps_spent``) and their history ends there. ``on_record`` receives each record as
    soon as its run has left (the sweep appends it to its store at once). The pool (slot states, which run sits
    where, the histories) is checkpointed after every chunk through orbax; a killed pool resumes where it was.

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
    or should they refuse the arguments, the pool compiles its own)."""
    if multi_process():
        raise ValueError("run pools (--stop-at-success) need one process: their slots are refilled on one host; "
                         "drop --stop-at-success or --distributed")
    trainer, cfg = group.trainer, group.trainer.config
    n_runs = len(group.specs)
    skip = set(skip)
    skipped = np.asarray([spec.run_id in skip for spec in group.specs])
    n_todo = int(np.sum(~skipped))
    if n_todo == 0:
        raise ValueError(f"[{group.name}] run_pool: every run is in skip; nothing to train")
    n_dev = jax.device_count()
    ckpt = Checkpoint(Path(ckpt_dir) / f"{group.name}-{group.digest}-pool") if ckpt_dir else None
    size_file = ckpt.directory.with_name(ckpt.directory.name + ".json") if ckpt is not None else None
    if shrink not in ("auto", "always", "never"):
        raise ValueError(f"run_pool: shrink must be 'auto', 'always' or 'never', got {shrink!r}")
    # the sidecar maps a checkpoint step to the slot count from that step on (written before that step's save, so
    # the latest complete checkpoint always has its size on record)
    sizes = json.loads(size_file.read_text())["slots_from_step"] if size_file is not None and size_file.exists() else {}
    if ckpt is not None and ckpt.exists() and sizes:  # a resumed pool keeps its slot count
        latest = ckpt.latest_step()
        size = int(sizes[max((k for k in sizes if int(k) <= latest), key=int)])
    else:
        size = pool_size(group, slots, skip)
        sizes = {"0": size}
        if ckpt is not None:  # written before the first checkpoint, so a checkpoint never lacks it
            size_file.parent.mkdir(parents=True, exist_ok=True)
            size_file.write_text(json.dumps({"slots_from_step": sizes}))
    queue = [r for r in range(n_runs) if not skipped[r]]  # in the program's order
    first_runs = queue[:size]
    next_queued = lambda start: next((r for r in range(start, n_runs) if not skipped[r]), n_runs)  # noqa: E731
    all_keys = jnp.stack([s.key for s in group.specs])
    all_runs = jax.tree.map(lambda *x: np.stack([np.asarray(a) for a in x]), *[s.run for s in group.specs])
    sharding = NamedSharding(run_mesh(), P("runs"))
    every = cfg.eval_every
    chunk = _chunk_size(cfg.n_evals, max(1, chunk_updates // every))
    n_chunks = cfg.n_evals // chunk
    length = n_chunks * chunk + 1
    init, updates = _programs(trainer, chunk * every)
    program = {}  # slot count -> compiled chunk program
    if compiled is not None and compiled.size == size:
        program[size] = compiled.updates
        init = _with_fallback(compiled.init, init)
        log(f"[{group.name}] programs for {size} slots compiled ahead ({compiled.seconds:.0f}s, in the background)")

    # slot batch: keys and runs on the host (raw: key data), refilled in place
    slot_keys = to_raw(_pad(all_keys[np.asarray(first_runs)], size))
    slot_runs = jax.tree.map(lambda x: np.array(_pad(x[np.asarray(first_runs)], size)), all_runs)
    on_device = lambda keys, runs: jax.device_put((from_raw(keys, all_keys[:size]), runs), sharding)  # noqa: E731
    t0 = time.perf_counter()
    state, first = init(*on_device(slot_keys, slot_runs))
    host = to_raw(state)
    book = {  # everything the pool needs to resume, all fixed shapes; next_run: a run index in program order
        "slot_run": np.asarray(first_runs + [-1] * (size - len(first_runs)), np.int32),
        "slot_chunks": np.zeros(size, np.int32),
        "next_run": np.asarray(next_queued(first_runs[-1] + 1), np.int32),
        "hist": jax.tree.map(lambda x: np.zeros((n_runs, length) + np.shape(x)[1:], np.asarray(x).dtype), first),
        "hist_len": np.zeros(n_runs, np.int32),
        "finals": jax.tree.map(lambda x: np.zeros((n_runs,) + x.shape[1:], x.dtype), host),
        "finished": np.zeros(n_runs, bool),
        "emitted": np.zeros(n_runs, bool),
    }
    for s, r in enumerate(book["slot_run"]):
        if r >= 0:
            _write_history(book, r, jax.tree.map(lambda x: np.asarray(x)[s:s + 1], first))
    restored = restore_or_discard(ckpt, (host, book), log, group.name) if ckpt is not None and ckpt.exists() else None
    resumed = restored is not None
    if resumed:
        _, (host, book) = restored
        host = to_raw(host)
        for s, r in enumerate(book["slot_run"]):  # the slots' runs as they were
            if r >= 0:
                slot_keys[s], slot_runs = to_raw(all_keys[r]), _set_slot(slot_runs, s, all_runs, r)
        log(f"[{group.name}] resumed pool from {ckpt.directory.name}: {int(book['finished'].sum())} of {n_runs} "
            f"runs done")
    # recorded elsewhere: never handed over again (one that sat in a slot when the pool stopped trains on until
    # it leaves, unrecorded)
    book["finished"] |= skipped
    book["emitted"] |= skipped
    state = jax.device_put(from_raw(host, state), sharding)
    log(f"[{group.name}] pool of {size} slots for {n_runs} runs (early stop at success), {cfg.n_updates} updates "
        f"of {cfg.batch_size} steps per run at most, chunks of {chunk * every}, evaluation every {every}")

    t_start, chunks_run, records = time.perf_counter(), (ckpt.latest_step() or 0) if resumed else 0, {}
    last_save = t_start
    chunks_here, chunk_s, compile_s = 0, [], (compiled.seconds if size in program else None)
    _, runs_dev = on_device(slot_keys, slot_runs)
    while np.any(book["slot_run"] >= 0):
        if size not in program:
            with Timer() as tc:
                program[size] = updates.lower(state, runs_dev).compile()
            compile_s = tc.seconds
        with Timer() as tk:
            try:
                state, recs = program[size](state, runs_dev)
            except (TypeError, ValueError) as e:  # a program compiled ahead for other shardings or layouts
                log(f"[{group.name}] the program compiled ahead refused its arguments ({type(e).__name__}); "
                    f"compiling in place")
                program[size] = updates.lower(state, runs_dev).compile()
                state, recs = program[size](state, runs_dev)
            recs = jax.tree.map(np.asarray, recs)
        chunk_s.append(tk.seconds)
        chunks_run += 1
        chunks_here += 1
        active = np.nonzero(book["slot_run"] >= 0)[0]
        for s in active:
            _write_history(book, int(book["slot_run"][s]), jax.tree.map(lambda x: x[s], recs))
        book["slot_chunks"][active] += 1
        solved = np.asarray(state.solved_at) >= 0
        failed = np.asarray(state.failed)
        leave = [s for s in active if solved[s] or failed[s] or book["slot_chunks"][s] >= n_chunks]
        if leave:
            host = to_raw(state)
            fill = []
            for s in leave:
                r = int(book["slot_run"][s])
                book["finals"] = jax.tree.map(lambda f, h: _set_row(f, r, h[s]), book["finals"], host)
                book["finished"][r] = True
                nxt = next_queued(int(book["next_run"]))
                if nxt < n_runs:
                    book["slot_run"][s], book["slot_chunks"][s] = nxt, 0
                    book["next_run"] = np.int32(next_queued(nxt + 1))
                    slot_keys[s], slot_runs = to_raw(all_keys[nxt]), _set_slot(slot_runs, s, all_runs, nxt)
                    fill.append(s)
                else:
                    book["slot_run"][s] = -1
            if fill:
                keys_dev, runs_dev = on_device(slot_keys, slot_runs)
                fresh, first = init(keys_dev, runs_dev)
                fresh, mask = to_raw(fresh), np.isin(np.arange(size), fill)
                host = jax.tree.map(lambda h, f: np.where(mask.reshape((-1,) + (1,) * (h.ndim - 1)), f, h), host,
                                    fresh)
                for s in fill:
                    _write_history(book, int(book["slot_run"][s]), jax.tree.map(lambda x: np.asarray(x)[s:s + 1],
                                                                                first))
            state = jax.device_put(from_raw(host, state), sharding)
        for r in np.nonzero(book["finished"] & ~book["emitted"])[0]:  # each record once, as its run leaves
            # wall time: the run's share of the chunks it sat in a slot for
            held = (int(book["hist_len"][r]) - 1) / chunk * (time.perf_counter() - t_start) / chunks_here / size
            records[int(r)] = _pool_record(group, int(r), book, held, state, all_runs, record_trajectories)
            if on_record is not None:
                on_record(records[int(r)])
            book["emitted"][r] = True
        busy = np.nonzero(book["slot_run"] >= 0)[0]
        queued = int(np.sum(~skipped[int(book["next_run"]):]))
        smaller = -(-len(busy) // n_dev) * n_dev
        if len(busy) and not queued and smaller <= size // 2 and shrink != "never":
            left_chunks = int(np.max(n_chunks - book["slot_chunks"][busy]))
            saved = left_chunks * float(np.median(chunk_s[-3:])) * (1 - smaller / size)
            if shrink == "always" or saved > 2 * (compile_s or 0.0):
                log(f"[{group.name}] pool shrinks from {size} to {smaller} slots ({len(busy)} busy, ≤ {left_chunks} "
                    f"chunks left; compile {compile_s or 0:.0f}s)")
                state, book, slot_keys, slot_runs = _compact(state, book, slot_keys, slot_runs, busy, smaller)
                size = smaller
                state = jax.device_put(state, sharding)
                _, runs_dev = on_device(slot_keys, slot_runs)
                if ckpt is not None:
                    sizes[str(chunks_run)] = size
                    size_file.write_text(json.dumps({"slots_from_step": sizes}))
        if (ckpt is not None and np.any(book["slot_run"] >= 0)
                and time.perf_counter() - last_save >= ckpt_every_s):
            ckpt.save(chunks_run, (state, book))
            last_save = time.perf_counter()
        if crash_after_chunks and crash_after_chunks.get("left") is not None:
            crash_after_chunks["left"] -= 1
            if crash_after_chunks["left"] < 0:
                raise Interrupted(f"[{group.name}] interrupted after pool chunk {chunks_run} (test hook)")
        done = int(book["finished"].sum())
        left = int(np.sum(n_chunks - book["slot_chunks"][book["slot_run"] >= 0])) + queued * n_chunks
        rate = chunks_here / (time.perf_counter() - t_start)
        log(f"[{group.name}] pool chunk {chunks_run}  done {done}/{n_runs}  active {int(np.sum(book['slot_run'] >= 0))}"
            f"  queued {queued}  elapsed {time.perf_counter() - t0:.0f}s  "
            f"ETA ≤ {left / max(1, size) / rate:.0f}s")
    if getattr(init, "fell_back", 0):
        log(f"[{group.name}] the init program compiled ahead refused its arguments {init.fell_back} time(s)")
    final = jax.tree.map(jnp.asarray, from_raw(book["finals"], state))
    # runs that left before a resume were recorded (and handed to ``on_record``) by the earlier process
    out = [records.get(i) or _pool_record(group, i, book, 0.0, state, all_runs, False) for i in queue]
    if ckpt is not None:
        ckpt.delete()
        size_file.unlink(missing_ok=True)
    return GroupResult(final=final, records=out)


def _compact(state, book: dict, slot_keys, slot_runs, busy: np.ndarray, size: int):
    """Move the busy slots' runs into the first ``len(busy)`` of ``size`` slots (the rest: copies of the last busy
    slot, marked free)."""
    idx = np.concatenate([busy, np.repeat(busy[-1:], size - len(busy))])
    host = jax.tree.map(lambda x: x[idx], to_raw(state))
    free = np.arange(size) >= len(busy)
    book = dict(book, slot_run=np.where(free, -1, book["slot_run"][idx]).astype(np.int32),
                slot_chunks=np.where(free, 0, book["slot_chunks"][idx]).astype(np.int32))
    return (from_raw(host, state), book, np.array(slot_keys[idx]),
            jax.tree.map(lambda x: np.array(x[idx]), slot_runs))


def _set_row(buf: np.ndarray, r: int, value) -> np.ndarray:
    buf[r] = value
    return buf


def _set_slot(slot_runs, s: int, all_runs, r: int):
    return jax.tree.map(lambda slot, src: _set_row(slot, s, src[r]), slot_runs, all_runs)


def _write_history(book: dict, r: int, recs) -> None:
    """Append ``recs`` (records ``[n, ...]``) to run ``r``'s history."""
    n = jax.tree.leaves(recs)[0].shape[0]
    start = int(book["hist_len"][r])

    def put(buf, x):
        buf[r, start:start + n] = x
        return buf

    book["hist"] = jax.tree.map(put, book["hist"], recs)
    book["hist_len"][r] = start + n


def _pool_record(group: Group, i: int, book: dict, wall: float, like_state, all_runs, trajectories: bool) -> dict:
    """Run ``i``'s record from the pool's books (its history cut where it stopped); ``trajectories``: roll out
    its policies now (a one-run program, compiled once)."""
    cfg = group.trainer.config
    n = int(book["hist_len"][i])
    final = jax.tree.map(jnp.asarray, from_raw(jax.tree.map(lambda x: x[i:i + 1], book["finals"]), like_state))
    hist = jax.tree.map(lambda x: x[i:i + 1, :n], book["hist"])
    one = Group(group.name, group.trainer, [group.specs[i]])
    traj = None
    if trajectories:
        traj = _trajectories(group.trainer, jax.tree.map(lambda x: jnp.asarray(x[i:i + 1]), all_runs), final, 1)
    record = _record(one, 0, hist, final, wall, traj)
    record["stopped_early"] = n < cfg.n_evals + 1
    record["steps_spent"] = int(np.asarray(hist.steps)[0, -1])
    return record
