"""Transfer a source policy to a target task with Ease-In-Ease-Out beside the baselines, in one call.

    result = eieo_jax.transfer(env, source, target, threshold=60.0, target_class=envs.RIGHT,
                               methods=("ours", "finetune", "random"), curriculum="barrier", seeds=5,
                               config=eieo_jax.PPOConfig(total_steps=100_000))
    print(result.table)          # successes and steps to threshold per method, Welch tests against Ours
    result.records               # one dict per run: method, seed, solved_at, success, class fraction, history ...
    result.outputs["ours"]       # the TrainOutput of every seed (history, final state), vmapped
    result.save("out/transfer")  # records, runs.jsonl.gz (python -m experiments.verdicts), table, curves, params

``source`` is one policy (Flax params of the default network, e.g. ``train_source(...).best``) or a
:class:`~eieo_jax.sources.SourceResult`, whose kept sources the seeds share out (seed ``s`` starts from source
``s mod n``, as the sweep does). Every method sharing an architecture and loss set runs in one compiled, vmapped
program (seeds × methods); a seed's key is the same for every method (paired runs). A curriculum method (``ours``,
``ours-head``, ...) gets the stage table named by ``curriculum``:

* ``"barrier"`` — relax (every cell's penalty off), then the full penalty on a barrier grown through ``scales``
  (fractions of the target's ``barrier_scale`` or ``barrier_size``, ending at 1);
* ``"reward"`` — relax, then the barrier weight α through ``alphas`` (ending at 1);
* ``"auto-reward"`` — relax, then α = 1, with a midpoint-α stage inserted inside the jit when a stage is stuck
  for ``budget / rows`` steps (up to ``rows`` stages);
* or a :class:`~eieo_jax.curriculum.Curriculum` of your own (used as it is: its thresholds, and its caps, which
  :meth:`~eieo_jax.curriculum.Curriculum.with_caps` sets).

**The stage rule is the sweep's online protocol** (``experiments/pipeline/plan.py``, ``stage_protocol``): every
stage of a named table is capped at ``stage_cap × budget`` env steps (¼ by default; rounded down to a multiple
of 128, at least 128; 0: no cap); a stage also ends at its threshold (the target's) or at a plateau of ``rule``
(default :meth:`~eieo_jax.curriculum.StageRule.online`: ``plateau_window`` = 20 *evaluations* without a gain above
1 % of ``|threshold|``, that is 20 × ``eval_every`` × ``n_envs·n_steps`` env steps); the relaxed stage's plateau
counts only once its evaluation is in the target class with the threshold reached (``relax_gate="target"``;
with ``relax_gate="none"`` the relaxed stage has no threshold). The header line printed by ``transfer`` states the
cap and the plateau window in env steps.

Success is a target evaluation whose mean return reaches ``threshold`` with at least ``class_quorum`` of its
episodes (``PPOConfig.eval_episodes``) in ``target_class`` (:data:`~eieo_jax.ppo.MAJORITY`: more than half);
steps-to-threshold count every env step a run spent, the relaxed stage and every stage included.

Progress: training runs in chunks (:func:`eieo_jax.progress.train_batch`, the result is one ``train`` call's) with
a line ``update i/N … solved k`` per chunk. ``cache_dir`` turns on JAX's persistent compilation cache, so a later
process skips the compiles (:func:`eieo_jax.progress.use_compilation_cache`). ``tracking="tensorboard:DIR"``
writes every evaluation of every run to TensorBoard between chunks (:mod:`eieo_jax.tracking`; off by default).
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import warnings
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from eieo_jax import curriculum as curricula
from eieo_jax import validate
from eieo_jax.curriculum import END_NAMES, RELAX_GATES, Curriculum, StageRule
from eieo_jax.loop import TrainOutput, make_train
from eieo_jax.methods import METHODS, get_method, make_run, program_of, stack_runs
from eieo_jax.ppo import MAJORITY, PPOConfig
from eieo_jax.progress import train_batch, use_compilation_cache
from eieo_jax.sources import SourceResult, as_key, check_hp, load_params, progress_logger, save_params
from eieo_jax.tracking import Tracker, open_tracker

CURRICULA = ("barrier", "reward", "auto-reward")
#: the default stage cap, a fraction of the budget (the sweep's ``--stage-cap``)
DEFAULT_STAGE_CAP = 0.25
#: the most evaluations a compact run's learning curve keeps (``experiments.report.runs.CURVE_POINTS``)
CURVE_POINTS = 32
#: the keys of a compact run (``runs.jsonl.gz``), in file order: what ``python -m experiments.verdicts`` reads
#: (``experiments.report.runs.KEYS``)
COMPACT_KEYS = ("run_id", "table", "column", "method", "seed", "source", "source_index", "budget", "threshold",
                "success", "event", "time", "diverged", "stopped_early", "class_fraction", "curve")


@dataclasses.dataclass
class TransferResult:
    """What :func:`transfer` returns: ``records`` (one dict per run: method, seed, source_index, solved_at,
    success, class_fraction, stage ends and the per-evaluation ``history``), ``outputs`` (method ->
    ``TrainOutput`` with a leading seed axis; empty after :meth:`load`), ``summary`` (method -> successes, runs,
    mean and std steps, failures at the budget, and ``p_vs_ours`` from a two-sided Welch test), ``table`` (the
    summary as Markdown), ``budget`` (env steps per run), ``params`` (method -> the best target-evaluation params
    of every seed, leading ``[seeds]``) and ``settings`` (what was run, JSON)."""

    records: list
    outputs: dict
    summary: dict
    table: str
    budget: int
    params: dict = dataclasses.field(default_factory=dict)
    settings: dict = dataclasses.field(default_factory=dict)

    def save(self, directory: str | Path, figures: bool = True) -> Path:
        """Write ``records.jsonl`` (one record per line), ``runs.jsonl.gz`` (the compact runs that
        ``python -m experiments.verdicts <dir>/runs.jsonl.gz`` reads for the survival analysis and figure),
        ``table.md``, ``result.json`` (summary, budget, settings), ``learning_curves.png`` (``figures``; needs
        matplotlib) and ``params/<method>/`` (orbax). Returns the directory."""
        out = Path(directory).expanduser().absolute()
        out.mkdir(parents=True, exist_ok=True)
        (out / "records.jsonl").write_text("".join(json.dumps(r, allow_nan=False) + "\n" for r in self.records))
        write_compact(out / "runs.jsonl.gz", compact_runs(self.records, self.settings.get("threshold"), self.budget))
        (out / "table.md").write_text(self.table)
        meta = {"budget": self.budget, "summary": _json_summary(self.summary), "settings": self.settings}
        (out / "result.json").write_text(json.dumps(meta, indent=1, allow_nan=False) + "\n")
        for method, params in self.params.items():
            save_params(out / "params" / method, params)
        if figures:
            plot_learning_curves(self.records, out / "learning_curves.png", self.settings.get("threshold"))
        return out

    @classmethod
    def load(cls, directory: str | Path, like: Any = None) -> "TransferResult":
        """A result written by :meth:`save` (``outputs`` empty). ``like``: one policy's params to restore the
        saved params into (None: orbax's nested dicts of arrays)."""
        out = Path(directory).expanduser().absolute()
        if not (out / "result.json").exists():
            raise FileNotFoundError(f"{out} holds no saved transfer (result.json); write one with "
                                    f"TransferResult.save")
        meta = json.loads((out / "result.json").read_text())
        records = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines() if line.strip()]
        summary = {m: {**s, "p_vs_ours": float("nan") if s["p_vs_ours"] is None else s["p_vs_ours"]}
                   for m, s in meta["summary"].items()}
        seeds = {m: sum(r["method"] == m for r in records) for m in summary}
        params = {p.name: load_params(p, like, seeds.get(p.name)) for p in sorted((out / "params").glob("*"))
                  if p.is_dir()} if (out / "params").exists() else {}
        return cls(records=records, outputs={}, summary=summary, table=(out / "table.md").read_text(),
                   budget=int(meta["budget"]), params=params, settings=meta["settings"])


def stage_table(kind: str | Curriculum, target: Any, threshold: float, scales: Sequence[float] = (0.5, 1.0),
                alphas: Sequence[float] = (0.1, 1.0)) -> Curriculum:
    """The curriculum named ``kind`` for ``target`` (see the module docstring); every stage's threshold is the
    target's, no caps (``transfer`` adds them: :func:`online_table`)."""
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


def stage_cap_steps(stage_cap: float, budget: int) -> int:
    """Env steps of a stage's cap: ``stage_cap × budget`` rounded down to a multiple of 128, at least 128; 0 for
    ``stage_cap = 0`` (no cap). The sweep's rule (``stage_protocol``)."""
    validate.number("stage_cap (a fraction of the budget; 0 = no cap)", stage_cap, 0.0, 1.0)
    return max(128, int(stage_cap * budget) // 128 * 128) if stage_cap > 0 else 0


def online_table(table: Curriculum, cap: int, relax_gate: int) -> Curriculum:
    """A named table under the sweep's online protocol: every stage capped at ``cap`` env steps, and no relaxed
    threshold where the rule has no relaxed gate (``relax_gate`` a code of :data:`RELAX_GATES`: with a gate, the
    relaxed threshold gates the plateau; without, it would end the relaxed stage at the target's return)."""
    thresholds = table.thresholds
    if relax_gate == RELAX_GATES["none"]:
        thresholds = thresholds.at[0].set(jnp.inf)
    return table.replace(thresholds=thresholds).with_caps(cap)


@dataclasses.dataclass(frozen=True)
class _Plan:
    """What :func:`transfer` runs, checked: the stage table, its rows, the auto-reward flag, the rule, the sources
    (one or more params), the paired keys ``[seeds]`` and the settings (JSON)."""

    methods: tuple
    table: Curriculum
    n_rows: int
    auto: bool
    rule: StageRule | None
    sources: tuple
    keys: jax.Array
    settings: dict


def transfer(env, source_params: Any, target: Any, *, threshold: float, methods: Sequence[str] = ("ours", "finetune",
             "random"), curriculum: str | Curriculum = "barrier", seeds: int = 5, config: PPOConfig | None = None,
             target_class=None, source_class=None, scales: Sequence[float] = (0.5, 1.0),
             alphas: Sequence[float] = (0.1, 1.0), rows: int = 6, key: int | jax.Array = 0,
             stage_cap: float = DEFAULT_STAGE_CAP, rule: StageRule | None = None, hp: dict | None = None,
             class_quorum: float = MAJORITY, progress: bool | Callable = True, chunk_updates: int | None = None,
             cache_dir: str | Path | None = None, tracking: Tracker | str | None = None) -> TransferResult:
    """Run ``methods`` × ``seeds`` from ``source_params`` (Flax params of the default network, or a
    :class:`~eieo_jax.sources.SourceResult`, whose ``source_class`` is the default) on ``target`` (the env's
    params) and tabulate them; see the module docstring. ``config``: the learner (``total_steps`` is every run's
    budget); ``rows``: the most stages an ``auto-reward`` table may grow to; ``stage_cap``: a fraction of the
    budget; ``rule``: the :class:`~eieo_jax.curriculum.StageRule` (default ``StageRule.online(scale=|threshold|)``);
    ``hp``: :class:`~eieo_jax.ppo.Hyperparams` overrides for every method (a method's own terms win, e.g. the
    entropy method's ``ent_coef``); ``class_quorum``: the fraction of an evaluation's episodes the class rules need;
    ``progress``: a line per chunk of ``chunk_updates`` updates (a callable takes the lines; False: silent);
    ``cache_dir``: a persistent compilation cache; ``tracking``: every evaluation of every run to TensorBoard
    (``"tensorboard:DIR"``, needs the ``tracking`` extra) or to a :class:`~eieo_jax.tracking.Tracker`, run
    ``f"{method}/seed{seed}"``'s scalars tagged ``ours/seed0/target_return`` …, written between chunks (None: off).
    Returns a :class:`TransferResult`."""
    config = PPOConfig() if config is None else config
    if not isinstance(config, PPOConfig):
        raise TypeError(f"config must be an eieo_jax.PPOConfig, got {config!r}")
    log = progress_logger(progress)
    plan = _plan(env, source_params, target, threshold, methods, curriculum, seeds, config, target_class,
                 source_class, scales, alphas, rows, key, stage_cap, rule, hp, class_quorum)
    if cache_dir is not None:
        use_compilation_cache(cache_dir)
    if log is not None:
        log(_header(plan, config))
    outputs, n = {}, len(plan.keys)
    with open_tracker(tracking) as tracker:  # one event file for every program
        for trainer, group, keys, runs in _batches(env, plan, config, target, threshold, target_class, hp,
                                                   class_quorum):
            out = train_batch(trainer, keys, runs, chunk_updates=chunk_updates, log=log, name="+".join(group),
                              tracking=tracker, labels=[f"{m}/seed{s}" for m in group for s in range(n)])
            for i, name in enumerate(group):
                outputs[name] = jax.tree.map(lambda x, i=i: x[i * n:(i + 1) * n], out)
    n_src = len(plan.sources)
    records = [_record(m, s, outputs[m], s % n_src if get_method(m).from_source else None)
               for m in plan.methods for s in range(len(plan.keys))]
    budget = config.n_updates * config.batch_size
    summary = summarise(records, budget)
    return TransferResult(records=records, outputs=outputs, summary=summary, table=markdown(summary, budget),
                          budget=budget, params={m: o.final.best_params for m, o in outputs.items()},
                          settings=plan.settings)


def _plan(env, source_params, target, threshold, methods, curriculum, seeds, config, target_class, source_class,
          scales, alphas, rows, key, stage_cap, rule, hp, class_quorum) -> _Plan:
    """Every argument checked (before any work) and the stage table built under the online protocol."""
    seeds = validate.integer("seeds", seeds, lo=1)
    methods = _methods(methods)
    validate.number("threshold", threshold, finite=False)  # +inf: never solved; NaN is refused
    validate.number("class_quorum", class_quorum, 0.0, 1.0, lo_open=True)
    check_hp(hp)
    if rule is not None and not isinstance(rule, StageRule):
        raise TypeError(f"rule must be an eieo_jax.StageRule (StageRule.make / .online ...), got {rule!r}")
    if not isinstance(curriculum, (str, Curriculum)):
        raise TypeError(f"curriculum must be one of {CURRICULA} or an eieo_jax.Curriculum, got {curriculum!r}")
    cap = stage_cap_steps(stage_cap, config.total_steps)
    table = stage_table(curriculum, target, threshold, scales, alphas)
    gate = RELAX_GATES["target"] if rule is None else int(rule.relax_gate)  # StageRule.online's gate by default
    if isinstance(curriculum, str):
        table = online_table(table, cap, gate)
    auto = isinstance(curriculum, str) and curriculum == "auto-reward"
    n_rows = validate.integer("rows", rows, lo=2) if auto else int(table.thresholds.shape[0])
    sources = _sources(source_params)
    if source_class is None and isinstance(source_params, SourceResult):
        source_class = source_params.settings.get("source_class")
    settings = {"threshold": float(threshold), "methods": list(methods), "seeds": seeds,
                "curriculum": curriculum if isinstance(curriculum, str) else "custom",
                "target_class": np.asarray(validate.class_codes("target_class", target_class, env)).tolist(),
                "source_class": np.asarray(validate.class_codes("source_class", source_class, env)).tolist(),
                "stage_caps": np.asarray(table.caps).tolist(), "stage_thresholds": _floats(table.thresholds),
                "class_quorum": float(class_quorum), "hp": dict(hp or {}), "sources": len(sources),
                "config": dataclasses.asdict(config), "key": int(key) if isinstance(key, (int, np.integer)) else None}
    keys = jax.random.split(as_key(key), seeds)
    return _Plan(methods=methods, table=table, n_rows=n_rows, auto=auto, rule=rule, sources=sources, keys=keys,
                 settings=json.loads(json.dumps(settings)))  # as it reads back (tuples as lists)


def _batches(env, plan: _Plan, config: PPOConfig, target, threshold, target_class, hp, class_quorum):
    """One ``(trainer, method names, keys [R], runs [R])`` per compiled program (methods × seeds)."""
    groups: dict = {}
    base = dataclasses.replace(config, with_bss=False)
    for name in plan.methods:
        method = get_method(name)
        _, cfg = program_of(method, base, plan.n_rows)  # the sweep's grouping
        groups.setdefault(cfg, []).append(method)
    source_class = plan.settings["source_class"]
    for cfg, group in groups.items():
        trainer = make_train(env, cfg)
        runs = []
        for m in group:
            for seed, k in enumerate(plan.keys):
                run = make_run(trainer, k, m, target, threshold,
                               source_params=plan.sources[seed % len(plan.sources)] if m.from_source else None,
                               curriculum=plan.table if m.curriculum else None, target_class=target_class,
                               source_class=source_class, stage_budget=cfg.total_steps // plan.n_rows
                               if plan.auto and m.curriculum else 0, max_stages=plan.n_rows if m.curriculum else None,
                               rule=plan.rule, base_hp=hp)
                runs.append(run.replace(class_quorum=jnp.asarray(class_quorum, jnp.float32)))
        yield trainer, [m.name for m in group], jnp.concatenate([plan.keys] * len(group)), stack_runs(runs)


def _sources(source_params) -> tuple:
    """The source policies: a :class:`SourceResult`'s kept ones, else ``(source_params,)``."""
    if isinstance(source_params, SourceResult):
        return source_params.sources()  # ValueError with the candidates' table when none passed
    return (source_params,)


def _header(plan: _Plan, config: PPOConfig) -> str:
    """The line ``transfer`` prints first: runs, budget, stage caps and the plateau window in env steps."""
    window = 20 if plan.rule is None else int(plan.rule.plateau_window)
    period = config.eval_every * config.batch_size
    caps = sorted(set(plan.settings["stage_caps"]))
    cap = "no stage cap" if caps == [0] else f"stage cap {', '.join(str(c) for c in caps)} env steps"
    return (f"[transfer] {len(plan.methods)} method(s) × {len(plan.keys)} seed(s), budget "
            f"{config.n_updates * config.batch_size} env steps ({config.n_updates} updates of {config.batch_size}, "
            f"an evaluation every {period}); {cap}; plateau {window} evaluations = {window * period} env steps")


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


def _record(method: str, seed: int, out: TrainOutput, source_index: int | None) -> dict:
    """One run's record from its method's outputs (``seed`` indexes their leading axis)."""
    h = jax.tree.map(lambda x: np.asarray(x)[seed], out.history)
    solved = int(out.final.solved_at[seed])
    at = int(np.flatnonzero(h.steps == solved)[0]) if solved >= 0 else -1  # the solving evaluation, else the last
    return {"method": method, "seed": seed, "source_index": source_index, "solved_at": solved,
            "success": solved >= 0, "failed": bool(out.final.failed[seed]),
            "best_return": _finite(out.final.best_return[seed]),
            "class_fraction": round(float(h.target_in_class[at]), 4),
            "final_class": h.target.homotopy_class[-1].tolist(),
            "final_class_fraction": round(float(h.target_in_class[-1]), 4),
            "stage_end_steps": np.asarray(out.final.stage_end_step[seed]).tolist(),
            "stage_end_reasons": [END_NAMES[int(x)] for x in np.asarray(out.final.stage_end_reason[seed])],
            "history": {"steps": h.steps.tolist(), "target_return": [_finite(x) for x in h.target.ret],
                        "target_class_fraction": [round(float(x), 4) for x in h.target_in_class],
                        "stage": h.stage.tolist()}}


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
    lines = [f"| method | successes | steps ×1000 (budget {budget / 1000:.4g}) | Welch p vs Ours |",
             "|---|---|---|---|"]
    for m, s in summary.items():
        p = "–" if np.isnan(s["p_vs_ours"]) else f"{s['p_vs_ours']:.3f}"
        lines.append(f"| {m} | {s['successes']}/{s['runs']} | {s['mean'] / 1000:.1f} ± {s['std'] / 1000:.1f} | {p} |")
    return "\n".join(lines) + "\n"


# ---- saved results --------------------------------------------------------------------------------------------


def compact_runs(records: list, threshold: float | None, budget: int, column: str = "target") -> list[dict]:
    """The records as compact runs (:data:`COMPACT_KEYS`, the format of ``experiments.report.runs``): time to the
    first success, else the budget (a diverged run: its last evaluation), and a curve of at most
    :data:`CURVE_POINTS` evaluations."""
    out = []
    for r in records:
        hit = r["solved_at"] if r["success"] else None
        steps = r["history"]["steps"]
        time = hit if hit is not None else (steps[-1] if r["failed"] and steps else budget)
        src = r.get("source_index")
        out.append({"run_id": f"transfer/{column}/{r['method']}/s{r['seed']}", "table": "transfer", "column": column,
                    "method": r["method"], "seed": int(r["seed"]), "source": None if src is None else f"source{src}",
                    "source_index": src, "budget": int(budget), "threshold": round4(threshold),
                    "success": hit is not None, "event": hit is not None, "time": int(time),
                    "diverged": bool(r["failed"]), "stopped_early": False,
                    "class_fraction": round4(r.get("class_fraction")), "curve": curve(r["history"], hit)})
    return out


def curve(history: dict, hit: int | None = None, points: int = CURVE_POINTS) -> dict:
    """A compact run's learning curve (``experiments.report.runs`` reads and writes the same): at most ``points``
    evaluations of ``history``, evenly spaced, the first, the last and the first success (env steps ``hit``) kept:
    ``{"steps": [int], "return": [float | None], "best": [float | None]}`` (the running best over the full
    history; 4 significant digits)."""
    steps = np.asarray(history["steps"], np.int64)
    rets = np.asarray([np.nan if x is None else x for x in history["target_return"]], float)
    if not steps.size:
        return {"steps": [], "return": [], "best": []}
    best = np.fmax.accumulate(rets)
    idx = np.unique(np.round(np.linspace(0, len(steps) - 1, min(points, len(steps)))).astype(int))
    if hit is not None:
        at = int(np.searchsorted(steps, hit))
        if at < len(steps) and at not in idx:
            inner = np.abs(idx - at) + (idx == 0) * len(steps) + (idx == len(steps) - 1) * len(steps)
            idx[np.argmin(inner)] = at  # never replace the first or the last
            idx = np.unique(idx)
    return {"steps": steps[idx].tolist(), "return": [round4(x) for x in rets[idx]],
            "best": [round4(x) for x in best[idx]]}


def write_compact(path: Path, runs: list[dict]) -> Path:
    """Compact runs as gzip JSON lines sorted by run id, mtime 0 (the same runs give the same bytes)."""
    rows = sorted(runs, key=lambda r: r["run_id"])
    text = "".join(json.dumps({k: r.get(k) for k in COMPACT_KEYS}, separators=(",", ":")) + "\n" for r in rows)
    with open(path, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as gz:
        gz.write(text.encode())
    return Path(path)


def plot_learning_curves(records: list, path: Path, threshold: float | None = None) -> Path:
    """``path`` (PNG): the target return per method against env steps (every seed thin, the mean thick) and the
    fraction of each method's runs solved by each step count (the table's metric as a curve)."""
    from matplotlib.figure import Figure  # lazily: matplotlib is needed only for figures

    fig = Figure(figsize=(10, 3.8))
    ax, bx = fig.subplots(1, 2)
    methods = list(dict.fromkeys(r["method"] for r in records))
    for i, m in enumerate(methods):
        runs = [r for r in records if r["method"] == m]
        color = f"C{i}"
        rets = np.asarray([[np.nan if x is None else x for x in r["history"]["target_return"]] for r in runs], float)
        steps = np.asarray(runs[0]["history"]["steps"]) / 1000
        ax.plot(steps, rets.T, color=color, alpha=0.25, lw=0.8)
        ax.plot(steps, np.nanmean(rets, 0), color=color, lw=2, label=m)
        solved = np.sort([r["solved_at"] / 1000 for r in runs if r["success"]])
        bx.step(np.r_[0, solved, steps[-1]], np.r_[0, np.arange(1, len(solved) + 1), len(solved)] / len(runs),
                where="post", color=color, label=m)
    if threshold is not None and np.isfinite(threshold):
        ax.axhline(threshold, color="k", ls=":", label="threshold")
    ax.set(xlabel="env steps (×1000)", ylabel="target return")
    bx.set(xlabel="env steps (×1000)", ylabel="runs solved", ylim=(-0.02, 1.02))
    ax.legend(fontsize=8)
    bx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return Path(path)


def _json_summary(summary: dict) -> dict:
    return {m: {**s, "p_vs_ours": None if np.isnan(s["p_vs_ours"]) else s["p_vs_ours"]} for m, s in summary.items()}


def _floats(x) -> list:
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(x, float)]


def _finite(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def round4(x) -> float | None:
    """4 significant digits; None for None or a non-finite value (a compact run's numbers)."""
    if x is None or not np.isfinite(x):
        return None
    return float(f"{float(x):.4g}")
