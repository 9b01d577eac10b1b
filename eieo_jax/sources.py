"""Source policies: train candidates, score them over many episodes, keep those that pass a stated rule.

    res = eieo_jax.train_source(env, source_task, "left", candidates=8, keep=2,
                                config=eieo_jax.PPOConfig(total_steps=60_000, n_envs=4, n_steps=64))
    print(res.table)                 # every candidate: return, class fraction, collisions, saturation, passed
    res.best                         # the best kept source's params (Flax params of the default network)
    res.save("sources/left"); eieo_jax.SourceResult.load("sources/left")

``train_source`` trains ``candidates`` runs of PPO from scratch on the source task in one vmapped program (one
compile), keeps each run's best evaluation checkpoint, and scores it (:func:`score_candidates`) over ``episodes``
fresh episodes (the same resets for every candidate): mean return, the fraction of episodes in the source class,
the fraction in it without touching an active barrier cell, and, for continuous actions, how often the actions sit
pinned at a bound (:func:`eieo_jax.inference.saturation`). A candidate **passes** (:class:`SourceRule`) when its run
did not diverge, at least ``quorum`` of its episodes are on the source side without a collision
(``allow_collisions``: on the source side) and its mean return reaches ``min_return``; :func:`select` keeps up to
``keep`` of them, best return first (``pick="steerable"``: least saturated first).

The pieces (:func:`source_runs`, :func:`score_candidates`, :func:`candidate_rows`, :func:`select`) are public so a
pipeline that trains the runs its own way (sharded, checkpointed) scores and picks them by the same rule.

Choosing a penalty: barrier penalties make source training fragile (too high and every candidate hides from the
barrier, too low and none picks a side). Train sources at two or three penalties and keep the one whose candidates
pass (``docs/own_env.md``).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from eieo_jax import distributions, inference, validate
from eieo_jax.loop import CurriculumTrainer, Run, TrainOutput, make_train
from eieo_jax.methods import get_method, make_run, stack_runs
from eieo_jax.networks import NetworkConfig
from eieo_jax.ppo import MAJORITY, Hyperparams, PPOConfig
from eieo_jax.progress import train_batch, use_compilation_cache

#: how :func:`select` orders the candidates that pass
PICKS = ("return", "steerable")


@dataclasses.dataclass(frozen=True)
class SourceRule:
    """Which candidates pass. quorum: the fraction of the scoring episodes that must be on the source side (and,
    unless ``allow_collisions``, never touch an active barrier cell); default :data:`~eieo_jax.ppo.MAJORITY`, more
    than half. min_return: the mean return a candidate needs (-inf: none). A diverged run never passes."""

    quorum: float = MAJORITY
    min_return: float = -float("inf")
    allow_collisions: bool = False

    def __post_init__(self):
        validate.number("SourceRule.quorum", self.quorum, 0.0, 1.0, lo_open=True)
        validate.number("SourceRule.min_return", self.min_return, finite=False)
        if self.min_return == float("inf"):
            raise ValueError("SourceRule.min_return = inf: no candidate could pass; give a finite return or -inf")
        validate.boolean("SourceRule.allow_collisions", self.allow_collisions)

    def passes(self, row: dict) -> bool:
        """A candidate row of :func:`candidate_rows` passes the rule."""
        share = row["class_fraction"] if self.allow_collisions else row["clean_fraction"]
        return (not row["diverged"] and row["return"] is not None and share >= self.quorum
                and row["return"] >= self.min_return)

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self), "min_return": _finite(self.min_return)}

    @classmethod
    def from_json(cls, data: dict) -> "SourceRule":
        low = data.get("min_return")
        return cls(**{**data, "min_return": -float("inf") if low is None else low})


# ---- the pieces -----------------------------------------------------------------------------------------------


def source_runs(trainer: CurriculumTrainer, keys: jax.Array, task: Any, hp: dict | None = None) -> Run:
    """The candidates' runs, stacked ``[K]`` (keys: key[K]): PPO from scratch (the ``random`` method, with the
    trainer's network) on ``task``, ``hp`` (:class:`~eieo_jax.ppo.Hyperparams` overrides) over the defaults."""
    scratch = dataclasses.replace(get_method("random"), network=trainer.config.network)
    return stack_runs([make_run(trainer, k, scratch, task, base_hp=hp) for k in keys])


def score_candidates(trainer, params: Any, task: Any, source_class, key: jax.Array,
                     episodes: int = 32) -> tuple[inference.PolicyScore, inference.ActionSaturation | None]:
    """Every candidate (``params`` with a leading ``[K]``) scored over the same ``episodes`` episodes of ``task``
    (keys from ``key``): :class:`~eieo_jax.inference.PolicyScore` ``[K]`` against ``source_class``, and the
    :class:`~eieo_jax.inference.ActionSaturation` ``[K]`` of the deterministic policy over those episodes (None
    for a discrete action space)."""
    wanted = validate.class_codes("source_class", source_class, trainer.env)
    episodes = validate.integer("episodes", episodes, lo=1)
    scores = jax.vmap(lambda p: inference.score(inference.rollout(trainer, p, task, key, episodes).summary,
                                                wanted))(params)
    sat = None
    if distributions.is_continuous(trainer.distribution):  # static: the action space's kind
        sat = jax.vmap(lambda p: inference.saturation(trainer, p, task, key, episodes))(params)
    return scores, sat


def candidate_rows(scores: inference.PolicyScore, sat: inference.ActionSaturation | None,
                   train_best: Sequence[float], diverged: Sequence[bool]) -> list[dict]:
    """One JSON-ready row per candidate: ``index``, ``diverged``, ``train_best_return`` (its run's best evaluation),
    the scores (``return``, ``return_std``, ``class_fraction``, ``clean_fraction``, ``collided``, ``length``) and,
    for continuous actions, ``pinned``, ``stuck`` and ``excess_sigma`` per action dimension."""
    host = jax.device_get((scores.ret, scores.ret_std, scores.class_fraction, scores.clean_fraction,
                           scores.collided, scores.length))
    rows = []
    for i in range(len(host[0])):
        ret, std, frac, clean, coll, length = (float(np.asarray(x)[i]) for x in host)
        row = {"index": i, "diverged": bool(diverged[i]), "train_best_return": _finite(train_best[i]),
               "return": _finite(ret), "return_std": _finite(std),
               "class_fraction": round(frac, 4), "clean_fraction": round(clean, 4), "collided": round(coll, 4),
               "length": round(length, 1)}
        if sat is not None:
            for name in ("pinned", "stuck", "excess_sigma"):
                row[name] = [round(float(x), 3) for x in np.asarray(getattr(sat, name))[i]]
        rows.append(row)
    return rows


def select(rows: list[dict], rule: SourceRule, keep: int, pick: str = "return") -> list[int]:
    """The indices of up to ``keep`` rows that pass ``rule``: ``pick="return"`` the best mean returns first,
    ``"steerable"`` the least saturated first (the most pinned action dimension's share; ties by return)."""
    validate.choice("pick", pick, PICKS)
    keep = validate.integer("keep", keep, lo=1)
    order = {"return": lambda r: -r["return"], "steerable": lambda r: (max(r.get("pinned") or [0.0]), -r["return"])}
    return [r["index"] for r in sorted((r for r in rows if rule.passes(r)), key=order[pick])[:keep]]


# ---- the one call ---------------------------------------------------------------------------------------------


@dataclasses.dataclass
class SourceResult:
    """What :func:`train_source` returns.

    params: the kept sources' params with a leading ``[n_kept]`` axis, best first (None when none passed).
    kept: their candidate indices. candidates: one row per candidate (:func:`candidate_rows`, with ``passed``).
    rule: the :class:`SourceRule`. settings: what made them (JSON: the PPO config, hyperparameters, source class,
    episodes, key, env and task). warnings: saturation warnings of the kept sources. outputs: every candidate's
    ``TrainOutput`` (leading ``[K]``; None after :meth:`load`)."""

    params: Any
    kept: list
    candidates: list
    rule: SourceRule
    settings: dict
    warnings: list = dataclasses.field(default_factory=list)
    outputs: TrainOutput | None = None

    @property
    def ok(self) -> bool:
        """Some candidate passed."""
        return bool(self.kept)

    @property
    def best(self) -> Any:
        """The best kept source's params (``ValueError`` with the candidates' table when none passed)."""
        return self.source(0)

    def source(self, i: int) -> Any:
        """The ``i``-th kept source's params (``ValueError`` with the candidates' table when none passed)."""
        if not self.kept:
            raise ValueError(f"no source candidate passed the rule {self.rule}; the candidates:\n{self.table}\n"
                             f"train more candidates, a longer budget, or another barrier penalty")
        i = validate.integer("i", i, lo=0, hi=len(self.kept) - 1)
        return jax.tree.map(lambda x: x[i], self.params)

    def sources(self) -> tuple:
        """Every kept source's params, best first (``ValueError`` when none passed)."""
        return tuple(self.source(i) for i in range(max(len(self.kept), 1)))

    @property
    def config(self) -> PPOConfig:
        """The sources' :class:`~eieo_jax.ppo.PPOConfig` (for ``make_train`` and a transfer's network)."""
        return config_from_json(self.settings["config"])

    @property
    def table(self) -> str:
        """The candidates as a Markdown table."""
        return candidate_table(self.candidates, self.kept)

    def save(self, directory: str | Path) -> Path:
        """The kept params (orbax, ``params/``) and ``source.json`` (settings, rule, candidates, kept, warnings)."""
        directory = Path(directory).expanduser().absolute()
        directory.mkdir(parents=True, exist_ok=True)
        if self.params is not None:
            save_params(directory / "params", self.params)
        meta = {"kept": self.kept, "rule": self.rule.to_json(), "settings": self.settings,
                "candidates": self.candidates, "warnings": self.warnings}
        (directory / "source.json").write_text(json.dumps(meta, indent=1, allow_nan=False) + "\n")
        return directory

    @classmethod
    def load(cls, directory: str | Path, like: Any = None) -> "SourceResult":
        """A result saved by :meth:`save`; ``like``: one source's params (e.g. ``network.init(...)``) to restore
        into that structure and dtype (None: orbax's nested dicts of arrays, which Flax params are)."""
        directory = Path(directory).expanduser().absolute()
        if not (directory / "source.json").exists():
            raise FileNotFoundError(f"{directory} holds no saved source (source.json); save one with "
                                    f"SourceResult.save")
        meta = json.loads((directory / "source.json").read_text())
        kept = list(meta["kept"])
        params = load_params(directory / "params", like, len(kept)) if kept else None
        return cls(params=params, kept=kept, candidates=meta["candidates"], rule=SourceRule.from_json(meta["rule"]),
                   settings=meta["settings"], warnings=meta.get("warnings", []))


def train_source(env, task: Any, source_class, *, config: PPOConfig | None = None, candidates: int = 8,
                 keep: int = 1, rule: SourceRule | None = None, episodes: int = 32, hp: dict | None = None,
                 pick: str = "return", key: int | jax.Array = 0, progress: bool | Callable = True,
                 cache_dir: str | Path | None = None) -> SourceResult:
    """Train ``candidates`` source policies on ``task`` (the env's params with the barrier on) vmapped, score
    each over ``episodes`` episodes against ``source_class`` (a code or a name of ``env.class_names``), keep up
    to ``keep`` that pass ``rule`` (:class:`SourceRule`; default: a majority of the episodes on the source side
    without a collision) and check their actions' saturation; see the module docstring. ``config``: the learner
    (``total_steps`` is each candidate's budget); ``hp``: :class:`~eieo_jax.ppo.Hyperparams` overrides;
    ``progress``: print a line per chunk of training (or a callable taking it; False: silent); ``cache_dir``:
    :func:`eieo_jax.progress.use_compilation_cache`. Returns a :class:`SourceResult` (none passing is not an error:
    ``result.ok`` is False and ``result.table`` says why)."""
    config, rule, log = _check(config, rule, progress)
    k = validate.integer("candidates", candidates, lo=1)
    validate.integer("keep", keep, lo=1)
    validate.choice("pick", pick, PICKS)
    episodes = validate.integer("episodes", episodes, lo=1)
    check_hp(hp)
    if cache_dir is not None:
        use_compilation_cache(cache_dir)
    trainer = make_train(env, config)
    wanted = validate.class_codes("source_class", source_class, env)
    train_key, score_key = jax.random.split(as_key(key))
    keys = jax.random.split(train_key, k)
    out = train_batch(trainer, keys, source_runs(trainer, keys, task, hp), log=log, name="source")
    scores, sat = score_candidates(trainer, out.final.best_params, task, wanted, score_key, episodes)
    rows = candidate_rows(scores, sat, out.final.best_return, out.final.failed)
    kept = select(rows, rule, keep, pick)
    for r in rows:
        r["passed"] = rule.passes(r)
    warnings = [f"source candidate {i}: {w}" for i in kept
                if (w := inference.saturation_warning(_row_saturation(rows[i])))]
    params = jax.tree.map(lambda x: np.asarray(x)[np.asarray(kept)], out.final.best_params) if kept else None
    settings = {"config": dataclasses.asdict(config), "hp": dict(hp or {}), "source_class": np.asarray(wanted).tolist(),
                "candidates": k, "keep": keep, "episodes": episodes, "pick": pick,
                "key": int(key) if isinstance(key, (int, np.integer)) else None, "env": repr(env),
                "task": task_json(task)}
    result = SourceResult(params=params, kept=kept, candidates=rows, rule=rule, warnings=warnings, outputs=out,
                          settings=json.loads(json.dumps(settings)))  # as it reads back (tuples as lists)
    if log is not None:
        log(f"[source] {sum(r['passed'] for r in rows)} of {k} candidates pass; kept {kept}")
        for w in warnings:
            log(w)
    return result


# ---- helpers --------------------------------------------------------------------------------------------------


def _check(config, rule, progress) -> tuple[PPOConfig, SourceRule, Callable | None]:
    config = PPOConfig() if config is None else config
    if not isinstance(config, PPOConfig):
        raise TypeError(f"config must be an eieo_jax.PPOConfig, got {config!r}")
    rule = SourceRule() if rule is None else rule
    if not isinstance(rule, SourceRule):
        raise TypeError(f"rule must be an eieo_jax.SourceRule, got {rule!r}")
    return config, rule, progress_logger(progress)


def check_hp(hp) -> None:
    """``hp``: None or a dict of :class:`~eieo_jax.ppo.Hyperparams` overrides (unknown names, bad values refused)."""
    if hp is None:
        return
    if not isinstance(hp, Mapping):
        raise TypeError(f"hp must be a dict of hyperparameters (names of eieo_jax.Hyperparams), got {hp!r}")
    Hyperparams.make(**hp)


def progress_logger(value) -> Callable | None:
    """``print`` for True, None for False, a callable as it is."""
    if callable(value):
        return value
    return print if validate.boolean("progress (True, False or a callable)", value) else None


def as_key(key) -> jax.Array:
    """A PRNG key from an integer seed or a key (``TypeError`` otherwise)."""
    if isinstance(key, (bool, np.bool_)) or not isinstance(key, (int, np.integer, jax.Array)):
        raise TypeError(f"key must be an integer seed or a jax.random.key, got {key!r}")
    return jax.random.key(int(key)) if isinstance(key, (int, np.integer)) else key


def _row_saturation(row: dict) -> inference.ActionSaturation | None:
    if "pinned" not in row:
        return None
    return inference.ActionSaturation(*(np.asarray(row[n]) for n in ("pinned", "stuck", "excess_sigma")))


def _finite(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def candidate_table(rows: list[dict], kept: Sequence[int]) -> str:
    """Markdown: one line per candidate (scores, the most pinned action dimension, passed, kept rank)."""
    lines = ["| candidate | return (mean ± std) | in class | in class, clean | collided | pinned (max) | passed | "
             "kept |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        pinned = f"{max(r['pinned']):.0%}" if r.get("pinned") else "–"
        rank = f"#{list(kept).index(r['index'])}" if r["index"] in kept else ""
        ret = ("diverged" if r["diverged"] else "non-finite" if r["return"] is None
               else f"{r['return']:.2f} ± {r['return_std'] or 0:.2f}")
        lines.append(f"| {r['index']} | {ret} | {r['class_fraction']:.0%} | {r['clean_fraction']:.0%} | "
                     f"{r['collided']:.0%} | {pinned} | {'yes' if r.get('passed') else 'no'} | {rank} |")
    return "\n".join(lines) + "\n"


def task_json(task: Any) -> dict:
    """Env params as JSON: ``{leaf path: value}``."""
    flat, _ = jax.tree_util.tree_flatten_with_path(task)
    return {jax.tree_util.keystr(path): np.asarray(leaf).tolist() for path, leaf in flat}


def config_from_json(data: dict) -> PPOConfig:
    """A :class:`~eieo_jax.ppo.PPOConfig` from ``dataclasses.asdict`` read back from JSON (lists to tuples)."""
    network = NetworkConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in data["network"].items()})
    return PPOConfig(**{**data, "network": network})


def save_params(path: Path, params: Any) -> None:
    """``params`` (host arrays) as an orbax checkpoint at ``path``."""
    import orbax.checkpoint as ocp

    ckpt = ocp.StandardCheckpointer()
    ckpt.save(Path(path).absolute(), jax.tree.map(np.asarray, params), force=True)
    ckpt.wait_until_finished()


def load_params(path: Path, like: Any = None, n: int | None = None) -> Any:
    """The checkpoint at ``path``; ``like``: one item's structure, restored with a leading ``[n]`` when ``n``."""
    import orbax.checkpoint as ocp

    if like is None:
        return ocp.StandardCheckpointer().restore(Path(path).absolute())
    lead = () if n is None else (n,)
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(lead + jnp.shape(x), jnp.result_type(x)), like)
    return ocp.StandardCheckpointer().restore(Path(path).absolute(), abstract)
