"""What a run's record counts (DESIGN §4): the env steps of the first evaluation that meets the success rule, read
from the record's kept per-update history, so any threshold can be applied afterwards. NumPy only (no JAX): the
pipeline stamps a record's ``solved_at`` with it (:mod:`.autobarrier`), and the report scores every record by it
(:mod:`experiments.report.scoring` re-exports both names)."""

from __future__ import annotations

from typing import Mapping

import numpy as np

#: the loop's class quorum, ``eieo_jax.ppo.MAJORITY`` (more than half of an evaluation's episodes), here without
#: importing JAX (``tests/experiments/tables/test_tables.py`` checks that the two agree)
MAJORITY = 0.5 + 1.0 / 1024


def steps_to_threshold(history: Mapping, threshold: float, required_class: int | None = None) -> int | None:
    """First ``steps`` whose target return is ≥ ``threshold`` (and, if ``required_class`` is given — a code,
    or one code per barrier — whose evaluation is in that homotopy class: more than half of its episodes, from the
    history's ``target_class_fraction``, as the loop's rule; records made before 2026-12-22 have no fractions and
    are read by the class of the evaluation's last episode, their rule then); None if never."""
    rets = np.asarray([-np.inf if r is None else r for r in history["target_return"]])
    ok = rets >= threshold
    if required_class and "target_class_fraction" in history:
        ok &= np.asarray(history["target_class_fraction"], float) >= MAJORITY
    elif required_class:
        seen = np.asarray(history["target_class"]).reshape(len(rets), -1)
        ok &= np.all(seen == np.asarray(required_class).reshape(1, -1), axis=1)
    hit = np.nonzero(ok)[0]
    return int(history["steps"][hit[0]]) if hit.size else None
