"""Per-evaluation metrics to TensorBoard (or any :class:`Tracker`), written on the host between chunks of training.

    result = eieo_jax.transfer(env, source, target, ..., tracking="tensorboard:runs/nav")  # tensorboard --logdir runs
    train_batch(trainer, keys, runs, tracking=my_tracker, labels=["a", "b"])                # any Tracker object

Off by default (``tracking=None``). The chunked loop (:func:`eieo_jax.progress.train_batch`) hands every chunk's
records to the tracker after the chunk has come back to the host, so nothing here runs inside the jit and the
results are the same with tracking on or off. Each evaluation of run ``label`` writes one scalar per entry of
:data:`METRICS`, tagged ``f"{label}/{metric}"`` (``ours/seed0/target_return``), at its env steps (``steps = 0``:
the evaluation before training).

The TensorBoard writer is tensorboardX's ``SummaryWriter`` (the one Brax and MuJoCo Playground use; it needs
neither torch nor TensorFlow), an optional dependency: ``pip install 'eieo-jax[tracking]'``.
"""

from __future__ import annotations

import contextlib
import operator
from pathlib import Path
from typing import Any, Iterator, Protocol, Sequence, runtime_checkable

import numpy as np

#: the optional extra that installs the TensorBoard writer
EXTRA = "tracking"
#: the string form of ``tracking``: this prefix and then the log directory
TENSORBOARD = "tensorboard:"

#: what each evaluation writes: tag suffix -> the :class:`~eieo_jax.loop.UpdateRecord` field it reads
METRICS = {
    "target_return": "target.ret",
    "target_class_fraction": "target_in_class",
    "stage": "stage",
    "stage_return": "stage_return",
    "failed": "failed",
    "loss/total": "losses.total",
    "loss/policy": "losses.policy",
    "loss/value": "losses.value",
    "loss/entropy": "losses.entropy",
    "loss/approx_kl": "losses.approx_kl",
    "loss/clip_frac": "losses.clip_frac",
}


@runtime_checkable
class Tracker(Protocol):
    """Where metrics go: ``log(step, {tag: value})`` once per evaluation of a run, ``close()`` at the end."""

    def log(self, step: int, metrics: dict[str, float]) -> None: ...

    def close(self) -> None: ...


class TensorBoardTracker:
    """Scalars to a TensorBoard event file in ``directory`` (made if missing; a new file per tracker, which
    TensorBoard reads together with the others there), flushed every ``flush_secs`` and at :meth:`close`."""

    def __init__(self, directory: str | Path, flush_secs: float = 10.0):
        try:
            from tensorboardX import SummaryWriter
        except ImportError as e:
            raise ImportError(f"TensorBoard tracking needs tensorboardX, which is not installed: "
                              f"pip install 'eieo-jax[{EXTRA}]' (or pip install tensorboardX)") from e
        self.directory = Path(directory).expanduser()
        self._writer = SummaryWriter(logdir=str(self.directory), flush_secs=flush_secs)

    def log(self, step: int, metrics: dict[str, float]) -> None:
        for tag, value in metrics.items():
            self._writer.add_scalar(tag, float(value), global_step=int(step))

    def close(self) -> None:
        self._writer.close()


def make_tracker(tracking: Tracker | str | None) -> Tracker | None:
    """The tracker for a user's ``tracking`` argument: None (off), ``"tensorboard:DIR"`` (a
    :class:`TensorBoardTracker` writing to ``DIR``) or a :class:`Tracker` object (returned as it is).
    ``ImportError`` naming the extra when tensorboardX is missing; ``TypeError``/``ValueError`` for anything else."""
    if tracking is None:
        return None
    if isinstance(tracking, str):
        if not tracking.startswith(TENSORBOARD) or not tracking[len(TENSORBOARD):].strip():
            raise ValueError(f"tracking must be 'tensorboard:DIR' (DIR: the log directory), got {tracking!r}")
        return TensorBoardTracker(tracking[len(TENSORBOARD):])
    if isinstance(tracking, Tracker):
        return tracking
    raise TypeError(f"tracking must be None, 'tensorboard:DIR' or an object with log(step, metrics) and close() "
                    f"(eieo_jax.tracking.Tracker), got {tracking!r}")


def check_tracker(tracker: Tracker | None) -> Tracker | None:
    """``tracker`` when it is None or a :class:`Tracker` (the sweep's runners take an open one); ``TypeError``
    otherwise."""
    if tracker is None or isinstance(tracker, Tracker):
        return tracker
    raise TypeError(f"tracker must be None or an object with log(step, metrics) and close() "
                    f"(eieo_jax.tracking.Tracker; make_tracker('tensorboard:DIR') opens one), got {tracker!r}")


@contextlib.contextmanager
def open_tracker(tracking: Tracker | str | None) -> Iterator[Tracker | None]:
    """``make_tracker(tracking)`` for a ``with`` block, closed at its end when made here (from a string); a
    :class:`Tracker` object passed in stays open (its owner closes it)."""
    tracker = make_tracker(tracking)
    try:
        yield tracker
    finally:
        if tracker is not None and tracker is not tracking:
            tracker.close()


def log_history(tracker: Tracker, labels: Sequence[str], history: Any) -> None:
    """Write every evaluation of ``history`` (an :class:`~eieo_jax.loop.UpdateRecord` of host arrays ``[R, T]``:
    ``R`` runs, ``T`` evaluations) to ``tracker``: run ``r``'s under ``labels[r]`` (tags
    ``f"{labels[r]}/{metric}"``, :data:`METRICS`), each evaluation at its env steps."""
    steps = np.asarray(history.steps)
    if steps.ndim != 2 or len(labels) != steps.shape[0]:
        raise ValueError(f"log_history: {len(labels)} label(s) for a history of shape {steps.shape} (want [R, T] "
                         f"with one label per run)")
    columns = {name: np.asarray(operator.attrgetter(field)(history), np.float64) for name, field in METRICS.items()}
    for r, label in enumerate(labels):
        for t in range(steps.shape[1]):
            tracker.log(int(steps[r, t]), {f"{label}/{name}": float(col[r, t]) for name, col in columns.items()})
