"""``ours-auto-barrier``: Ease-In-Ease-Out with the barrier-set schedule built by Algorithm 2, in two phases.

Phase A (one vmapped group): from the source, train on the relaxed task until its stage converges (the usual
stage rule), within half the budget; the policy at that update is the relaxed policy, ``r`` its env steps.
Host: the source's and the relaxed policy's deterministic trajectories on the target go to Algorithm 2
(:func:`eieo_jax.homotopy.find_first_barrier_set`, once per barrier whose side differs between the source and
target classes; the sets are united) and :func:`~eieo_jax.homotopy.nested_schedule` grows ``S_b1`` to the full
set in the plan's number of stages. Phase B (one vmapped group): from the relaxed policy, the barrier-set
curriculum to the target (its first row, the relaxed task, has threshold −∞ and hands over after one update,
which is counted).

Counting: a run's record is phase A's history up to the relaxed policy, then phase B's with ``r`` added to its
steps, cut at the budget — so steps-to-threshold counts every training step from the source on, as for the other
methods. Phase B's program runs the full budget (its tail past ``budget − r`` is discarded): simple, at the
price of compute. A run whose relaxed stage does not converge in phase A, or for which Algorithm 2 finds no
separating set, stops there: it keeps phase A's record, with the reason in ``stopped``, and counts as the budget
unless its target evaluation already succeeded during phase A.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import jax
import numpy as np

import eieo_jax as ej
from eieo_jax import curriculum, homotopy
from envs.core import Trajectory, run_episode
from experiments.pipeline.counting import steps_to_threshold
from experiments.pipeline.runner import Group, RunSpec, run_group, split_batches
from experiments.pipeline.store import Checkpoint


@dataclasses.dataclass
class Pending:
    """An auto-barrier run as the sweep planned it (the curriculum is not known yet)."""

    run_id: str
    meta: dict
    key: jax.Array
    column: Any
    plan: Any
    target: Any
    success: float
    source: Any
    target_class: list | None
    source_class: list | None
    rule: Any = None


def _trajectory(env, trainer, params, env_params) -> Trajectory:
    _, traj = run_episode(env, trainer.deterministic_policy(params), jax.random.key(0), env_params, record=True)
    return traj


def schedule_for(env, target, source_traj, relaxed_traj, target_class, source_class, n_stages: int):
    """Algorithm 2 on every barrier whose side differs; returns (nested masks, first set)."""
    g = env.n_cells // env.n_barriers
    first = np.zeros(env.n_cells, bool)
    for b in range(env.n_barriers):
        if target_class is not None and source_class is not None and target_class[b] == source_class[b]:
            continue
        mask = np.zeros(env.n_cells, bool)
        mask[b * g:(b + 1) * g] = True
        res = homotopy.find_first_barrier_set(env, target.replace(barrier_mask=mask), source_traj, relaxed_traj,
                                              barrier=b)
        first |= res.first_set
    if not first.any():
        raise ValueError("Algorithm 2: the source and target classes agree on every barrier")
    return homotopy.nested_schedule(env, target, first, n_stages), first


def run(tdef, pending: list[Pending], base, out: Path, chunk: int, log, crash, max_batch: int) -> list[dict]:
    # the table's one call: Algorithm 2's finer grid of cells, the pending columns' target tasks and class codes
    grid = tdef.grid(list(dict.fromkeys(p.column for p in pending)), cells=tdef.auto_barrier_cells)
    env = grid.env
    budget = base.total_steps
    n = pending[0].plan.n_stages
    relax_cfg = ej.PPOConfig(**{**base.__dict__, "n_stages": 2,
                                "total_steps": max(base.batch_size, budget // 2 // base.batch_size * base.batch_size)})
    relax_tr = ej.make_train(env, relax_cfg)
    columns = [grid.spec.column(p.column) for p in pending]
    targets = [grid.targets[c.tag] for c in columns]

    # ---- phase A: relax ----
    digest = hashlib.sha1("|".join(p.run_id for p in pending).encode()).hexdigest()[:12]
    ckpt = Path(out) / "checkpoints" / f"auto-barrier-relax-{digest}"
    specs = []
    for p, target in zip(pending, targets):
        thr, caps = p.meta["stage_thresholds"], p.meta.get("stage_caps") or [0]
        cur = curriculum.reward_weight(target, [1.0], [thr[0], thr[-1]]).with_caps(caps[0])
        specs.append(RunSpec(p.run_id + "/relax", p.meta, p.key, ej.make_run(
            relax_tr, p.key, "ours", target, p.success, source_params=p.source.params, curriculum=cur,
            target_class=p.target_class, source_class=p.source_class, rule=p.rule)))
    like_params = jax.tree.map(lambda x: np.zeros((len(specs),) + x.shape, x.dtype), pending[0].source.params)
    if ckpt.with_suffix(".json").exists():
        records_a = json.loads(ckpt.with_suffix(".json").read_text())
        _, relaxed = Checkpoint(f"{ckpt}-params").restore(like_params)
        log(f"[auto-barrier] phase A loaded from {ckpt.name}")
    else:
        res = run_group(Group("auto-barrier-relax", relax_tr, specs), ckpt_dir=out / "checkpoints",
                        chunk_updates=chunk, log=log, crash_after_chunks=crash)
        records_a = res.records
        relaxed = jax.tree.map(lambda x: np.asarray(x[:, 0]), res.final.stage_end_params)
        Checkpoint(f"{ckpt}-params").save(0, relaxed)
        ckpt.with_suffix(".json").write_text(json.dumps(records_a))

    # ---- Algorithm 2 on the host ----
    main_cfg = ej.PPOConfig(**{**base.__dict__, "n_stages": n + 1})
    main_tr = ej.make_train(env, main_cfg)
    specs_b, offsets, done = [], {}, {}
    for i, (p, col, target, rec) in enumerate(zip(pending, columns, targets, records_a)):
        stages = rec["history"]["stage"]
        if 1 not in stages:
            done[p.run_id] = _fail(rec, p, f"relaxed stage did not converge within {relax_cfg.total_steps} steps",
                                   budget)
            continue
        j = stages.index(1) - 1
        r = rec["history"]["steps"][j]
        params = jax.tree.map(lambda x: x[i], relaxed)
        try:
            masks, first = schedule_for(env, target, _trajectory(env, relax_tr, p.source.params, target),
                                        _trajectory(env, relax_tr, params, target),
                                        p.target_class or list(col.target_codes),
                                        p.source_class or list(col.source_codes), n)
        except ValueError as e:
            done[p.run_id] = _fail(rec, p, str(e), budget)
            continue
        thr = p.meta["stage_thresholds"]
        caps = p.meta.get("stage_caps") or [0] * len(thr)
        cur = curriculum.barrier_set(target, masks, [-np.inf] + list(thr[1:])).with_caps([0] + list(caps[1:]))
        run = ej.make_run(main_tr, p.key, "ours", target, p.success, source_params=params, curriculum=cur,
                          target_class=p.target_class, source_class=p.source_class, rule=p.rule)
        run = run.replace(anchor_params=p.source.params)
        meta = {**p.meta, "relax_steps": r, "first_set": np.nonzero(first)[0].tolist(),
                "schedule_sizes": [int(m.sum()) for m in masks]}
        specs_b.append(RunSpec(p.run_id, meta, p.key, run))
        offsets[p.run_id] = (j, r, rec)
    log(f"[auto-barrier] Algorithm 2: {len(specs_b)} schedules, {len(done)} runs stopped in phase A; "
        + ", ".join(f"{s.meta['column']}/s{s.meta['seed']}: |S_b1|={len(s.meta['first_set'])}" for s in specs_b[:6]))

    # ---- phase B: the barrier-set curriculum ----
    if specs_b:
        batches, size = split_batches(specs_b, max_batch, jax.device_count())
        for bi, batch in enumerate(batches):
            name = "auto-barrier" if len(batches) == 1 else f"auto-barrier-{bi + 1}of{len(batches)}"
            for rec in run_group(Group(name, main_tr, batch), ckpt_dir=out / "checkpoints", chunk_updates=chunk,
                                 log=log, crash_after_chunks=crash, pad_to=size).records:
                j, r, rec_a = offsets[rec["run_id"]]
                done[rec["run_id"]] = _join(rec_a, rec, j, r, budget)
    return [done[p.run_id] for p in pending if p.run_id in done]


def _fail(rec: dict, p: Pending, why: str, budget: int) -> dict:
    """Phase A's record as the run's: it stopped there (``stopped`` says why). Not a numerical failure: a target
    evaluation that already succeeded during the relax phase counts; otherwise the run counts as the budget."""
    return {**rec, "run_id": p.run_id, "stopped": why, "budget": budget,
            "solved_at": steps_to_threshold(rec["history"], rec["threshold"], rec.get("target_class"))}


def _join(rec_a: dict, rec_b: dict, j: int, r: int, budget: int) -> dict:
    """Phase A's history up to entry ``j`` (the relaxed policy), then phase B's after its first (duplicate)
    evaluation with ``r`` added to its steps, cut at ``budget``."""
    ha, hb = rec_a["history"], rec_b["history"]
    keep = [k for k in range(1, len(hb["steps"])) if hb["steps"][k] + r <= budget]
    hist = {}
    for name in ha:
        if name in ("inserted", "rolled_back"):  # update indices: phase A's before j, phase B's shifted
            hist[name] = [k for k in ha[name] if k <= j] + [j + 1 + keep.index(k) for k in hb[name] if k in keep]
            continue
        tail = [hb[name][k] for k in keep]
        if name == "steps":
            tail = [s + r for s in tail]
        hist[name] = ha[name][: j + 1] + tail
    out = {**rec_b, "history": hist, "budget": budget}
    out["solved_at"] = steps_to_threshold(hist, rec_b["threshold"], rec_b.get("target_class"))
    traj = dict(rec_b.get("trajectories", {}))
    if "trajectories" in rec_a:
        traj["initial"] = rec_a["trajectories"]["initial"]
        traj["stage_0_end"] = rec_a["trajectories"]["stage_0_end"]
    out["trajectories"] = traj
    return out
