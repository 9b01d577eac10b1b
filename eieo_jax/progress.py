"""Train a vmapped batch of runs in chunks with a progress line per chunk, and JAX's persistent compilation cache.

    out = train_batch(trainer, keys, runs, log=print, name="ours")   # = jax.jit(jax.vmap(trainer.train))(keys, runs)
    use_compilation_cache("~/.cache/eieo-xla")                       # later processes skip the ~40 s compiles
    train_batch(trainer, keys, runs, tracking="tensorboard:runs/x")  # every evaluation to TensorBoard

:func:`train_batch` runs :meth:`~eieo_jax.loop.CurriculumTrainer.init` and then
:meth:`~eieo_jax.loop.CurriculumTrainer.updates` chunk by chunk (as the sweep's runner does), so the host can
print ``update i/N … solved k`` between chunks; the result is the one ``train`` call's (the same steps, tested).
Two programs per trainer (the first evaluation, and a chunk), each compiled once.
"""

from __future__ import annotations

import functools
import os
import time
from pathlib import Path
from typing import Callable, Sequence

import jax
import numpy as np

from eieo_jax import validate
from eieo_jax.loop import CurriculumTrainer, Run, TrainOutput
from eieo_jax.tracking import Tracker, log_history, open_tracker

#: about how many progress lines :func:`train_batch` prints by default
DEFAULT_CHUNKS = 10


def chunk_evals(n_evals: int, target: int) -> int:
    """The largest divisor of ``n_evals`` not above ``target`` (every chunk the same static length: one program)."""
    target = max(1, min(int(target), n_evals))
    return max(d for d in range(1, target + 1) if n_evals % d == 0)


def train_batch(trainer: CurriculumTrainer, keys: jax.Array, runs: Run, *, chunk_updates: int | None = None,
                log: Callable[[str], None] | None = print, name: str = "train",
                tracking: Tracker | str | None = None, labels: Sequence[str] | None = None) -> TrainOutput:
    """``jax.vmap(trainer.train)(keys, runs)`` (keys: key[R]; runs: a :class:`~eieo_jax.loop.Run` stacked
    ``[R]``), trained ``chunk_updates`` updates at a time (rounded to whole evaluation periods that divide the
    budget; None: about a tenth of it), with a line to ``log`` after each chunk (None: silent). ``tracking``
    (:func:`eieo_jax.tracking.make_tracker`: None, ``"tensorboard:DIR"`` or a Tracker) gets every evaluation of
    every run after its chunk, run ``r``'s under ``labels[r]`` (default ``f"{name}/{r}"``). Returns the
    ``TrainOutput`` on the host (numpy leaves; history ``[R, n_evals + 1]``)."""
    cfg = trainer.config
    every = cfg.eval_every
    if chunk_updates is None:
        chunk_updates = -(-cfg.n_updates // DEFAULT_CHUNKS)
    validate.integer("chunk_updates (updates per progress line)", chunk_updates, lo=1)
    chunk = chunk_evals(cfg.n_evals, max(1, chunk_updates // every))
    n_runs = int(keys.shape[0])
    labels = [f"{name}/{r}" for r in range(n_runs)] if labels is None else [str(x) for x in labels]
    if len(labels) != n_runs:
        raise ValueError(f"labels: {len(labels)} for {n_runs} runs; give one label per run (or None)")
    with open_tracker(tracking) as tracker:
        return _chunks(trainer, keys, runs, chunk, log, name, tracker, labels)


def _chunks(trainer: CurriculumTrainer, keys: jax.Array, runs: Run, chunk: int, log: Callable[[str], None] | None,
            name: str, tracker: Tracker | None, labels: list[str]) -> TrainOutput:
    """:func:`train_batch`'s loop, ``chunk`` evaluation periods at a time, each chunk's records to ``tracker`` on
    the host."""
    cfg, every, n_runs = trainer.config, trainer.config.eval_every, int(keys.shape[0])
    init, updates = _programs(trainer, chunk * every)
    t0 = time.perf_counter()
    state, first = init(keys, runs)
    history = [jax.tree.map(lambda x: np.asarray(x)[:, None], first)]
    if tracker is not None:
        log_history(tracker, labels, history[0])
    for c in range(cfg.n_evals // chunk):
        state, records = updates(state, runs)
        history.append(jax.device_get(records))
        if tracker is not None:
            log_history(tracker, labels, history[-1])
        if log is not None:
            solved = int(np.sum(np.asarray(state.solved_at) >= 0))
            failed = int(np.sum(np.asarray(state.failed)))
            log(f"[{name}] update {(c + 1) * chunk * every}/{cfg.n_updates}  runs {n_runs}  solved {solved}  "
                f"failed {failed}  {time.perf_counter() - t0:.0f}s")
    history = jax.tree.map(lambda *x: np.concatenate(x, axis=1), *history)
    return TrainOutput(history=history, final=jax.device_get(state))


@functools.lru_cache(maxsize=32)
def _programs(trainer: CurriculumTrainer, n: int) -> tuple[Callable, Callable]:
    """The jitted, vmapped ``init`` and ``updates(…, n)`` of ``trainer`` (cached: equal trainers reuse them)."""
    return jax.jit(jax.vmap(trainer.init)), jax.jit(jax.vmap(lambda s, r: trainer.updates(s, r, n)))


def use_compilation_cache(directory: str | Path, min_compile_s: float = 1.0) -> Path:
    """Turn on JAX's persistent compilation cache in ``directory`` for this process (programs that took at least
    ``min_compile_s`` to compile): a later process with the same programs loads them instead of compiling (a cached
    program is the same executable, so results do not change). The directory holds executables this process will
    run, so it is made private to the user (0700); one owned by another user is refused (``ValueError``). Returns
    the directory. (The sweep's ``--xla-cache`` does the same.)"""
    if not isinstance(directory, (str, Path)) or not str(directory):
        raise TypeError(f"the compilation cache directory must be a path, got {directory!r}")
    validate.number("min_compile_s", min_compile_s, 0.0)
    path = Path(directory).expanduser()
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    st = path.stat()
    if st.st_uid != os.getuid():
        raise ValueError(f"the compilation cache {path} belongs to another user (uid {st.st_uid}) and its programs "
                         f"would run as code here: give a directory of your own")
    if st.st_mode & 0o077:
        path.chmod(0o700)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_s))
    return path
