"""The plain data a table hands the pipeline, below both: a column's curriculum before it becomes a
:class:`~eieo_jax.curriculum.Curriculum` (:class:`StagePlan`), a task whose threshold is calibrated
(:class:`TaskKey`), the schedule kind each Ours method asks its table for (:data:`SCHEDULE_KINDS`,
:func:`schedule_kind`) and a column's text in run ids (:func:`column_tag`).

The tables (:mod:`experiments.tables.tabledef`, which re-exports all of them) describe experiments with these; the
pipeline plans from them without importing a table, and the report reads column tags with :func:`column_tag`
(issue 44: "records go up, the report never comes down")."""

from __future__ import annotations

import dataclasses

#: the schedule kind each Ours method asks its table for (``TableDef.plan``): ``paper`` is the table's own
#: schedule for the column (Navigation 1's barrier sizes, the lander's obstacle sizes, the Ant's band widths, the
#: reference schedule of a Navigation 2 pair, the reward weights of Fetch and Feeding); the others name one
SCHEDULE_KINDS = {"ours": "paper", "ours-forward": "forward", "ours-backward": "backward", "ours-reward": "reward",
                  "ours-auto-reward": "auto-reward", "ours-auto-barrier": "auto-barrier"}


def schedule_kind(method: str) -> str:
    """The schedule kind of a curriculum method (``Method.plan_as`` first: ``ours-head`` plans as ``ours``)."""
    from eieo_jax import get_method

    name = get_method(method).plan_as or method
    if name not in SCHEDULE_KINDS:
        raise ValueError(f"method {method!r} has no curriculum schedule; curriculum methods: {sorted(SCHEDULE_KINDS)}")
    return SCHEDULE_KINDS[name]


def column_tag(column) -> str:
    """A table's column as text for run ids and records: ``7`` for a size, ``LL-LR`` for a pair
    (``TableDef.tag``)."""
    return "-".join(column) if isinstance(column, tuple) else f"{column:g}" if isinstance(column, float) \
        else str(column)


@dataclasses.dataclass(frozen=True)
class StagePlan:
    """A column's curriculum for one Ours variant, before it becomes a :class:`~eieo_jax.curriculum.Curriculum`.

    kind: ``"scale"`` (``values`` are barrier sizes/width vectors of ``field``), ``"reward"`` (``values`` are
    weights α) or ``"auto-barrier"`` (``n_stages`` barrier sets from Algorithm 2). threshold_names: the task
    whose threshold each stage (relaxed first) must reach. rows: table rows the program needs. stage_budget:
    env steps before a stuck stage is split (auto-reward; 0 = off)."""

    kind: str
    values: tuple = ()
    field: str = "barrier_size"
    threshold_names: tuple = ()
    rows: int = 0
    stage_budget: int = 0
    n_stages: int = 0


@dataclasses.dataclass(frozen=True)
class TaskKey:
    """A task whose threshold a table calibrates (or takes from the paper).

    role: ``"target"`` (a target task), ``"relaxed"`` (its barrier's penalty off) or ``"stage"`` (an intermediate
    curriculum stage: the target's task with its threshold calibrated apart). target: the target class (pair
    tables; None on Navigation 1). size: Navigation 1's barrier size (None elsewhere). ``name`` is the key's text
    in the threshold caches, ``StagePlan.threshold_names`` and the run ids (``relaxed``, ``size7``, ``L``,
    ``relaxed-L``, ``stage-L``); code reads the fields, never the name."""

    role: str = "target"
    target: str | None = None
    size: float | None = None

    def __post_init__(self):
        if self.role not in ("target", "relaxed", "stage"):
            raise ValueError(f"TaskKey.role must be target, relaxed or stage, got {self.role!r}")

    @property
    def name(self) -> str:
        if self.size is not None:
            return f"size{self.size:g}"
        if self.target is None:
            return self.role
        return self.target if self.role == "target" else f"{self.role}-{self.target}"

    def __str__(self) -> str:
        return self.name


@dataclasses.dataclass(frozen=True)
class ColumnSpec:
    """One column of a table as plain data (no JAX), what the pipeline plans a column's runs from.

    column: the table's own value (a size, a ``(source, target)`` pair); tag: its text in run ids
    (:func:`column_tag`); label: its text in tables. target_codes / source_codes: the homotopy class codes, one per
    barrier, of the target and of the source. success: the task whose threshold decides success. source_key:
    columns with one key share their sources; source_class: the class name a source must be in. plans: schedule
    kind (:data:`SCHEDULE_KINDS`) -> :class:`StagePlan`, for the kinds the sweep runs. describe: the column's
    metadata in every record."""

    column: object
    tag: str
    label: str
    target_codes: tuple
    source_codes: tuple
    success: TaskKey
    source_key: object
    source_class: str
    plans: dict = dataclasses.field(default_factory=dict)
    describe: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class TableSpec:
    """A table as plain data for one sweep: its name, the success margin (success at threshold − margin), whether
    every reference-MLP method shares one program (``merge_groups``), its hyperparameters over the defaults, its
    columns (:class:`ColumnSpec`, in the sweep's order) and, under the reference protocol, its fixed stage
    steps."""

    name: str
    margin: float
    merge_groups: bool
    hp: dict
    columns: tuple
    #: the reference protocol's fixed steps per stage (relaxed first) by the number of stages, for the plans of a
    #: ``--protocol reference`` sweep (empty otherwise)
    reference_steps: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        tags = [c.tag for c in self.columns]
        if len(set(tags)) != len(tags):
            raise ValueError(f"TableSpec {self.name}: column tags repeat: {tags}")

    def column(self, column) -> ColumnSpec:
        """The spec of ``column`` (the table's value or its tag)."""
        for c in self.columns:
            if c.column == column or c.tag == column:
                return c
        raise KeyError(f"table {self.name} has no column {column!r} in this sweep; columns: "
                       f"{[c.tag for c in self.columns]}")


@dataclasses.dataclass(frozen=True)
class TableGrid:
    """What a table hands the pipeline for one sweep, in one call (``TableDef.grid``): the :class:`TableSpec`,
    the env, the target task of every column (``targets[tag]``: the env's params, a pytree) and the hook that
    adjusts a curriculum's rows (``stage_rows(curriculum, column_spec, plan)``: the reference's quirks where a
    table has them; identity otherwise)."""

    spec: TableSpec
    env: object
    targets: dict
    stage_rows: object
