"""Source policies and convergence thresholds, computed by the same machinery and cached on disk.

* Sources (SPEC §2.5): PPO from scratch on the *source* class, the best evaluation checkpoint kept, checked by
  the homotopy-class oracle to really pass on the source side without colliding, saved with orbax under
  ``<cache>/sources/<digest>/`` with a ``meta.json``. The digest covers everything that determines the source
  (its key, :func:`experiments.pipeline.runkey.source_key`: env, PPO config, task, seeds, pick), so sweeps reuse saved
  ones.
* Thresholds (SPEC §2.4, the paper's rule): the mean of the best evaluation returns of ``n`` from-scratch runs on
  a task; a run has converged at the first evaluation with return ≥ threshold − margin (margin 2). Cached as
  JSON under ``<cache>/thresholds/``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from eieo_jax import distributions
from eieo_jax.inference import STUCK_SIGMA, reduce_saturation, rollout, saturation_steps
from eieo_jax.ppo import MAJORITY, class_fraction
from eieo_jax.sources import PICKS, SourceRule, select
from envs.core import CLASS_NAMES, run_episode
from envs.spaces import Discrete

@dataclasses.dataclass
class Source:
    """A saved source policy: ``params``, ``meta`` (task, seed, best return, class, digest)."""

    params: Any
    meta: dict


#: a source is reported as saturated when some action dimension is pinned on more than this fraction of steps
PINNED_WARN = 0.5
# a step is *stuck* when the policy's centre lies more than STUCK_SIGMA σ past the box's edge (the library's
# constant, eieo_jax.inference.STUCK_SIGMA, which says why)


@functools.lru_cache(maxsize=16)
def _check_program(trainer):
    """One jitted program: the deterministic episode's summary and, for a continuous policy, per action dimension
    the fraction of live steps pinned at a bound and the mean σ past the box's edge
    (:meth:`eieo_jax.distributions.Gaussian.saturation` and its siblings)."""
    env, dist = trainer.env, trainer.distribution
    continuous = distributions.is_continuous(dist)

    def check(params, env_params):
        key = jax.random.key(0)
        policy = trainer.deterministic_policy(params)
        summary = run_episode(env, policy, key, env_params)[0]
        if not continuous:
            return summary, None

        # the same episode as run_episode's (same key), step by step with the network's outputs
        sat = reduce_saturation(*saturation_steps(trainer, params, env_params, key))
        return summary, {"pinned": sat.pinned, "stuck": sat.stuck, "excess_sigma": sat.excess_sigma}

    return jax.jit(check)


def policy_check(trainer, params, env_params, class_name=None) -> dict:
    """Deterministic episode of ``params`` under ``env_params``: return, collision, homotopy class name
    (``class_name(codes)``; default: the first barrier's ``CLASS_NAMES``) and, for a continuous action space,
    ``pinned`` (per action dimension, the fraction of steps whose deterministic action sits at a bound — the
    Gaussian's mean outside the box, a tanh policy's latent mean past ``atanh(0.98)``) and ``excess_sigma`` (the
    mean over steps of how many σ the policy's centre lies past the box's edge; negative: inside) and ``stuck``
    (the fraction of steps more than ``STUCK_SIGMA`` past it)."""
    summary, sat = _check_program(trainer)(params, env_params)
    codes = [int(c) for c in summary.homotopy_class]
    name = class_name(codes) if class_name else CLASS_NAMES[codes[0]]
    out = {"return": float(summary.ret), "collided": bool(summary.collided), "class": name}
    if sat is not None:
        out["pinned"] = [round(float(x), 3) for x in sat["pinned"]]
        out["stuck"] = [round(float(x), 3) for x in sat["stuck"]]
        out["excess_sigma"] = [round(float(x), 2) for x in sat["excess_sigma"]]
    return out


def saturation_warning(check: dict, limit: float = PINNED_WARN) -> str | None:
    """A warning line when some action dimension of a checked policy is pinned on more than ``limit`` of its
    steps (None otherwise, and for a discrete policy)."""
    bad = [(i, p) for i, p in enumerate(check.get("pinned", [])) if p > limit]
    if not bad:
        return None
    stuck = check.get("stuck", [0.0] * len(check["pinned"]))
    dims = ", ".join(f"dim {i}: {p:.0%} of steps, {check['excess_sigma'][i]:+.1f} σ on average, {stuck[i]:.0%} more "
                     f"than {STUCK_SIGMA:g} σ past" for i, p in bad)
    return (f"WARNING saturated policy: action pinned at its bound on more than {limit:.0%} of steps ({dims}); "
            f"where its centre is far past the bound fine-tuning gets no gradient toward the inside of the box")


def save_source(directory: Path, params: Any, meta: dict) -> None:
    directory = Path(directory).absolute()
    directory.mkdir(parents=True, exist_ok=True)
    ckpt = ocp.StandardCheckpointer()
    ckpt.save(directory / "params", jax.tree.map(np.asarray, params), force=True)  # every process joins (orbax)
    ckpt.wait_until_finished()
    if jax.process_index() == 0:
        (directory / "meta.json").write_text(json.dumps(meta, indent=2))


def load_source(directory: Path, like: Any) -> Source | None:
    """The saved source in ``directory``, restored into the structure of ``like``; None if absent."""
    directory = Path(directory).absolute()
    if not (directory / "meta.json").exists() or not (directory / "params").exists():
        return None
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
    try:
        params = ocp.StandardCheckpointer().restore(directory / "params", abstract)
        meta = json.loads((directory / "meta.json").read_text())
        why = None if isinstance(meta, dict) else f"meta.json holds a {type(meta).__name__}, not an object"
    except Exception as e:  # noqa: BLE001 - name the file and the fix, whatever broke it
        why = type(e).__name__
    if why:
        raise CacheDamaged(f"the cached source {directory} cannot be read ({why}); delete that directory "
                           f"(rm -r {directory}) and rerun: the sweep trains it again")
    return Source(params=params, meta=meta)


#: the fields of a sweep's source ``meta.json`` that the sweep reads, and their types
META_FIELDS = {"seed": int, "digest": str, "check": dict, "best_return": (int, float)}


def check_sweep_sources(directory: Path, found: list[Source]) -> None:
    """:class:`CacheDamaged` naming the directory and its ``rm`` when a cached set's ``meta.json`` lacks a field
    the sweep reads (:data:`META_FIELDS`, the check's class and collision) or holds it with the wrong type."""
    for j, src in enumerate(found):
        meta, why = src.meta, None
        for name, kind in META_FIELDS.items():
            if not isinstance(meta.get(name), kind) or isinstance(meta.get(name), bool):
                why = f"its {name} is {meta.get(name)!r}"
                break
        else:
            if not isinstance(meta["check"].get("class"), str) or not isinstance(meta["check"].get("collided"), bool):
                why = "its check has no class or collided"
        if why:
            raise CacheDamaged(f"the cached source {Path(directory) / f's{j}'} has a meta.json of the wrong shape "
                               f"({why}); delete that directory (rm -r {directory}) and rerun: the sweep trains it "
                               f"again")


class CacheDamaged(RuntimeError):
    """A cached source or threshold file that cannot be read; the message names it and how to rebuild it."""


def load_thresholds(path: Path) -> dict | None:
    """The cached thresholds ``{task name: finite number}`` in ``path`` (None if absent); anything else there is
    :class:`CacheDamaged` naming the file and its ``rm``."""
    if not path.exists():
        return None
    try:
        payload = json.loads(path.read_text())
        why = None
        if not isinstance(payload, dict):
            why = f"it holds a {type(payload).__name__}, not an object of task: threshold"
        else:
            bad = [k for k, v in payload.items()
                   if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)]
            why = f"task(s) {bad} have no finite number" if bad else None
    except (OSError, ValueError) as e:
        why = type(e).__name__
    if why:
        raise CacheDamaged(f"the cached thresholds {path} cannot be read ({why}); delete the file (rm {path}) and "
                           f"rerun: the sweep calibrates them again")
    return payload


def save_thresholds(path: Path, payload: dict) -> None:
    """Written to a temporary file and renamed, so that a crash or a full disk never leaves half a cache file."""
    if jax.process_index():  # process 0 writes for a multi-process sweep
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(payload, indent=2))
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    tmp.replace(path)


def candidate_row(index: int, candidate: dict, want_class: str) -> dict:
    """The library's candidate row (the fields of :func:`eieo_jax.sources.candidate_rows` that its rule and order
    read) of a sweep candidate, so that the sweep passes and picks its sources by the library's
    :class:`~eieo_jax.sources.SourceRule` and :func:`~eieo_jax.sources.select`, not a twin of them.

    ``return``: the run's best training-time evaluation (``best_return``: the table's own evaluation, sampled actions
    where the table evaluates so). ``class_fraction`` / ``clean_fraction``: over the candidate's scoring episodes
    (``candidate["score"]``, from :func:`score_episodes`, ``sweep --source-episodes N``) or, by default, its one
    deterministic check episode (:func:`policy_check`: 0 or 1, the reference's check). ``pinned``: the check's."""
    check = candidate["check"]
    score = candidate.get("score")
    if score is None:
        in_class = float(check["class"] == want_class)
        score = {"class_fraction": in_class, "clean_fraction": in_class * float(not check["collided"])}
    return {"index": index, "diverged": bool(candidate.get("diverged", False)),
            "return": float(candidate["best_return"]), "class_fraction": score["class_fraction"],
            "clean_fraction": score["clean_fraction"], "pinned": check.get("pinned")}


def source_rule(bar: float | None = None) -> SourceRule:
    """The sweep's rule: more than half of the scoring episodes (by default the one check episode) on the source
    side without touching the barrier, and, where the table sets a bar (``TableDef.source_bar``), a best
    training-time evaluation of at least ``bar``."""
    return SourceRule(quorum=MAJORITY, min_return=-float("inf") if bar is None else float(bar))


def passes(candidate: dict, want_class: str, bar: float | None = None) -> bool:
    """A candidate passes the source check (:func:`source_rule` on its :func:`candidate_row`): it did not diverge,
    its check episode (or most of its scoring episodes) is in ``want_class`` without colliding, and its best
    training-time evaluation reached ``bar`` where the table sets one."""
    return source_rule(bar).passes(candidate_row(0, candidate, want_class))


def pinned_share(candidate: dict) -> float:
    """The candidate's most saturated action dimension: its share of steps with the action at a bound (0 for a
    check without the field, e.g. a discrete action space)."""
    return max(candidate["check"].get("pinned") or [0.0])


#: how :func:`pick_sources` orders the candidates that pass (``sweep --source-pick``): the library's
#: :data:`eieo_jax.sources.PICKS`
PICK_ORDERS = PICKS


def pick_sources(candidates: list[dict], want_class: str, k: int, require_class: bool,
                 by: str = "return", bar: float | None = None) -> list[dict]:
    """Up to ``k`` candidates among those that pass (:func:`passes`), each marked ``class_ok``, in the library's
    order (:func:`eieo_jax.sources.select`): ``by="return"`` the best returns first; ``by="steerable"`` the least
    saturated first (:func:`pinned_share`), ties by return.

    ``candidates``: dicts with ``seed``, ``best_return`` and ``check`` (from :func:`policy_check`; ``score`` from
    :func:`score_episodes` where the sweep scores over several episodes). When none passes: ``RuntimeError`` if
    ``require_class``, otherwise the ``k`` best returns, marked unverified (quick mode)."""
    if by not in PICK_ORDERS:
        raise ValueError(f"pick_sources: by must be one of {sorted(PICK_ORDERS)}, got {by!r}")
    rows = [candidate_row(i, c, want_class) for i, c in enumerate(candidates)]
    ok = select(rows, source_rule(bar), k, by)
    if ok:
        return [dict(candidates[i], class_ok=True) for i in ok]
    if require_class:
        seen = [(c["seed"], "diverged" if c.get("diverged") else c["check"]["class"], c["check"]["collided"],
                 round(c["best_return"], 2)) + ((c["score"]["clean_fraction"],) if "score" in c else ())
                for c in candidates]
        fields = "seed, class, collided, best return" + (", clean fraction" if any("score" in c for c in candidates)
                                                           else "")
        raise RuntimeError(
            f"no source candidate passes on the {want_class} side without colliding"
            + (f" and with a best evaluation >= {bar:g}" if bar is not None else "")
            + f" ({fields}): {seen}; train more candidates (--source-candidates, --source-rounds) or a longer budget")
    usable = [c for c in candidates if not c.get("diverged")] or candidates
    return [dict(c, class_ok=False) for c in sorted(usable, key=lambda c: -c["best_return"])[:k]]


def score_episodes(trainer, params: Any, env_params: Any, class_name, want_class: str, episodes: int) -> dict:
    """``sweep --source-episodes N``: the deterministic policy of ``params`` over ``episodes`` episodes of
    ``env_params`` (:func:`eieo_jax.inference.rollout`, resets from a fixed key, the same for every candidate):
    ``episodes``, the mean ``return``, the ``class_fraction`` of episodes whose class (``class_name(codes)``;
    default: the first barrier's ``CLASS_NAMES``) is ``want_class`` and the ``clean_fraction`` of those that also
    never touched an active barrier cell."""
    summary = jax.device_get(rollout(trainer, params, env_params, jax.random.key(1), episodes).summary)
    names = [class_name([int(c) for c in codes]) if class_name else CLASS_NAMES[int(codes[0])]
             for codes in np.asarray(summary.homotopy_class)]
    hit = np.array([n == want_class for n in names])
    clean = hit & ~np.asarray(summary.collided, bool)
    return {"episodes": int(episodes), "return": round(float(np.mean(summary.ret)), 4),
            "class_fraction": round(float(hit.mean()), 4), "clean_fraction": round(float(clean.mean()), 4)}


def save_sources(directory: Path, found: list[Source]) -> None:
    """``found[j]`` under ``directory/s<j>/``, then an index ``directory/sources.json`` (written last: a crash
    before it leaves no half-saved set that :func:`load_sources` would take)."""
    directory = Path(directory)
    for j, src in enumerate(found):
        save_source(directory / f"s{j}", src.params, src.meta)
    if jax.process_index() == 0:
        (directory / "sources.json").write_text(json.dumps({"n": len(found)}))


def load_sources(directory: Path, like: Any) -> list[Source] | None:
    """The saved set of sources in ``directory`` (see :func:`save_sources`); None if absent or incomplete."""
    index = Path(directory) / "sources.json"
    if not index.exists():
        return None
    try:
        n = json.loads(index.read_text()).get("n")
    except (OSError, ValueError, AttributeError) as e:
        n = e
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise CacheDamaged(f"the cached sources' index {index} cannot be read (it must be {{\"n\": <count>}}); delete "
                           f"that directory (rm -r {directory}) and rerun: the sweep trains them again")
    found = [load_source(Path(directory) / f"s{j}", like) for j in range(n)]
    return None if any(f is None for f in found) else found


def unusable_for(found: list[Source], quick: bool) -> str | None:
    """Why a cached set of sources may not serve a sweep (None: it may). A full sweep takes only sources that
    passed the source-class check and were not made by a ``--quick`` sweep (``meta["quick"]``; older entries
    without it are judged by their check alone); a quick sweep takes any."""
    if quick:
        return None
    failed = [j for j, src in enumerate(found) if not src.meta.get("class_ok", True)]
    if failed:
        return f"source(s) {failed} failed the source-class check (kept by a --quick sweep)"
    if any(src.meta.get("quick") for src in found):
        return "it was made by a --quick sweep"
    return None


# ---- policies that must fail: the physics tables' sanity rows ----------------------------------------------------

@functools.lru_cache(maxsize=8)
def _null_policies(space) -> dict:
    """``{"zero": policy, "uniform": policy}`` for an action space: the zero action (a ``Discrete`` space's
    action 0, the lander's no-op) and a uniform sample of the space every step. Cached per space, so the
    policies keep their identity and :func:`_episodes_program` compiles once per table."""
    dtype = lambda obs: jnp.int32 if isinstance(space, Discrete) else obs.dtype  # noqa: E731
    return {"zero": lambda obs, key: jnp.zeros(space.shape, dtype(obs)),
            "uniform": lambda obs, key: space.sample(key, dtype(obs))}


@functools.lru_cache(maxsize=32)
def _episodes_program(env, policy):
    """``(keys f[E], task) -> EpisodeSummary[E]``, jitted once per env and policy: the task is an argument, so
    every column of a table shares the program."""
    return jax.jit(jax.vmap(lambda k, task: run_episode(env, policy, k, task)[0], in_axes=(0, None)))


def sanity_check(env, task, threshold: float, target_code, episodes: int, key: jax.Array,
                 class_name=None, extra: dict | None = None) -> dict:
    """The zero-action and the uniform-random policy scored by a table's own rule on its target ``task``: the mean
    return of ``episodes`` episodes (seeded from ``key``) against ``threshold`` and, unless ``target_code`` is
    None, the fraction of its episodes in the target class against the loop's quorum (``eieo_jax.ppo.MAJORITY``:
    the success rule of :mod:`eieo_jax.loop`). Both must fail for the table to measure anything. ``extra``: more
    ``{name: policy(obs, key)}`` to score (a table's own, e.g. the Ant standing still). Returns
    ``{name: {"return", "class" (the last episode's), "class_fraction", "success"}}``."""
    out = {}
    for name, policy in {**_null_policies(env.action_space), **(extra or {})}.items():
        keys = jax.random.split(jax.random.fold_in(key, len(out)), episodes)
        summary = _episodes_program(env, policy)(keys, task)
        ret = float(jnp.mean(summary.ret))
        classes = np.asarray(summary.homotopy_class).reshape(episodes, -1)
        codes = classes[-1]
        wanted = np.zeros(classes.shape[1], np.int32) if target_code is None else np.asarray(target_code)
        fraction = float(class_fraction(jnp.asarray(classes), jnp.asarray(wanted)))
        out[name] = {"return": ret, "class": (class_name(codes) if class_name else codes.tolist()),
                     "class_fraction": round(fraction, 4),
                     "success": bool(ret >= threshold and fraction >= MAJORITY)}
    return out
