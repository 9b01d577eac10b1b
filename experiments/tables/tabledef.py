"""What the sweep needs to know about a paper table (:class:`TableDef`), and the Ours curriculum variants.

A table is a grid of *columns* (Table 1: barrier sizes; Table 2: ordered source → target class pairs) × methods ×
seeds. For each column the definition gives the target task and its classes, the source it transfers from, the
name of the task whose threshold decides success, and Ours' curricula. The sweep (``experiments.sweep``) does the
rest the same way for every table: sources, thresholds, grouped vmapped runs, records, tables, plots.

Ours variants (methods ``ours`` …, all the same compiled program as the reference MLP when their tables have the
same number of rows):

* ``ours`` — the paper's hand-made schedule of the table (Table 1: barrier sizes; Table 2: the barrier-set order
  the reference used for the pair, SPEC §3.5);
* ``ours-forward`` / ``ours-backward`` — Table 2's barrier-set schedules growing the upper / the lower barrier
  first; ``ours-reward`` — the reward-weight schedule;
* ``ours-auto-reward`` — relaxed stage, then the target at α = 1; a stage that has not converged within its
  share of the budget (budget / ``rows``) gets a stage at the midpoint α inserted before it, inside the jit
  (:func:`eieo_jax.curriculum.insert_midpoint`), while the table has fewer than ``rows`` stages;
* ``ours-auto-barrier`` — relaxed stage, then Algorithm 2 (:mod:`eieo_jax.homotopy`) builds the barrier-set
  schedule from the source and the relaxed trajectories (two phases; see ``experiments.sweep``).
"""

from __future__ import annotations

from typing import Any, Hashable, Sequence

# the plain data the pipeline plans from lives below it (issue 44), re-exported here for the tables and their tests
from experiments.pipeline.tablespec import (  # noqa: F401
    SCHEDULE_KINDS, ColumnSpec, StagePlan, TableGrid, TableSpec, TaskKey, column_tag, schedule_kind)


def reward_plan(target: str, weights: tuple) -> StagePlan:
    """Relaxed, then one stage per barrier weight α in ``weights``: the last at the target's threshold, the earlier
    ones at the ``stage`` task's, the relaxed one at the ``relaxed`` task's (:class:`TaskKey`)."""
    names = ((TaskKey("relaxed", target).name,) + (TaskKey("stage", target).name,) * (len(weights) - 1)
             + (TaskKey(target=target).name,))
    return StagePlan("reward", tuple(weights), threshold_names=names, rows=len(weights) + 1)


def auto_reward_plan(target: str, rows: int, budget: int) -> StagePlan:
    """``ours-auto-reward``: relaxed, then α = 1, midpoints inserted while the table has fewer than ``rows``."""
    return StagePlan("reward", (1.0,), threshold_names=(TaskKey("relaxed", target).name, TaskKey(target=target).name),
                     rows=rows, stage_budget=budget // rows)


class TableDef:
    """Interface of a paper table for the sweep; see the module docstring. Subclasses set the attributes and
    implement the methods."""

    name: str
    title: str
    methods: tuple
    #: the methods the table can run besides its defaults; a curriculum method must be listed (the table plans its
    #: schedule kind), while every method without a curriculum runs on any table (``experiments.sweep.table_methods``)
    all_methods: tuple
    columns: tuple
    seeds: int
    budget: int
    margin: float
    calibrate: bool  # default: calibrate thresholds (Table 1) or use the paper's (Table 2)
    paper: dict
    paper_letters: dict
    paper_thresholds_note: str = ""
    auto_barrier_cells: int = 8  # barrier cells (per side / per barrier) of ours-auto-barrier's env
    column_flag: str = "sizes"  # the CLI flag that picks columns (--sizes / --pairs)
    column_sets: dict = {}  # named column lists for that flag (e.g. nav2 --pairs table2)
    source_budget_factor: int = 1  # sources train for this many × the budget
    source_candidates: int = 2  # source candidates per round and source task (the best passing ones kept)
    #: the return a source candidate's best training-time evaluation must reach to pass (besides its class), or
    #: None (the class check only): the Ant's Down source must pass the table's own bar on Down
    source_bar: float | None = None
    n_sources: int = 1  # independent sources per source task (--sources); transfer seeds are spread over them
    #: which passing candidates become the sources (``--source-pick``): "return" (the best returns) or "steerable"
    #: (the least pinned at an action bound first; ``experiments.pipeline.sources.PICK_ORDERS``)
    source_pick: str = "return"
    #: the reference protocol (``--protocol reference``, SPEC §1.3): fixed env steps of the relaxed stage and of
    #: every later stage, and the counting rule's margin (first checkpoint with return > stage max − margin or
    #: ≥ the stage's threshold)
    #: PPOConfig fields the table's learner sets (e.g. the lander's 2-episode evaluation every 10 updates)
    ppo_options: dict = {}
    quick_budget: int = 512  # --quick's budget (at least one evaluation period)
    #: hyperparameters of every run of the table (:class:`~eieo_jax.ppo.Hyperparams`; a method's own win)
    hp: dict = {}
    #: hyperparameters the online and threshold protocols add over ``hp`` (our learner's choices; the reference
    #: protocol leaves them out, ``--hp`` still wins)
    online_hp: dict = {}
    #: the table's defaults for the online stage rule: ``StageRule`` fields by name, over
    #: :meth:`eieo_jax.curriculum.StageRule.online`'s (the command-line flags, one per field, override these)
    stage_rule: dict = {}
    #: run every reference-MLP method in one program (worth it where an update's cost barely grows with the batch)
    merge_groups: bool = False
    #: print and store the sanity rows (the zero-action and uniform-random policies by the table's rule)
    sanity_rows: bool = False
    curve_ylim: tuple = (20.0, 70.0)  # learning curves' return axis
    stage_ylim: tuple = (-100.0, 70.0)  # stage timelines' return axis
    curves_per_row: int = 6
    reference_relax_steps: int = 0
    reference_stage_steps: int = 0
    reference_margin: float = 0.0

    def eval_period(self) -> int:
        """Env steps of one evaluation period of the table's PPO (``n_envs × n_steps × eval_every`` of
        ``ppo_options``, the ``PPOConfig`` defaults otherwise: 1 × 128 × 1). A run trains whole periods of its
        budget (``PPOConfig.n_updates``)."""
        opts = self.ppo_options
        return opts.get("n_envs", 1) * opts.get("n_steps", 128) * opts.get("eval_every", 1)

    def run_methods(self, methods, curricula=()) -> list[str]:
        """The methods a sweep runs: ``methods`` (default: the table's) and ``ours-<c>`` for each curriculum in
        ``curricula``, each once in order of appearance."""
        out = list(methods or self.methods) + [f"ours-{c}" for c in curricula]
        return list(dict.fromkeys(out))

    def make_env(self, cells: int = 1, reference: bool = False) -> Any:
        """The table's env; ``reference``: with the reference code's quirks that are env options (PID state
        carried across training episodes)."""
        raise NotImplementedError

    def reference_steps(self, n_stages: int) -> list[int]:
        """Fixed steps per stage under the reference protocol (relaxed stage first)."""
        return [self.reference_relax_steps] + [self.reference_stage_steps] * (n_stages - 1)

    def stage_rows(self, cur, column, plan, reference: bool = False):
        """Hook: adjust a curriculum's rows (e.g. the reference's bugs in its reward-weight envs)."""
        return cur

    def parse_column(self, text: str) -> Hashable:
        raise NotImplementedError

    def column_label(self, column) -> str:
        return str(column)

    #: a column as text for ids and records: ``7`` for a size, ``LL-LR`` for a pair
    tag = staticmethod(column_tag)

    def sanity_policies(self, env, column) -> dict:
        """Hook: the table's own policies that must fail on ``column``'s target, ``{name: policy(obs, key)}``
        (beside the zero action and the uniform sample every table gets)."""
        return {}

    def trajectory_figure(self, records: list, methods: list, columns: list, path) -> Any:
        """The table's trajectory PNG (None: none)."""
        return None

    def source_key(self, column) -> Hashable:
        """Columns with the same key share one source policy."""
        raise NotImplementedError

    def source_task(self, env, key) -> Any:
        raise NotImplementedError

    def source_class_name(self, key) -> str:
        """Class name the source must be in (compared with :meth:`class_name` of its check)."""
        raise NotImplementedError

    def class_name(self, codes: Sequence[int]) -> str:
        raise NotImplementedError

    def target_task(self, env, column) -> Any:
        raise NotImplementedError

    def class_codes(self, column) -> tuple[list[int], list[int]]:
        """(target class codes, source class codes), one per barrier."""
        raise NotImplementedError

    def success_task(self, column) -> TaskKey:
        """The task whose threshold decides success in ``column``."""
        raise NotImplementedError

    def threshold_tasks(self, columns, methods) -> list[TaskKey]:
        raise NotImplementedError

    def task_of(self, env, key: TaskKey) -> Any:
        raise NotImplementedError

    def paper_threshold(self, key: TaskKey) -> float:
        raise NotImplementedError

    def plan(self, column, kind: str, budget: int) -> StagePlan:
        """The stage table of schedule ``kind`` (:data:`SCHEDULE_KINDS`) in ``column``; a kind the table does not
        have is a ``ValueError`` naming it."""
        raise NotImplementedError

    def describe_column(self, column) -> dict:
        """JSON-able metadata of a column for the records."""
        raise NotImplementedError

    # ---- what the pipeline reads: one call per sweep -------------------------------------------------------

    def spec(self, columns, kinds=(), budget: int = 0, reference: bool = False) -> TableSpec:
        """The table as plain data for a sweep of ``columns``: every column's tag, label, class codes, success
        task, source key and class, metadata, and its stage plan for each schedule kind in ``kinds``;
        ``reference``: also the reference protocol's fixed steps (:meth:`reference_steps`) of those plans."""
        cols = []
        for c in columns:
            target_codes, source_codes = self.class_codes(c)
            key = self.source_key(c)
            cols.append(ColumnSpec(
                column=c, tag=self.tag(c), label=self.column_label(c), target_codes=tuple(target_codes),
                source_codes=tuple(source_codes), success=self.success_task(c), source_key=key,
                source_class=self.source_class_name(key), plans={k: self.plan(c, k, budget) for k in kinds},
                describe=self.describe_column(c)))
        lengths = {len(p.threshold_names) for c in cols for p in c.plans.values() if p.kind != "auto-barrier"}
        steps = {n: tuple(self.reference_steps(n)) for n in sorted(lengths)} if reference else {}
        return TableSpec(name=self.name, margin=self.margin, merge_groups=self.merge_groups, hp=dict(self.hp),
                         columns=tuple(cols), reference_steps=steps)

    def grid(self, columns, kinds=(), budget: int = 0, reference: bool = False, cells: int = 1) -> TableGrid:
        """Everything the pipeline plans a sweep's runs from, in one call (:class:`TableGrid`): the
        :meth:`spec`, the env (:meth:`make_env`), every column's target task (:meth:`target_task`) and the
        curriculum-row hook (:meth:`stage_rows`, bound to ``reference``). ``cells``: cells per barrier
        (Algorithm 2's finer grid)."""
        spec = self.spec(columns, kinds, budget, reference=reference)
        env = self.make_env(cells=cells, reference=reference)
        targets = {c.tag: self.target_task(env, c.column) for c in spec.columns}

        def stage_rows(cur, column: ColumnSpec, plan):
            return self.stage_rows(cur, column.column, plan, reference=reference)

        return TableGrid(spec=spec, env=env, targets=targets, stage_rows=stage_rows)


class PairTable(TableDef):
    """A table whose columns are ordered (source class, target class) pairs, sources trained on their class and
    targets set by the env's ``homotopy`` parameter (Table 2, Table 3). Subclasses set ``classes`` and
    ``env_label`` (for error messages) and ``example``.

    Tables of one-barrier envs set ``env_name`` (the registered env) and ``class_code`` (class name -> the env's
    class code) and get the env, the class names and codes and the tasks ``<class>``, ``relaxed-<class>`` (the
    barrier mask off) and ``stage-<class>`` (an intermediate curriculum stage: the target task, its threshold
    apart) from here (Tables 4 and 5)."""

    classes: tuple = ()
    env_label: str = ""
    example: str = ""
    column_flag = "pairs"
    env_name: str = ""
    class_code: dict = {}
    #: static options of the env (``--env-option``; set per sweep like ``hp``), over the table's own
    env_options: dict = {}
    #: the table's static env options (``--env-option`` overrides them)
    default_env_options: dict = {}
    #: the task kinds besides the target that get thresholds
    threshold_kinds: tuple = ("relaxed", "stage")

    def make_env(self, cells: int = 1, reference: bool = False):
        import envs

        return envs.make(self.env_name, **{**self.default_env_options, **self.env_options})

    def class_name(self, codes):
        import envs

        return envs.env_class(self.env_name).class_names[int(codes[0])]

    def class_codes(self, column):
        return [self.class_code[column[1]]], [self.class_code[column[0]]]

    def threshold_tasks(self, columns, methods):
        targets = sorted({c[1] for c in columns})
        return ([TaskKey(target=t) for t in targets]
                + [TaskKey(role, t) for t in targets for role in self.threshold_kinds])

    def task_of(self, env, key):
        import jax.numpy as jnp

        params = env.make_params(homotopy=key.target)
        return params.replace(barrier_mask=jnp.zeros_like(params.barrier_mask)) if key.role == "relaxed" else params

    def parse_column(self, text):
        if text == "all":
            raise ValueError("'all' is expanded by the sweep")
        parts = [p for p in text.replace("→", "-").replace(">", "-").split("-") if p]
        if len(parts) != 2 or any(p not in self.classes for p in parts) or parts[0] == parts[1]:
            raise ValueError(f"a {self.env_label} pair is SOURCE-TARGET with two different classes of "
                             f"{self.classes}, e.g. {self.example}; got {text!r}")
        return tuple(parts)

    def column_label(self, column):
        return f"{column[0]}→{column[1]}"

    def source_key(self, column):
        return column[0]

    def source_task(self, env, key):
        return env.make_params(homotopy=key)

    def source_class_name(self, key):
        return key

    def target_task(self, env, column):
        return env.make_params(homotopy=column[1])

    def success_task(self, column):
        return TaskKey(target=column[1])

    def describe_column(self, column):
        return {"pair": f"{column[0]}-{column[1]}", "source_class": column[0], "target_class_name": column[1]}
