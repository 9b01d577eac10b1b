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

**Several processes** (``jax.distributed``, :func:`experiments.pipeline.hostdevices.init_distributed`): the mesh spans
every
process's devices, every process runs the same program on its shard of the run axis (the runs never
communicate), inputs are placed with ``jax.make_array_from_callback`` and outputs gathered to every host with
``process_allgather``; the caller lets process 0 write the records. Chunk checkpoints are off there (each process
would need to write its shard; a killed multi-process sweep restarts its unfinished batches).
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from eieo_jax.curriculum import END_NAMES
from eieo_jax.loop import CurriculumTrainer, Run, TrainState, UpdateRecord
from eieo_jax.tracking import Tracker, check_tracker, log_history
from envs.core import run_episode
from experiments.pipeline.store import Checkpoint, is_key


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
        """Names the group's checkpoints: its program (env and config, :mod:`experiments.pipeline.runkey`) and its
        runs."""
        from experiments.pipeline import runkey

        return runkey.digest({"env": runkey.env_key(self.trainer.env), "config": runkey.config_key(self.trainer.config),
                              "runs": [s.run_id for s in self.specs]})[:12]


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
    tracker: Tracker | None = None,
) -> GroupResult:
    """Train every run of ``group``; see the module docstring. ``on_records`` receives the batch's records
    before its checkpoint is deleted (a store that fails to write them leaves the checkpoint, and the rerun resumes
    from it instead of training again). ``ckpt_dir``: where chunk checkpoints go
    (``None``: no checkpoints); ``ckpt_every_s``: write one after a chunk only when at least this many seconds
    have passed since the last (0: after every chunk; a crash then loses at most that much training, and an
    orbax save costs ~0.2 s + 4 ms per MB here). ``pad_to``: pad the run axis to at least this many runs (so
    batches of one group share a compiled program). ``tracker``: every evaluation of every run, under its run id,
    after each chunk (:func:`eieo_jax.tracking.log_history`; a resumed batch writes the chunks after its
    checkpoint; the caller opens and closes it, on process 0 only). Returns the final states and per-run records.

    ``crash_after_chunks``: test hook, ``{"left": n}`` raises :class:`Interrupted` after ``n`` more chunks
    (counted across calls sharing the dict), right after a checkpoint was written."""
    trainer, cfg = group.trainer, group.trainer.config
    tracker = check_tracker(tracker)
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

    labels = [spec.run_id for spec in group.specs]
    if tracker is not None and done_chunks == 0:
        log_history(tracker, labels, jax.tree.map(lambda x: x[:n_runs], history[0]))
    log(f"[{group.name}] {n_runs} runs (padded to {padded} over {n_dev} device(s)), {cfg.n_updates} updates of "
        f"{cfg.batch_size} steps, chunks of {chunk * every}, evaluation every {every}")
    t_start = last_save = time.perf_counter()
    for c in range(done_chunks, n_chunks):
        state, recs = updates(state, runs)
        history.append(jax.tree.map(np.asarray, fetch(recs)))
        if tracker is not None:
            log_history(tracker, labels, jax.tree.map(lambda x: x[:n_runs], history[-1]))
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
        "class_fraction": _class_fraction_at(h, int(final.solved_at[i])),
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
            "target_class_fraction": [round(float(x), 4) for x in h.target_in_class],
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


def _class_fraction_at(h: UpdateRecord, solved_at: int) -> float:
    """The fraction of the target evaluation's episodes in the target class at the evaluation that solved the run
    (the first at ``solved_at``), else at the last evaluation."""
    at = int(np.flatnonzero(np.asarray(h.steps) == solved_at)[0]) if solved_at >= 0 else -1
    return round(float(h.target_in_class[at]), 4)


def _classes(codes) -> list:
    """Per-update homotopy class: an int per update for one barrier, a list of per-barrier codes for several."""
    codes = np.asarray(codes)
    return [int(c[0]) for c in codes] if codes.shape[1] == 1 else [[int(x) for x in c] for c in codes]


def _finite(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None
