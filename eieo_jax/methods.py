"""The transfer methods of the paper as data: initial parameters, loss-term coefficients, architecture.

Every method is a :class:`Method` preset turned into a traced :class:`~eieo_jax.loop.Run` by :func:`make_run`.
Methods that share a network architecture (``Method.network``) share one compiled program: Fine-tune, L²-SP,
BSS, entropy bonus, Ours and Random all use the reference MLP; PNN, deeper and dropout have their own.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import jax
import jax.numpy as jnp

from eieo_jax import validate
from eieo_jax.networks import NetworkConfig, pnn_from_source
from eieo_jax import curriculum as curricula
from eieo_jax.curriculum import Curriculum, StageRule
from eieo_jax.loop import CurriculumTrainer, Run
from eieo_jax.ppo import Hyperparams, PPOConfig


@dataclasses.dataclass(frozen=True)
class Method:
    """A transfer method.

    name: identifier used by the sweep. from_source: start from the source policy (else fresh parameters).
    hp: hyperparameter overrides (:class:`~eieo_jax.ppo.Hyperparams`). network: architecture (a different
    architecture is a different compiled program). curriculum: uses the Ease-In-Ease-Out stage table.
    reset_head: start from the source with its policy head and log-std re-initialised (the trunks and the value
    head kept): a saturated source's head points its mean past the action bound, a fresh one starts inside.
    plan_as: the method whose curriculum (stage table) this one uses ("" = its own).
    label, letter, colour: how tables and figures name it (its row label, default its name; the superscript
    letter of the paper's Welch tests, "" for none; a matplotlib colour, "" for the cycle's next). Descriptive
    only: none of them is part of a run's identity (``experiments.pipeline.runkey.DESCRIPTIVE_FIELDS``).
    """

    name: str
    from_source: bool = True
    hp: Mapping[str, float] = dataclasses.field(default_factory=dict)
    network: NetworkConfig = NetworkConfig()
    curriculum: bool = False
    reset_head: bool = False
    plan_as: str = ""
    description: str = ""
    label: str = ""
    letter: str = ""
    colour: str = ""

    def __post_init__(self):
        if not self.label:
            object.__setattr__(self, "label", self.name)


#: every method, in the tables' order (Ours and its variants, the paper's baselines, the appendix's regularisers)
METHODS: dict[str, Method] = {m.name: m for m in [
    Method("ours", curriculum=True, label="Ours", colour="tab:red",
           description="Ease-In-Ease-Out: relax the barrier, then the paper's schedule"),
    Method("ours-forward", curriculum=True, label="Ours: barrier (forward)", colour="tab:red",
           description="Ours, Nav2 barrier sets growing the upper barrier first"),
    Method("ours-backward", curriculum=True, label="Ours: barrier (backward)", colour="darkred",
           description="Ours, Nav2 barrier sets growing the lower barrier first"),
    Method("ours-reward", curriculum=True, label="Ours: reward", colour="tab:orange",
           description="Ours, reward-weight schedule (Nav2: α = 0.001 … 1)"),
    Method("ours-auto-reward", curriculum=True, label="Ours: auto-reward", colour="gold",
           description="Ours, α = 1 after relaxing; a stuck stage gets a midpoint-α stage inserted (in the jit)"),
    Method("ours-auto-barrier", curriculum=True, label="Ours: auto-barrier (Alg. 2)", colour="magenta",
           description="Ours, barrier-set schedule from Algorithm 2 on the source and relaxed trajectories"),
    Method("ours-head", curriculum=True, reset_head=True, plan_as="ours", label="Ours: fresh policy head",
           description="Ours with the source's policy head and log-std re-initialised (trunks and critic kept)"),
    Method("pnn", network=NetworkConfig(kind="pnn"), label="PNN", letter="p", colour="tab:purple",
           description="progressive net: frozen source column, laterals inside the tanh, new heads"),
    Method("l2sp", hp=dict(l2sp_alpha=0.01, l2sp_beta=5e-4), label="L²-SP", letter="l", colour="tab:green",
           description="L²-SP: 0.01·Σ mean((θ−θ_src)²) + 5e-4·Σ mean(θ²)"),
    Method("bss", hp=dict(bss_eta=1e-3, l2sp_beta=5e-4), label="BSS", letter="b", colour="tab:brown",
           description="BSS: 0.001·Σ σ_min(F)² (policy and value features) + 5e-4·Σ mean(θ²)"),
    Method("finetune", label="Fine-tune", letter="f", colour="tab:blue",
           description="naive fine-tuning of the source on the target"),
    Method("random", from_source=False, label="Random", colour="tab:gray",
           description="train from scratch on the target (reference)"),
    Method("entropy", hp=dict(ent_coef=0.05), label="Entropy", colour="tab:olive",
           description="fine-tune with entropy bonus 0.05"),
    Method("deeper", network=NetworkConfig(hidden=(64, 64, 64, 64)), label="Deeper", colour="tab:cyan",
           description="fine-tune a 4×64 network (its source is trained with the same architecture)"),
    Method("dropout", network=NetworkConfig(dropout=0.5), label="Dropout", colour="tab:pink",
           description="fine-tune with dropout 0.5 on the hidden layers (off at evaluation)"),
]}


def program_of(method: Method, base: PPOConfig, n_stages: int, merge: bool = False) -> tuple[str, PPOConfig]:
    """(program name, static config) of ``method``'s compiled program, the one rule the sweep and
    :func:`eieo_jax.transfer` group methods by: one program per architecture (its ``network``), per loss set (only
    a program whose methods use BSS pays for its eigendecompositions: ``with_bss``) and per curriculum (``n_stages``
    rows compiled in; a method without one evaluates once). ``merge``: every reference-MLP method in one program
    with the BSS term and the rows compiled in (fewer, larger programs: the MJX tables' ``merge_groups``). ``base``
    is the learner (its ``with_bss`` False for the unmerged programs)."""
    if merge and method.network == NetworkConfig():
        return "mlp-all", dataclasses.replace(base, with_bss=True, n_stages=n_stages)
    if method.hp.get("bss_eta", 0.0):
        return "bss", dataclasses.replace(base, with_bss=True)
    if method.network != NetworkConfig():
        return method.name, dataclasses.replace(base, network=method.network)
    if method.curriculum:
        return "mlp-curriculum", dataclasses.replace(base, n_stages=n_stages)
    # without a curriculum the stage evaluation would repeat the target's: a one-row program evaluates once
    return "mlp", base


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; known methods: {sorted(METHODS)}")
    return METHODS[name]


def initial_params(trainer: CurriculumTrainer, key: jax.Array, method: Method, source_params: Any | None) -> Any:
    """The parameters a method starts from. For PNN: a fresh network whose source column is the source's
    hidden layers. ``source_params`` must come from a network with the trainer's hidden sizes."""
    fresh = trainer.network.init(key, trainer.env.obs_size)
    if not method.from_source:
        return fresh
    if source_params is None:
        raise ValueError(f"method {method.name!r} starts from a source policy: pass source_params")
    if trainer.network.config.kind == "pnn":
        return pnn_from_source(fresh, source_params)
    if jax.tree.structure(fresh) != jax.tree.structure(source_params) or any(
            a.shape != b.shape for a, b in zip(jax.tree.leaves(fresh), jax.tree.leaves(source_params))):
        raise ValueError(f"source_params do not match the network of method {method.name!r} "
                         f"({trainer.network.config}); train the source with the same architecture")
    if method.reset_head:
        return {**source_params, **{k: fresh[k] for k in POLICY_HEAD if k in fresh}}
    return source_params


#: the parameters ``Method.reset_head`` re-initialises: the policy head and the state-independent log-std
POLICY_HEAD = ("pi_head", "log_std")


def make_run(
    trainer: CurriculumTrainer,
    key: jax.Array,
    method: Method | str,
    target: Any,
    target_threshold: float = float("inf"),
    source_params: Any | None = None,
    curriculum: Curriculum | None = None,
    target_class=None,
    source_class=None,
    stage_budget: int = 0,
    max_stages: int | None = None,
    rule: StageRule | None = None,
    base_hp: dict | None = None,
    **hp_overrides: float,
) -> Run:
    """Build the traced :class:`Run` of one method. Curriculum methods need ``curriculum`` (at most
    ``trainer.config.n_stages`` rows; padded); the others train on ``target`` alone. ``target_class`` /
    ``source_class``: homotopy-class codes (``envs.LEFT`` ...; one per barrier or a scalar for all) for the
    success and stage-convergence rules of :class:`~eieo_jax.loop.Run`; None = no class requirement.
    ``stage_budget``: env steps after which a stuck reward-weight stage gets a midpoint stage inserted (0 = off;
    needs free rows: ``trainer.config.n_stages`` larger than the curriculum). ``max_stages``: rows the table may
    grow to (default: the program's ``n_stages``). ``rule``: the :class:`~eieo_jax.curriculum.StageRule`
    (default :meth:`~eieo_jax.curriculum.StageRule.online` with ``|target_threshold|`` as the return scale when it
    is finite). ``base_hp``: a table's hyperparameters (e.g. the Ant's learning rate), below the method's own
    (the entropy method's ``ent_coef`` wins) and ``hp_overrides``."""
    if not isinstance(trainer, CurriculumTrainer):
        raise TypeError(f"make_run expects the trainer of eieo_jax.make_train(env, config), got "
                        f"{type(trainer).__name__}")
    method = get_method(method) if isinstance(method, str) else method
    if not isinstance(method, Method):
        raise TypeError(f"method must be a method name {sorted(METHODS)} or an eieo_jax.Method, got {method!r}")
    _check_run_args(target_threshold, curriculum, stage_budget, max_stages, rule, base_hp)
    if method.network != trainer.config.network:
        raise ValueError(f"method {method.name!r} needs network {method.network}, the trainer has "
                         f"{trainer.config.network}; build a trainer per architecture")
    _check_env_params(trainer, target, "target")
    params = initial_params(trainer, key, method, source_params)
    if method.curriculum and curriculum is None:
        raise ValueError(f"method {method.name!r} needs a curriculum (see eieo_jax.curriculum)")
    if not method.curriculum and curriculum is not None:
        raise ValueError(f"method {method.name!r} trains on the target only; do not pass a curriculum")
    curriculum = curricula.pad(curriculum or curricula.single(target), trainer.config.n_stages)
    hp = Hyperparams.make(**{**(base_hp or {}), **method.hp, **hp_overrides})
    if rule is None:
        scale = abs(float(target_threshold)) if abs(float(target_threshold)) < float("inf") else 1.0
        rule = StageRule.online(scale=max(scale, 1e-6))
    return Run(init_params=params, anchor_params=params, curriculum=curriculum, target=target,
               target_threshold=jnp.asarray(target_threshold, jnp.float32),
               target_class=validate.class_codes("target_class", target_class, trainer.env),
               source_class=validate.class_codes("source_class", source_class, trainer.env), hp=hp,
               stage_budget=jnp.asarray(stage_budget, jnp.int32),
               max_stages=jnp.asarray(trainer.config.n_stages if max_stages is None else max_stages, jnp.int32),
               rule=rule)


def _check_run_args(target_threshold, curriculum, stage_budget, max_stages, rule, base_hp) -> None:
    """``make_run``'s scalar and typed arguments (traced values pass)."""
    validate.number("target_threshold", target_threshold, finite=False)  # +inf: never solved; NaN is refused
    if curriculum is not None and not isinstance(curriculum, Curriculum):
        raise TypeError(f"curriculum must be an eieo_jax.Curriculum (eieo_jax.curriculum builders), got "
                        f"{type(curriculum).__name__}")
    validate.steps("stage_budget (env steps; 0 = off)", stage_budget)
    if max_stages is not None:
        validate.integer("max_stages", max_stages, lo=1, hi=2**31 - 1)
    if rule is not None and not isinstance(rule, StageRule):
        raise TypeError(f"rule must be an eieo_jax.StageRule (StageRule.make / .online ...), got {rule!r}")
    if base_hp is not None and not isinstance(base_hp, Mapping):
        raise TypeError(f"base_hp must be a dict of hyperparameters, got {base_hp!r}")


def _check_env_params(trainer: CurriculumTrainer, params: Any, what: str) -> None:
    """Raise ``ValueError`` unless ``params`` are ``EnvParams`` of the trainer's env (same type and leaf shapes)."""
    want = trainer.env.default_params()
    if type(params) is not type(want):
        raise ValueError(f"{what} is a {type(params).__name__}, but the trainer's env {type(trainer.env).__name__} "
                         f"takes {type(want).__name__} (build them with trainer.env.make_params(...))")
    got_shapes = [jnp.shape(x) for x in jax.tree.leaves(params)]
    want_shapes = [jnp.shape(x) for x in jax.tree.leaves(want)]
    if got_shapes != want_shapes:
        raise ValueError(f"{what}'s leaves have shapes {got_shapes}, the env's {want_shapes} (another env "
                         f"configuration, e.g. cells per barrier?)")


def stack_runs(runs: list[Run]) -> Run:
    """Stack runs along a new leading axis for ``vmap``; they must share one structure and leaf shapes (one
    trainer's runs: ``ValueError`` naming the first run and field that differ)."""
    if isinstance(runs, Run) or not hasattr(runs, "__iter__"):
        raise TypeError(f"stack_runs takes a list of Runs (from make_run), got {type(runs).__name__}")
    runs = list(runs)
    if not runs:
        raise ValueError("stack_runs needs at least one Run")
    for i, run in enumerate(runs):
        if not isinstance(run, Run):
            raise TypeError(f"stack_runs: runs[{i}] is a {type(run).__name__}, not a Run (build it with make_run)")
    first, treedef = jax.tree_util.tree_flatten_with_path(runs[0])
    for i, run in enumerate(runs[1:], 1):
        leaves, other = jax.tree_util.tree_flatten_with_path(run)
        if other != treedef:
            raise ValueError(f"stack_runs: runs[{i}] has another structure than runs[0] (another env, network or "
                             f"curriculum length?); stack the runs of one trainer")
        for (path, a), (_, b) in zip(first, leaves):
            if jnp.shape(a) != jnp.shape(b) or jnp.result_type(a) != jnp.result_type(b):
                raise ValueError(f"stack_runs: runs[{i}]{jax.tree_util.keystr(path)} is {jnp.result_type(b)}"
                                 f"{list(jnp.shape(b))}, runs[0]'s {jnp.result_type(a)}{list(jnp.shape(a))}; "
                                 f"stack the runs of one trainer")
    return jax.tree.map(lambda *x: jnp.stack(x), *runs)
