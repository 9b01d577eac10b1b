"""Crash-safe persistence for sweeps: an append-only JSONL record store and group checkpoints.

* :class:`ResultStore` — ``results.jsonl``: one JSON record per finished run, appended, flushed and fsync'ed,
  so a killed sweep loses at most the line being written (a torn line is skipped and reported on load, and the
  next append starts on a fresh line). A rerun skips the run ids already present; a run id recorded twice counts
  once. :class:`OutLock` keeps a second sweep off the same output directory.
* :class:`Checkpoint` — a group's (or a pool's) training state between chunks, through orbax (each save a new
  step, written and renamed atomically before the old one is dropped), so a killed sweep resumes a group at its
  last chunk with the same batch and therefore the same results as an uninterrupted run.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any, Iterable

import jax
import jax.numpy as jnp
import numpy as np


class ResultStore:
    """Append-only JSONL store of per-run records keyed by ``record["run_id"]``. ``read_only``: appends are dropped
    (the other processes of a multi-process sweep, where process 0 writes)."""

    def __init__(self, path: str | Path, read_only: bool = False):
        self.path = Path(path)
        self.read_only = read_only
        self.path.parent.mkdir(parents=True, exist_ok=True)
        #: line numbers (1-based) of the lines the last :meth:`load` skipped: torn or unparsable, or JSON that is
        #: not a record (not an object with a text ``run_id``)
        self.torn: list[int] = []

    def load(self) -> list[dict]:
        """Every complete record, the first of each run id (a run recorded twice, e.g. by two sweeps on one
        ``--out`` before the lock existed, counts once); torn lines are skipped and listed in :attr:`torn`."""
        self.torn = []
        if not self.path.exists():
            return []
        records, seen = [], set()
        with self.path.open() as fh:
            for n, line in enumerate(fh, 1):
                line = line.strip()
                if not line:
                    continue
                try:
                    record = json.loads(line)
                except json.JSONDecodeError:  # a torn line from a crash: that run is redone
                    self.torn.append(n)
                    continue
                if not isinstance(record, dict) or not isinstance(record.get("run_id"), str):
                    self.torn.append(n)  # JSON but not a record ({}, null, a list): skipped the same way
                    continue
                if record.get("run_id") in seen:
                    continue
                seen.add(record.get("run_id"))
                records.append(record)
        return records

    def finished(self) -> set[str]:
        return {r["run_id"] for r in self.load()}

    def append(self, records: Iterable[dict]) -> None:
        """Append, flush and fsync. The first record starts on a fresh line even after a torn last line, so a
        crash mid-write never swallows the next record."""
        if self.read_only:
            return
        lines = "".join(json.dumps(record, default=_jsonable) + "\n" for record in records)
        if not lines:
            return
        with self.path.open("ab") as fh:
            start = fh.tell()
            if start > 0 and not _ends_with_newline(self.path):
                lines = "\n" + lines
            try:
                fh.write(lines.encode())
                fh.flush()
                os.fsync(fh.fileno())
            except OSError as e:
                if not no_space(e):
                    raise
                _truncate(fh, start)  # the records before stay whole; the runs of the lost lines are redone
                raise NoSpace(self.path) from None


    def rewrite(self, records: list[dict]) -> None:
        """Replace the store's contents with ``records`` (a temporary file, fsynced, then renamed over the store:
        a crash leaves the old store or the new one, never a mix)."""
        if self.read_only:
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            with tmp.open("wb") as fh:
                fh.write("".join(json.dumps(r, default=_jsonable) + "\n" for r in records).encode())
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as e:
            tmp.unlink(missing_ok=True)  # the store itself is untouched
            if no_space(e):
                raise NoSpace(tmp) from None
            raise
        os.replace(tmp, self.path)


class NoSpace(OSError):
    """A write that found the disk full: the message names the path; what was written before is intact."""

    def __init__(self, path):
        super().__init__(errno.ENOSPC, "no space left on device", str(path))

    def __str__(self) -> str:
        return (f"no space left on device writing {self.filename}: free some space and rerun the same command (every "
                f"finished run is kept, and a group resumes from its last complete checkpoint)")


def no_space(exc: BaseException) -> bool:
    """Whether ``exc`` or an exception it wraps (``__cause__``, ``__context__``, an exception group's members) is
    a full disk (``ENOSPC``; orbax re-raises a failed write inside its own exceptions)."""
    seen, todo = set(), [exc]
    while todo:
        e = todo.pop()
        if e is None or id(e) in seen:
            continue
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
            return True
        if any(text in str(e) for text in _NO_SPACE_TEXTS):  # tensorstore's (orbax's writer) is a ValueError
            return True
        todo += [e.__cause__, e.__context__, *getattr(e, "exceptions", ())]
    return False


#: how a full disk reads inside another exception's message (tensorstore: "RESOURCE_EXHAUSTED: … No space left on
#: device [os_error_code='28']")
_NO_SPACE_TEXTS = ("No space left on device", f"os_error_code='{errno.ENOSPC}'")


class _DiskFullNoise(logging.Filter):
    """Drops the log records of a full disk and of its aftermath (an asyncio loop closed under a pending write):
    orbax's writer threads log each failed write with its traceback, dozens for one full disk."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        return not (_disk_full_noise(exc) or any(t in record.getMessage() for t in _NO_SPACE_TEXTS))


def _disk_full_noise(exc) -> bool:
    return exc is not None and (no_space(exc) or (isinstance(exc, RuntimeError) and "Event loop is closed" in str(exc)))


@contextlib.contextmanager
def _quiet_disk_full():
    """While a checkpoint is written, orbax's log records and unraisable exceptions of a full disk are dropped (the
    save raises :class:`NoSpace`, one line). After a full disk they stay dropped: the writer threads may still be
    failing when the sweep ends."""
    noise, logger, hook = _DiskFullNoise(), logging.getLogger("absl"), sys.unraisablehook

    def unraisable(info) -> None:
        if not _disk_full_noise(info.exc_value):
            hook(info)

    logger.addFilter(noise)
    sys.unraisablehook = unraisable
    full = False
    try:
        yield
    except BaseException as e:
        full = no_space(e)
        raise
    finally:
        if not full:
            logger.removeFilter(noise)
            sys.unraisablehook = hook


def _truncate(fh, size: int) -> None:
    try:
        fh.truncate(size)
    except OSError:  # nothing more to do: a torn last line is skipped on load
        pass


def _ends_with_newline(path: Path) -> bool:
    with path.open("rb") as fh:
        fh.seek(-1, os.SEEK_END)
        return fh.read(1) == b"\n"


class OutLock:
    """An exclusive lock on a sweep's output directory (``<out>/.lock``, ``fcntl.flock``; the holder's pid is
    written into it). A second sweep on the same ``--out`` gets :class:`Locked` naming the holder's pid; the lock
    goes with the process (a killed sweep leaves nothing to clean up)."""

    def __init__(self, directory: str | Path):
        self.path = Path(directory) / ".lock"
        self._fh = None

    def acquire(self) -> "OutLock":
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        fh = self.path.open("a+")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.seek(0)
            holder = fh.read().strip() or "?"
            fh.close()
            raise Locked(f"{self.path.parent} is in use by another sweep (pid {holder}); wait for it or pick "
                         f"another --out") from None
        fh.seek(0)
        fh.truncate()
        fh.write(str(os.getpid()))
        fh.flush()
        self._fh = fh
        return self

    def release(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


class Locked(RuntimeError):
    """The output directory is locked by another live sweep."""


def _jsonable(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def is_key(x) -> bool:
    """A typed PRNG key array."""
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def to_raw(tree: Any) -> Any:
    """``tree`` on the host as (writable) NumPy arrays, PRNG keys as their ``uint32`` key data."""
    return jax.tree.map(lambda x: np.array(jax.random.key_data(x) if is_key(x) else x), tree)


def from_raw(raw: Any, like: Any) -> Any:
    """Inverse of :func:`to_raw`: key data wrapped back into keys where ``like`` holds keys (NumPy otherwise)."""
    return jax.tree.map(lambda r, ref: jax.random.wrap_key_data(jnp.asarray(r)) if is_key(ref) else np.asarray(r),
                        raw, like)


class Checkpoint:
    """Crash-safe checkpoints of one pytree in ``directory`` through orbax's ``CheckpointManager``.

    Each :meth:`save` writes a new step (orbax writes a temporary directory and renames it when complete) and
    only then drops the older step (``max_to_keep=1``), so a process killed at any point leaves the last
    complete checkpoint readable; :meth:`restore` reads the latest complete step. Leaves are saved as NumPy
    arrays (PRNG keys as key data) and restored into the structure, shapes and dtypes of ``like``."""

    def __init__(self, directory: str | Path):
        self.directory = Path(directory).absolute()
        self._mngr = None

    def _manager(self):
        import orbax.checkpoint as ocp

        if self._mngr is None:
            self._mngr = ocp.CheckpointManager(self.directory, options=ocp.CheckpointManagerOptions(
                max_to_keep=1, create=True, enable_async_checkpointing=False))
        return self._mngr

    def exists(self) -> bool:
        return self.directory.exists() and self._manager().latest_step() is not None

    def latest_step(self) -> int | None:
        """The step of the latest complete checkpoint (None: none)."""
        return self._manager().latest_step() if self.directory.exists() else None

    def save(self, step: int, tree: Any) -> None:
        """Save ``tree`` as ``step``; a full disk is :class:`NoSpace` naming the directory (the last complete
        checkpoint stays the one a rerun resumes from)."""
        import orbax.checkpoint as ocp

        mngr = self._manager()
        try:
            with _quiet_disk_full():
                mngr.save(int(step), args=ocp.args.StandardSave(to_raw(tree)), force=True)
                mngr.wait_until_finished()
        except Exception as e:  # noqa: BLE001 - orbax wraps the failed write in its own exceptions
            if no_space(e):
                raise NoSpace(self.directory) from None
            raise

    def restore(self, like: Any) -> tuple[int, Any]:
        """``(step, tree)`` of the latest checkpoint; raises ``ValueError`` if its shapes differ from ``like``'s."""
        import orbax.checkpoint as ocp

        mngr = self._manager()
        step = mngr.latest_step()
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), to_raw(like))
        try:
            raw = mngr.restore(step, args=ocp.args.StandardRestore(abstract))
        except ValueError as e:
            raise ValueError(f"{self.directory}: the checkpoint does not match the expected structure: {e}") from e
        for got, ref in zip(jax.tree.leaves(raw), jax.tree.leaves(abstract)):
            if tuple(np.shape(got)) != tuple(ref.shape):
                raise ValueError(f"{self.directory}: a leaf has shape {np.shape(got)}, expected {ref.shape}")
        return step, from_raw(raw, like)

    def delete(self) -> None:
        import shutil

        self._mngr = None
        shutil.rmtree(self.directory, ignore_errors=True)
