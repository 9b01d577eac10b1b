"""Tables as data: every registered table's :class:`TableSpec` is plain data (no JAX arrays, JSON-able metadata,
one plan per schedule kind asked for), and the pipeline's ``plan_grid`` calls its table once, for the grid."""

import dataclasses
import json

import jax
import numpy as np
import pytest

import eieo_jax as ej
from experiments import sweep
from experiments.pipeline import plan, sources
from experiments.pipeline.tablespec import ColumnSpec, TableSpec, schedule_kind
from experiments.tables import REGISTRY, table_def


def _leaves_are_plain(obj) -> bool:
    return not any(isinstance(x, jax.Array) for x in jax.tree.leaves(obj))


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_every_tables_spec_is_plain_data(name):
    tdef = table_def(name)
    kinds = tuple(dict.fromkeys(schedule_kind(m) for m in tdef.methods if ej.get_method(m).curriculum))
    spec = tdef.spec(list(tdef.columns), kinds, tdef.budget)
    assert isinstance(spec, TableSpec) and spec.name == tdef.name and len(spec.columns) == len(tdef.columns)
    for col in spec.columns:
        assert isinstance(col, ColumnSpec) and col.tag == tdef.tag(col.column)
        assert set(col.plans) == set(kinds)
        for kind, p in col.plans.items():
            assert p == tdef.plan(col.column, kind, tdef.budget)
        assert [list(col.target_codes), list(col.source_codes)] == [list(c) for c in tdef.class_codes(col.column)]
        assert col.success == tdef.success_task(col.column) and col.source_key == tdef.source_key(col.column)
        json.dumps(col.describe)
        assert _leaves_are_plain(dataclasses.astuple(col))
    assert spec.column(spec.columns[0].tag) is spec.columns[0]
    with pytest.raises(KeyError, match="no column"):
        spec.column("no-such-column")


class OnlyGrid:
    """A table that answers ``grid`` and nothing else (attributes that are plain data pass through)."""

    def __init__(self, tdef):
        self._tdef, self.calls = tdef, 0

    def grid(self, *args, **kwargs):
        self.calls += 1
        return self._tdef.grid(*args, **kwargs)

    def __getattr__(self, name):
        raise AssertionError(f"plan_grid called back into the table: {name}")


def test_plan_grid_calls_its_table_once_for_the_grid():
    tdef = table_def("nav1")
    s = plan.resolve(sweep.parse_args(["nav1", "--quick", "--methods", "ours", "random", "--sizes", "1", "7"]),
                     tdef)
    env = tdef.make_env()
    base = ej.PPOConfig(total_steps=s.budget, with_bss=False, **tdef.ppo_options)
    params = ej.make_train(env, base).network.init(jax.random.key(0), env.obs_size)
    params = jax.tree.map(np.asarray, params)
    found = {(repr(ej.NetworkConfig()), k): [sources.Source(params, {"digest": f"d{k}", "index": 0})] for k in (1, 7)}
    names = {n for c in s.columns
             for n in (tdef.success_task(c).name, *tdef.plan(c, "paper", s.budget).threshold_names)}
    prep = plan.Prepared(env=env, base=base, source_of=found, missing={}, threshold=dict.fromkeys(names, 50.0),
                         tasks={})
    only = OnlyGrid(tdef)
    got = plan.plan_grid(s, only, prep)
    assert only.calls == 1
    assert len(got.wanted) == 2 * 2 * s.seeds and got.wanted == plan.plan_grid(s, tdef, prep).wanted
