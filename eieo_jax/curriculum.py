"""Ease-In-Ease-Out curricula: stage tables, the stage rule, and the pure ``advance`` step (DESIGN §4).

A curriculum is a :class:`Curriculum`: ``K`` rows of ``EnvParams`` — row 0 the relaxed task (barrier penalty
removed, the barrier states kept), the last row the target task — with a threshold and a step cap per row. The
trainer keeps the stage index in its state and gathers the row by traced indexing, so one compiled program serves
every schedule with the same number of rows (pad shorter ones with :func:`pad`).

When a stage ends is decided by :func:`advance` from a :class:`StageProgress` (per-stage best, plateau and
collapse counters) and the run's traced :class:`StageRule`. A non-target stage ends when

* (a) its deterministic return reaches the row's threshold (``+inf`` = no threshold; the relaxed row has none by
  default, intermediate rows may have one; only the target needs the target threshold), or
* (b) it has plateaued: no gain above ``δ`` over the last ``W`` evaluations, or
* (c) it has used its step cap (``Curriculum.caps``; 0 = none),

and the next stage starts from the stage-best parameters. A return that stays below ``best − Δ`` for ``N``
evaluations rolls the parameters back to the stage best (optional). The target stage never ends; success is
decided separately, by the target evaluation. Three settings of the one mechanism (:meth:`StageRule.online`,
:meth:`StageRule.threshold_only`, :meth:`StageRule.reference`) cover our default, the rule of earlier versions
and the reference's fixed-steps protocol; they are traced, so they can share one compiled program.

Builders validate the schedule on the host, before anything is traced, and raise ``ValueError`` naming the bad
value:

* :func:`reward_weight` — penalty ``α_k·M`` with ``0 < α_1 < … < α_K = 1``;
* :func:`barrier_scale` — the barrier grows continuously (Nav1 sizes ``[4, 7]``), ending at the target size;
* :func:`barrier_widths` — several barriers grow (Nav2 ``(lower, upper)`` widths, SPEC §3.5 forward/backward);
* :func:`barrier_set` — nested barrier-cell masks ``S_b1 ⊂ … ⊂ S_bK = S_b``.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from eieo_jax import validate

# ---- the stage table ------------------------------------------------------------------------------------------


@struct.dataclass
class Curriculum:
    """A table of ``K`` stages (stage 0 the relaxed task, stage ``n_stages − 1`` the target).

    stages: ``EnvParams`` whose leaves have a leading ``[K]`` axis.
    thresholds: f[K] — deterministic-eval return at which a stage ends (rule (a)); ``+inf`` = none. The last
        real row's is unused (the target stage never ends).
    caps: i32[K] — env steps after which a stage ends (rule (c)); 0 = no cap.
    n_stages: i32[] — real stages (≤ K); rows past it pad the table and are never reached.
    """

    stages: Any
    thresholds: jax.Array
    caps: jax.Array
    n_stages: jax.Array

    @classmethod
    def single(cls, env_params: Any, threshold: float = float("inf")) -> "Curriculum":
        """Train on one task (``K = 1``)."""
        return cls(stages=jax.tree.map(lambda x: jnp.asarray(x)[None], env_params),
                   thresholds=jnp.full((1,), threshold, jnp.float32), caps=jnp.zeros((1,), jnp.int32),
                   n_stages=jnp.asarray(1, jnp.int32))

    def row(self, k: jax.Array) -> Any:
        """``EnvParams`` of stage ``k`` (traced index)."""
        return jax.tree.map(lambda x: x[k], self.stages)

    def with_caps(self, caps: Sequence[int] | int) -> "Curriculum":
        """The table with step caps ``caps`` (one per row, or one for all; 0 = none)."""
        k = self.thresholds.shape[0]
        host = validate.array("stage caps", caps)
        if host.ndim > 1 or host.ndim == 1 and host.shape[0] not in (1, k):
            raise ValueError(f"stage caps must be one per row ({k}) or one for all, got {host.tolist()}")
        if host.dtype.kind == "b" or np.any(host != np.round(host)):
            raise ValueError(f"stage caps must be whole numbers of env steps, got {host.tolist()}")
        caps = [validate.steps(f"stage caps[{i}] (env steps; 0 = no cap)", int(c))
                for i, c in enumerate(np.broadcast_to(host, (k,)).tolist())]
        return self.replace(caps=jnp.asarray(caps, jnp.int32))


def insert_midpoint(curriculum: Curriculum, k: jax.Array) -> Curriculum:
    """Insert a stage before row ``k`` (``k ≥ 1``) whose penalty weight is the midpoint of rows ``k − 1`` and
    ``k`` (row 0, the relaxed task, counts as weight 0); rows ``k…`` shift down by one, the last row of the table
    is dropped (callers insert only while ``n_stages < K``). The new row is row ``k`` with ``barrier_alpha``
    replaced, and row ``k``'s threshold and cap. Pure and traceable (``k`` may be traced)."""
    rows = curriculum.thresholds.shape[0]
    idx = jnp.arange(rows)
    src = jnp.where(idx <= k, idx, idx - 1)
    stages = jax.tree.map(lambda x: x[src], curriculum.stages)
    alpha = curriculum.stages.barrier_alpha
    prev = jnp.where(k - 1 >= 1, alpha[jnp.maximum(k - 1, 0)], jnp.zeros((), alpha.dtype))
    mid = (prev + alpha[k]) / 2
    stages = stages.replace(barrier_alpha=jnp.where(idx == k, mid, stages.barrier_alpha))
    return Curriculum(stages=stages, thresholds=curriculum.thresholds[src], caps=curriculum.caps[src],
                      n_stages=curriculum.n_stages + 1)


# ---- the stage rule -------------------------------------------------------------------------------------------

#: why a stage ended (``UpdateRecord.end_reason``; 0 = it did not end at this evaluation)
END_NONE, END_THRESHOLD, END_PLATEAU, END_CAP = 0, 1, 2, 3
END_NAMES = ("", "threshold", "plateau", "cap")

#: ``StageRule.relax_gate``: what the relaxed stage's plateau waits for — nothing; an evaluation in the target class
#: (with the row's threshold reached); one that has left the source class (any other class, "through" included)
RELAX_GATES = {"none": 0, "target": 1, "left": 2}
#: ``StageRule.stage_gate``: a non-target stage ends by threshold or plateau always, or only once its evaluation has
#: left the source class
STAGE_GATES = {"none": 0, "left": 1}
#: ``StageRule.plateau_watch``: a plateau is the stage evaluation's alone, or the target evaluation's as well
PLATEAU_WATCHES = {"stage": 0, "stage+target": 1}
RELAX_NONE, RELAX_TARGET, RELAX_LEFT = (RELAX_GATES[k] for k in ("none", "target", "left"))
STAGE_ANY, STAGE_LEFT = STAGE_GATES["none"], STAGE_GATES["left"]
WATCH_STAGE, WATCH_TARGET = PLATEAU_WATCHES["stage"], PLATEAU_WATCHES["stage+target"]


def _choice(field: str, value: str, choices: dict[str, int]) -> jax.Array:
    if value not in choices:
        raise ValueError(f"StageRule.{field} must be one of {sorted(choices)}, got {value!r}")
    return jnp.asarray(choices[value], jnp.int32)


@struct.dataclass
class StageRule:
    """When a curriculum stage ends and what the next one starts from. Traced per run (every leaf an array), so
    runs with different rules share one compiled program. Build it with :meth:`make` or a preset, which take the
    three gates by name.

    plateau_window: i32[] — ``W``: a stage has plateaued when ``W`` evaluations in a row brought no gain above
        ``δ`` over the best return at the last gain (0 = no plateau rule).
    plateau_delta: f32[] — ``δ`` as a fraction of ``scale``.
    rollback_window: i32[] — ``N``: roll the parameters back to the stage best (fresh optimiser state) after
        ``N`` evaluations in a row below ``best − Δ`` (0 = never).
    rollback_drop: f32[] — ``Δ`` as a fraction of ``scale``.
    from_best: bool[] — the next stage starts from the stage-best parameters (else from the last ones).
    relax_gate: i32[] — :data:`RELAX_GATES`. With a gate (``"target"`` or ``"left"``) the relaxed stage (stage 0)
        is trained to a plateau that counts only once its evaluation passes the gate and its best return has
        reached the row's threshold (a gate, not an end: the relaxed stage never ends by threshold). Its purpose is
        a well-trained relaxed policy that has moved into the target class, which its return alone cannot show (on
        Navigation 1 left and right differ only in the first ~30 steps' annealed homotopy term; on Navigation 2 the
        first evaluation above 3000 can still be inside the upper barrier). ``"left"`` asks only that the
        evaluation has left the source class, for tasks whose relaxed optimum passes through the removed barrier
        and whose relaxed reward prefers no side (Lunar Lander). The cap still applies.
    stage_gate: i32[] — :data:`STAGE_GATES`. ``"left"``: a non-target stage ends by threshold or plateau only once
        its evaluation has left the source class (the rule of earlier versions; the reference never tested classes
        on stages).
    plateau_watch: i32[] — :data:`PLATEAU_WATCHES`. ``"stage+target"``: a stage has plateaued only when the
        *target* evaluation (made after every update anyway) has also gone ``W`` evaluations without a gain above
        ``δ``: a stage goes on while it still improves the policy on the task that counts.
    scale: f32[] — return scale of ``δ`` and ``Δ`` (the sweep uses ``|target threshold|``: 3000 on Navigation 2,
        ≈ 60 on Navigation 1), so one setting serves every table.
    relax_streak: i32[] — with a relaxed gate, the relaxed plateau also needs the last ``relax_streak``
        evaluations in a row to pass it (0 = off: the current evaluation alone), a class that the relaxed policy
        holds rather than touches.
    relax_return: bool[] — with a relaxed gate, the relaxed plateau also needs the stage's best return to have
        reached the row's threshold (default True); False gates it by the class alone (``sweep --relax-return
        off``; until 2026-12-25 written as a ``+inf`` relaxed threshold). Without a gate it is not read.

    The sweep's stage-rule flags name these fields one to one (``--plateau-window``, ``--plateau-delta``,
    ``--rollback-window``, ``--rollback-drop``, ``--from-best``, ``--relax-gate``, ``--stage-gate``,
    ``--plateau-watch``, ``--relax-streak``, ``--relax-return``); ``scale`` is the table's threshold.
    """

    plateau_window: jax.Array
    plateau_delta: jax.Array
    rollback_window: jax.Array
    rollback_drop: jax.Array
    from_best: jax.Array
    relax_gate: jax.Array
    stage_gate: jax.Array
    plateau_watch: jax.Array
    scale: jax.Array
    relax_streak: jax.Array
    #: a default, so that a rule at it keeps every run key made before the field (experiments.pipeline.runkey.lean)
    relax_return: jax.Array = True

    @classmethod
    def make(cls, plateau_window: int = 0, plateau_delta: float = 0.0, rollback_window: int = 0,
             rollback_drop: float = 0.0, from_best: bool = True, relax_gate: str = "none", stage_gate: str = "none",
             plateau_watch: str = "stage", scale: float = 1.0, relax_streak: int = 0,
             relax_return: bool = True) -> "StageRule":
        """The rule from host values (gates by name); raises ``ValueError`` naming a bad value."""
        for name, v in (("plateau_window", plateau_window), ("rollback_window", rollback_window),
                        ("relax_streak", relax_streak)):
            validate.integer(f"StageRule.{name} (evaluations; 0 = off)", v, lo=0, hi=2**31 - 1)
        for name, v in (("plateau_delta", plateau_delta), ("rollback_drop", rollback_drop), ("scale", scale)):
            validate.number(f"StageRule.{name}", v, 0.0)
        validate.boolean("StageRule.from_best", from_best)
        validate.boolean("StageRule.relax_return", relax_return)
        i, f = (lambda v: jnp.asarray(v, jnp.int32)), (lambda v: jnp.asarray(v, jnp.float32))
        return cls(plateau_window=i(plateau_window), plateau_delta=f(plateau_delta),
                   rollback_window=i(rollback_window), rollback_drop=f(rollback_drop),
                   from_best=jnp.asarray(from_best, bool), relax_gate=_choice("relax_gate", relax_gate, RELAX_GATES),
                   stage_gate=_choice("stage_gate", stage_gate, STAGE_GATES),
                   plateau_watch=_choice("plateau_watch", plateau_watch, PLATEAU_WATCHES), scale=f(scale),
                   relax_streak=i(relax_streak), relax_return=jnp.asarray(relax_return, bool))

    @classmethod
    def online(cls, scale: float = 1.0, **overrides) -> "StageRule":
        """Our default: a stage ends at its threshold, at a plateau (``W`` = 20 evaluations without a gain above
        ``δ`` = 1 % of ``scale``) or at its cap; the relaxed stage's plateau counts only in the target class and
        above its threshold (``relax_gate = "target"``); the next stage starts from the stage best; no rollback.

        The measurements behind each choice (plateau window and δ, the relaxed gate against a gate on the class
        alone, rollback) are in ``experiments/results/stage_rule_probe.md`` and
        ``experiments/results/relax_gate_nav1.md``, read in ``docs/results.md``.
        """
        return cls.make(**{**dict(plateau_window=20, plateau_delta=0.01, rollback_window=0, rollback_drop=0.25,
                                  relax_gate="target", scale=scale), **overrides})

    @classmethod
    def threshold_only(cls, **overrides) -> "StageRule":
        """The rule of earlier versions: a stage ends only at its threshold, once it has left the source class;
        the next stage starts from the last parameters (no plateau, no cap, no rollback)."""
        return cls.make(**{**dict(from_best=False, stage_gate="left"), **overrides})

    @classmethod
    def reference(cls, **overrides) -> "StageRule":
        """The reference's protocol (SPEC §1.3, §3.5): stages end only at their caps (fixed steps per stage; give
        the table ``+inf`` thresholds) and the next starts from the stage best (our stand-in for ``find_best``,
        which took the lowest-return checkpoint within 100 of the stage maximum — a choice that needs the stage's
        future maximum)."""
        return cls.make(**{**dict(from_best=True), **overrides})


@struct.dataclass
class StageProgress:
    """Per-stage bookkeeping (scalars).

    start: i32[] env steps at which the stage began. best_return: f32[] best evaluation of the stage so far,
    best_step: i32[] its env steps. gain_ref: f32[] best return at the last gain above ``δ``; since_gain: i32[]
    evaluations since. below: i32[] evaluations in a row below ``best − Δ``. target_gain_ref, target_since_gain:
    the same gain bookkeeping for the target evaluation (``plateau_watch``). in_target_streak: i32[]
    evaluations in a row that passed the relaxed gate (``StageRule.relax_streak``).
    """

    start: jax.Array
    best_return: jax.Array
    best_step: jax.Array
    gain_ref: jax.Array
    since_gain: jax.Array
    below: jax.Array
    target_gain_ref: jax.Array
    target_since_gain: jax.Array
    in_target_streak: jax.Array

    @classmethod
    def fresh(cls, steps: jax.Array) -> "StageProgress":
        zero = jnp.zeros((), jnp.int32)
        ninf = jnp.asarray(-jnp.inf, jnp.float32)
        return cls(start=jnp.asarray(steps, jnp.int32), best_return=ninf, best_step=jnp.asarray(steps, jnp.int32),
                   gain_ref=ninf, since_gain=zero, below=zero, target_gain_ref=ninf, target_since_gain=zero,
                   in_target_streak=zero)


@struct.dataclass
class StageEval:
    """What one evaluation tells the stage rule (scalars, any may be traced).

    ret: f32[] the current stage's deterministic return. steps: i32[] env steps consumed so far. left_source:
    bool[] its trajectory has left the source class (differs on at least one barrier; True where the run names
    none). in_target: bool[] it is in the target class (True where the run names none). target_ret: f32[] the
    target evaluation's return (read only with ``plateau_watch = "stage+target"``).
    """

    ret: jax.Array
    steps: jax.Array
    left_source: jax.Array = True
    in_target: jax.Array = True
    target_ret: jax.Array = -jnp.inf


@struct.dataclass
class StageSpot:
    """Where the run stands in its table. threshold: f32[] and cap: i32[] the current row's (rules (a) and (c));
    relaxed: bool[] the row is the relaxed stage; may_end: bool[] the stage may end now (False for the target stage,
    the evaluation before training and a failed run)."""

    threshold: jax.Array
    cap: jax.Array
    relaxed: jax.Array = False
    may_end: jax.Array = True


@struct.dataclass
class StageStep:
    """What :func:`advance` decided after one evaluation.

    progress: the updated :class:`StageProgress` (of the same stage; the caller starts a fresh one on an end).
    improved: bool[] a new stage best (the caller copies the parameters). rollback: bool[] restore the stage best.
    end_reason: i32[] ``END_*``: why the stage ends now (``END_NONE``: it goes on).
    """

    progress: StageProgress
    improved: jax.Array
    rollback: jax.Array
    end_reason: jax.Array


def advance(progress: StageProgress, seen: StageEval, spot: StageSpot, rule: StageRule) -> StageStep:
    """One evaluation of the current stage: update its best, plateau and collapse counters and decide whether it
    ends (threshold, plateau or cap; the module docstring). Pure and traceable; every leaf may be traced."""
    ret = jnp.where(jnp.isfinite(seen.ret), seen.ret, -jnp.inf).astype(jnp.float32)
    improved = ret > progress.best_return
    best = jnp.maximum(progress.best_return, ret)
    gain = ret > progress.gain_ref + rule.plateau_delta * rule.scale
    since_gain = jnp.where(gain, 0, progress.since_gain + 1)
    target_ret = jnp.where(jnp.isfinite(seen.target_ret), seen.target_ret, -jnp.inf).astype(jnp.float32)
    t_gain = target_ret > progress.target_gain_ref + rule.plateau_delta * rule.scale
    t_since = jnp.where(t_gain, 0, progress.target_since_gain + 1)
    below = jnp.where(ret < best - rule.rollback_drop * rule.scale, progress.below + 1, 0)
    rollback = (rule.rollback_window > 0) & (below >= rule.rollback_window)
    progress = progress.replace(
        best_return=best, best_step=jnp.where(improved, seen.steps, progress.best_step),
        gain_ref=jnp.where(gain, ret, progress.gain_ref), since_gain=since_gain,
        below=jnp.where(rollback, 0, below),
        target_gain_ref=jnp.where(t_gain, target_ret, progress.target_gain_ref), target_since_gain=t_since)

    gated = (rule.relax_gate != RELAX_NONE) & spot.relaxed  # the relaxed threshold gates its plateau, ends nothing
    passes = jnp.where(rule.relax_gate == RELAX_LEFT, seen.left_source, seen.in_target)
    streak = jnp.where(passes, progress.in_target_streak + 1, 0).astype(jnp.int32)
    progress = progress.replace(in_target_streak=streak)
    held = passes & (streak >= rule.relax_streak)
    class_ok = (seen.left_source | (rule.stage_gate == STAGE_ANY)) & (held | ~gated)
    by_threshold = (ret >= spot.threshold) & class_ok & ~gated
    target_flat = (t_since >= rule.plateau_window) | (rule.plateau_watch == WATCH_STAGE)
    # +inf: no threshold, no gate; relax_return False: the class alone gates the relaxed plateau
    above = (best >= spot.threshold) | ~jnp.isfinite(spot.threshold) | ~gated | ~rule.relax_return
    by_plateau = (rule.plateau_window > 0) & (since_gain >= rule.plateau_window) & target_flat & class_ok & above
    by_cap = (spot.cap > 0) & (seen.steps - progress.start >= spot.cap)
    reason = jnp.select([by_threshold, by_plateau, by_cap], [END_THRESHOLD, END_PLATEAU, END_CAP], END_NONE)
    reason = jnp.where(spot.may_end, reason, END_NONE).astype(jnp.int32)
    return StageStep(progress=progress, improved=improved, rollback=rollback & (reason == END_NONE),
                     end_reason=reason)


# ---- builders -------------------------------------------------------------------------------------------------
def relaxed(target: Any) -> Any:
    """The relaxed task: the target with every barrier cell's penalty off (never a zero-size barrier)."""
    return target.replace(barrier_mask=jnp.zeros_like(target.barrier_mask))


def _table(rows: Sequence[Any], thresholds: Sequence[float]) -> Curriculum:
    if len(thresholds) != len(rows):
        raise ValueError(f"need one threshold per stage: {len(rows)} stages (relaxed stage included), "
                         f"got {len(thresholds)} thresholds")
    if not validate.traced(thresholds):  # ±inf are meaningful (+inf: no threshold), NaN never is
        validate.array("stage thresholds", thresholds, ndim=1, finite=False)
    return Curriculum(
        stages=jax.tree.map(lambda *x: jnp.stack(x), *rows),
        thresholds=jnp.asarray(thresholds, jnp.float32),
        caps=jnp.zeros((len(rows),), jnp.int32),
        n_stages=jnp.asarray(len(rows), jnp.int32),
    )


def _increasing(values: Sequence[float], name: str, last: float, lower: float = 0.0) -> list[float]:
    values = [validate.number(f"{name}[{i}]", v) for i, v in enumerate(values)]
    if not values:
        raise ValueError(f"{name} schedule is empty; it must end at the target value {last}")
    for i, v in enumerate(values):
        prev = lower if i == 0 else values[i - 1]
        if not v > prev:
            raise ValueError(f"{name} schedule must be strictly increasing from {lower}: "
                             f"{name}[{i}] = {v} after {prev} in {values}")
    if not np.isclose(values[-1], last):
        raise ValueError(f"{name} schedule must end at the target value {last}, got {values[-1]} in {values}")
    return values


def reward_weight(target: Any, alphas: Sequence[float], thresholds: Sequence[float]) -> Curriculum:
    """Relaxed stage, then the target with penalty weights ``alphas`` (increasing, ending at 1).

    ``thresholds``: one per stage including the relaxed one (``len(alphas) + 1``)."""
    alphas = _increasing(alphas, "alpha", 1.0)
    rows = [relaxed(target)] + [target.replace(barrier_alpha=jnp.asarray(a, target.barrier_alpha.dtype))
                                for a in alphas]
    return _table(rows, thresholds)


def barrier_scale(target: Any, values: Sequence[float], thresholds: Sequence[float],
                  field: str = "barrier_size") -> Curriculum:
    """Relaxed stage, then the full penalty on a barrier grown through ``values`` of ``field`` (increasing,
    ending at the target's value). Nav1 size 7: ``barrier_scale(target, [4, 7], ...)``."""
    full = np.asarray(getattr(target, field))
    if full.ndim != 0:
        raise ValueError(f"barrier_scale needs a scalar field; {field!r} has shape {full.shape}")
    values = _increasing(values, field, float(full))
    dtype = getattr(target, field).dtype
    rows = [relaxed(target)] + [target.replace(**{field: jnp.asarray(v, dtype)}) for v in values]
    return _table(rows, thresholds)


def barrier_widths(target: Any, widths: Sequence[Sequence[float]], thresholds: Sequence[float],
                   field: str = "barrier_scale") -> Curriculum:
    """Relaxed stage, then the full penalty on barriers of widths ``widths[k]`` (one vector per stage, e.g.
    Navigation 2's ``(lower, upper)``). Each stage must be ≥ the one before in every component and larger in at
    least one; the last must equal the target's widths. Width 0 removes a barrier."""
    full = np.asarray(getattr(target, field), float)
    rows_w = [np.asarray(w, float) for w in widths]
    if not rows_w:
        raise ValueError(f"{field} schedule is empty; it must end at the target value {full.tolist()}")
    for i, w in enumerate(rows_w):
        if w.shape != full.shape:
            raise ValueError(f"{field}[{i}] = {w.tolist()} has shape {w.shape}, the target's is {full.shape}")
        if np.any(w < 0) or np.any(w > full + 1e-9):
            raise ValueError(f"{field}[{i}] = {w.tolist()} must lie between 0 and the target {full.tolist()}")
        prev = np.zeros_like(full) if i == 0 else rows_w[i - 1]
        if np.any(w < prev) or not np.any(w > prev):
            raise ValueError(f"{field} schedule must grow: stage {i} = {w.tolist()} after {prev.tolist()}")
    if not np.allclose(rows_w[-1], full):
        raise ValueError(f"{field} schedule must end at the target {full.tolist()}, got {rows_w[-1].tolist()}")
    dtype = getattr(target, field).dtype
    rows = [relaxed(target)] + [target.replace(**{field: jnp.asarray(w, dtype)}) for w in rows_w]
    return _table(rows, thresholds)


def barrier_set(target: Any, masks: Sequence[Sequence[bool]], thresholds: Sequence[float]) -> Curriculum:
    """Relaxed stage, then the full penalty on nested cell sets ``masks`` (each a superset of the one before,
    the last equal to the target's mask)."""
    full = np.asarray(target.barrier_mask, bool)
    masks = [np.asarray(m, bool) for m in masks]
    if not masks:
        raise ValueError("barrier-set schedule is empty; it must end at the full barrier set")
    for i, m in enumerate(masks):
        if m.shape != full.shape:
            raise ValueError(f"mask {i} has shape {m.shape}, the barrier has {full.shape} cells")
        if not m.any():
            raise ValueError(f"mask {i} is empty; the relaxed stage is added automatically")
        if i and not np.all(masks[i - 1] <= m):
            raise ValueError(f"barrier sets must be nested: mask {i - 1} is not a subset of mask {i}")
    if not np.array_equal(masks[-1], full):
        raise ValueError("the last barrier set must be the full barrier set (the target's mask)")
    rows = [relaxed(target)] + [target.replace(barrier_mask=jnp.asarray(m)) for m in masks]
    return _table(rows, thresholds)


def single(target: Any, threshold: float = float("inf")) -> Curriculum:
    """No curriculum: train on the target alone (one stage)."""
    return Curriculum.single(target, threshold)


def pad(curriculum: Curriculum, n_rows: int) -> Curriculum:
    """Pad a table to ``n_rows`` by repeating its last row (never reached: ``n_stages`` is unchanged)."""
    k = curriculum.thresholds.shape[0]
    if k > n_rows:
        raise ValueError(f"curriculum has {k} stages, more than the {n_rows} rows of the program")
    idx = jnp.minimum(jnp.arange(n_rows), k - 1)
    return Curriculum(stages=jax.tree.map(lambda x: x[idx], curriculum.stages),
                      thresholds=curriculum.thresholds[idx], caps=curriculum.caps[idx], n_stages=curriculum.n_stages)
