"""Transfer a source policy to a target task with Ease-In-Ease-Out beside the baselines, in one call.

    result = eieo_jax.transfer(env, source_params, target, threshold=60.0, target_class=envs.RIGHT,
                               methods=("ours", "finetune", "random"), curriculum="barrier", seeds=5,
                               config=eieo_jax.PPOConfig(total_steps=100_000))
    print(result.table)          # successes and steps to threshold per method, Welch tests against Ours
    result.records               # one dict per run: method, seed, solved_at, success, final class ...
    result.outputs["ours"]       # the TrainOutput of every seed (history, final state), vmapped

Every method sharing an architecture and loss set runs in one compiled, vmapped program (seeds × methods); a
seed's key is the same for every method (paired runs). A curriculum method (``ours``, ``ours-head``, ...) gets the
stage table named by ``curriculum``:

* ``"barrier"`` — relax (every cell's penalty off), then the full penalty on a barrier grown through ``scales``
  (fractions of the target's ``barrier_scale`` or ``barrier_size``, ending at 1);
* ``"reward"`` — relax, then the barrier weight α through ``alphas`` (ending at 1);
* ``"auto-reward"`` — relax, then α = 1, with a midpoint-α stage inserted inside the jit when a stage is stuck
  for ``budget / rows`` steps (up to ``rows`` stages);
* or a :class:`~eieo_jax.curriculum.Curriculum` of your own.

Success is the target evaluation's return ≥ ``threshold`` (and, with ``target_class``, the trajectory in that
homotopy class); steps-to-threshold count every env step a run spent, the relaxed stage and every stage included.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from eieo_jax import curriculum as curricula
from eieo_jax import validate
from eieo_jax.curriculum import Curriculum
from eieo_jax.loop import TrainOutput, make_train
from eieo_jax.methods import METHODS, get_method, make_run, stack_runs
from eieo_jax.ppo import PPOConfig

CURRICULA = ("barrier", "reward", "auto-reward")


@dataclasses.dataclass
class TransferResult:
    """What :func:`transfer` returns: ``records`` (one dict per run), ``outputs`` (method -> ``TrainOutput`` with a
    leading seed axis), ``summary`` (method -> successes, runs, mean and std steps, failures at the budget, and
    ``p_vs_ours`` from a two-sided Welch test) and ``table`` (the summary as Markdown)."""

    records: list
    outputs: dict
    summary: dict
    table: str
    budget: int


def stage_table(kind: str | Curriculum, target: Any, threshold: float, scales: Sequence[float] = (0.5, 1.0),
                alphas: Sequence[float] = (0.1, 1.0)) -> Curriculum:
    """The curriculum named ``kind`` for ``target`` (see the module docstring); every stage's threshold is the
    target's."""
    if isinstance(kind, Curriculum):
        return kind
    if kind == "barrier":
        field = "barrier_scale" if hasattr(target, "barrier_scale") else "barrier_size"
        full = np.asarray(getattr(target, field), float)
        values = [float(s) * full for s in scales]
        build = curricula.barrier_scale if full.ndim == 0 else curricula.barrier_widths
        return build(target, values, [threshold] * (len(values) + 1), field=field)
    if kind == "reward":
        return curricula.reward_weight(target, alphas, [threshold] * (len(alphas) + 1))
    if kind == "auto-reward":
        return curricula.reward_weight(target, [1.0], [threshold] * 2)
    raise ValueError(f"unknown curriculum {kind!r}; choose one of {CURRICULA} or pass a Curriculum")


def _program(config: PPOConfig, method, rows: int) -> tuple:
    """The static config a method's program needs: its network, the BSS term only when it uses it, and the
    curriculum's rows."""
    return dataclasses.replace(config, network=method.network, with_bss=bool(method.hp.get("bss_eta", 0.0)),
                               n_stages=max(config.n_stages, rows))


def transfer(env, source_params: Any, target: Any, *, threshold: float, methods: Sequence[str] = ("ours", "finetune",
             "random"), curriculum: str | Curriculum = "barrier", seeds: int = 5, config: PPOConfig | None = None,
             target_class=None, source_class=None, scales: Sequence[float] = (0.5, 1.0),
             alphas: Sequence[float] = (0.1, 1.0), rows: int = 6, key: int | jax.Array = 0) -> TransferResult:
    """Run ``methods`` × ``seeds`` from ``source_params`` (Flax params of the default network, e.g. a
    ``TrainOutput.final.best_params``) on ``target`` (the env's params) and tabulate them; see the module
    docstring. ``config``: the learner (``total_steps`` is every run's budget); ``rows``: the most stages an
    ``auto-reward`` table may grow to. Returns a :class:`TransferResult`."""
    config = PPOConfig() if config is None else config
    if not isinstance(config, PPOConfig):
        raise TypeError(f"config must be an eieo_jax.PPOConfig, got {config!r}")
    seeds = validate.integer("seeds", seeds, lo=1)
    methods = _methods(methods)
    validate.number("threshold", threshold, finite=False)  # +inf: never solved; NaN is refused
    if not isinstance(curriculum, (str, Curriculum)):
        raise TypeError(f"curriculum must be one of {CURRICULA} or an eieo_jax.Curriculum, got {curriculum!r}")
    table = stage_table(curriculum, target, threshold, scales, alphas)
    auto = isinstance(curriculum, str) and curriculum == "auto-reward"
    n_rows = validate.integer("rows", rows, lo=2) if auto else int(table.thresholds.shape[0])
    if isinstance(key, (bool, np.bool_)) or not isinstance(key, (int, np.integer, jax.Array)):
        raise TypeError(f"key must be an integer seed or a jax.random.key, got {key!r}")
    key = jax.random.key(int(key)) if isinstance(key, (int, np.integer)) else key
    keys = jax.random.split(key, int(seeds))
    groups: dict = {}
    for name in methods:
        method = get_method(name)
        cfg = _program(config, method, n_rows if method.curriculum else 1)
        groups.setdefault(cfg, []).append(method)
    outputs = {}
    for cfg, group in groups.items():
        trainer = make_train(env, cfg)
        runs = [make_run(trainer, k, m, target, threshold, source_params=source_params if m.from_source else None,
                         curriculum=table if m.curriculum else None, target_class=target_class,
                         source_class=source_class, stage_budget=cfg.total_steps // n_rows if auto and m.curriculum
                         else 0, max_stages=n_rows if m.curriculum else None)
                for m in group for k in keys]
        out = jax.jit(jax.vmap(trainer.train))(jnp.concatenate([keys] * len(group)), stack_runs(runs))
        out = jax.device_get(out)
        for i, m in enumerate(group):
            outputs[m.name] = jax.tree.map(lambda x, i=i: x[i * len(keys):(i + 1) * len(keys)], out)
    records = [_record(name, seed, outputs[name]) for name in methods for seed in range(int(seeds))]
    summary = summarise(records, config.total_steps)
    return TransferResult(records=records, outputs=outputs, summary=summary,
                          table=markdown(summary, config.total_steps), budget=config.total_steps)


def _methods(methods) -> tuple[str, ...]:
    """``methods`` as a tuple of known names (one name alone is one method); a name given twice runs once, with
    a warning (as the sweep's ``--methods``)."""
    names = (methods,) if isinstance(methods, str) else methods
    if not hasattr(names, "__iter__"):
        raise TypeError(f"methods must be a sequence of method names, got {methods!r}")
    names = tuple(names)
    if not names:
        raise ValueError(f"methods is empty; choose some of {sorted(METHODS)}")
    for name in names:
        if not isinstance(name, str):
            raise TypeError(f"methods must be method names (strings), got {name!r} in {methods!r}")
        get_method(name)
    unique = tuple(dict.fromkeys(names))
    if len(unique) < len(names):
        dupes = sorted({m for m in names if names.count(m) > 1})
        warnings.warn(f"method(s) {dupes} given more than once; each runs once", stacklevel=3)
    return unique


def _record(method: str, seed: int, out: TrainOutput) -> dict:
    """One run's record from its method's outputs (``seed`` indexes their leading axis)."""
    solved = int(out.final.solved_at[seed])
    return {"method": method, "seed": seed, "solved_at": solved, "success": solved >= 0,
            "best_return": float(out.final.best_return[seed]),
            "final_class": np.asarray(out.history.target.homotopy_class[seed, -1]).tolist(),
            "final_class_fraction": float(out.history.target_in_class[seed, -1])}


def summarise(records: list, budget: int) -> dict:
    """Per method: ``successes``, ``runs``, ``mean`` and ``std`` steps (failures counted at ``budget``) and the
    two-sided Welch p-value against ``ours`` where both have runs (``p_vs_ours``; NaN for Ours itself)."""
    steps = {}
    for r in records:
        steps.setdefault(r["method"], []).append(r["solved_at"] if r["success"] else budget)
    ours = next((m for m in steps if get_method(m).curriculum), None)
    out = {}
    for m, s in steps.items():
        s = np.asarray(s, float)
        p = float("nan")
        if ours is not None and m != ours and len(s) > 1 and np.ptp(np.r_[s, steps[ours]]) > 0:
            with warnings.catch_warnings():  # nearly equal samples (every run at the budget) warn of precision
                warnings.simplefilter("ignore", RuntimeWarning)
                p = float(stats.ttest_ind(steps[ours], s, equal_var=False).pvalue)
        out[m] = {"successes": int(np.sum(s < budget)), "runs": len(s), "mean": float(s.mean()),
                  "std": float(s.std(ddof=1)) if len(s) > 1 else 0.0, "p_vs_ours": p}
    return out


def markdown(summary: dict, budget: int) -> str:
    """The summary as a Markdown table: steps ×1000 to the threshold (mean ± std, failures at the budget)."""
    lines = [f"| method | successes | steps ×1000 (budget {budget / 1000:g}) | Welch p vs Ours |", "|---|---|---|---|"]
    for m, s in summary.items():
        p = "–" if np.isnan(s["p_vs_ours"]) else f"{s['p_vs_ours']:.3f}"
        lines.append(f"| {m} | {s['successes']}/{s['runs']} | {s['mean'] / 1000:.1f} ± {s['std'] / 1000:.1f} | {p} |")
    return "\n".join(lines) + "\n"
