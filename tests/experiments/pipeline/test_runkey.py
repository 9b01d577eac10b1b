"""Run identity: keys are data with stable digests; a run key names the method's whole definition; a field added
with its default changes no id; the cache keys keep their schema-2 digests; the schema-1 names the migration
rebuilds are exactly those the code made before (literal ids of a `make sweep` record made at fad2ef2)."""

import dataclasses
import math
from collections.abc import Mapping

import jax
import pytest
from flax import struct

import eieo_jax as ej
import envs
from eieo_jax.curriculum import StageRule
from experiments.pipeline import runkey, runkey_v1
from experiments.tables.table1 import TABLE

#: the `make sweep` run nav1 / size 1 / ours / seed 0 as fad2ef2 named it, and its inputs (from its record)
V1_SOURCE, V1_SETTING = "94c108d4c3236084/s0", "496cfab3f82c1776"
THRESHOLDS = [59.52754465738932, 62.66157786051433]
CONFIG_V1 = ("PPOConfig(n_envs=1, n_steps=128, n_minibatches=4, n_epochs=4, total_steps=256000, network=NetworkConfig("
             "hidden=(64, 64), kind='mlp', dropout=0.0, dropout_on_input=False, dropout_at_eval=False, "
             "pnn_lateral='inside', pnn_freeze_source=True, normalize_obs=False), n_stages=3, eval_episodes=1, "
             "eval_every=1, bootstrap_truncation=False, bss_k=1, with_bss=False, adam_eps=1e-05, normalize_obs=False, "
             "policy='capg')")
#: the digests db6225a (schema 2) made for that run's source and thresholds caches and its id, and its schema-3 id
SOURCE_V2, THRESHOLDS_V2 = "63e1d05af0ee08fa", "c772bc9e3d246e20"
RUN_V2, RUN_V3 = "cabfd1d8f83e6cad", "ce9b1b2119d4bb9f"


def _config():
    return ej.PPOConfig(total_steps=256_000, n_stages=3, with_bss=False)


def _plan():
    return TABLE.plan(1.0, "paper", 256_000)


def _ids(env=None, config=None, method=None, plan=None, rule=None) -> dict:
    """The digests of the nav1 / size 1 / ours run: its source cache, its thresholds cache, its schema-2 and
    schema-3 run keys."""
    env, config = env or envs.Navigation1(), config or _config()
    method, plan = method or ej.METHODS["ours"], plan or _plan()
    rule = rule or StageRule.online(scale=THRESHOLDS[1])
    spec = (V1_SOURCE, THRESHOLDS, "return+class", plan, "online", [64000, 64000], rule, {})
    return {"source": runkey.digest(runkey.source_key(env, config, "size1", "left", 3, 1, 3, {}, "return")),
            "thresholds": runkey.digest(runkey.threshold_key(env, config, "table1", 3, {})),
            "run_v2": runkey.digest(runkey.run_key_v2(env, config, *spec)),
            "run": runkey.digest(runkey.run_key(env, config, method, "paper", *spec))}


COMMITTED = {"source": SOURCE_V2, "thresholds": THRESHOLDS_V2, "run_v2": RUN_V2, "run": RUN_V3}


def test_schema_1_names_are_rebuilt_exactly():
    env = envs.Navigation1()
    assert runkey_v1.env_repr(env) == ("Navigation1(max_steps=150, action_high=0.04, cells_per_side=1, "
                                       "persist_pid=False)")
    assert runkey_v1.config_repr(_config()) == CONFIG_V1
    assert "lr_decay=True" in runkey_v1.config_repr(ej.PPOConfig(lr_decay=True))  # left out only at the old value
    lander = envs.make("lunar")
    assert "iterations=2" in runkey_v1.env_repr(lander)
    assert "iterations" not in runkey_v1.env_repr(envs.make("lunar", iterations=4, ls_iterations=8, eulerdamp=True))
    rule = StageRule.online(scale=THRESHOLDS[1])
    setting = runkey_v1.run_setting(env, _config(), V1_SOURCE, THRESHOLDS, "return+class", _plan(), "online",
                                    [64000, 64000], rule, {})
    assert setting == V1_SETTING


def test_cache_keys_and_schema_2_run_ids_keep_their_digests():
    """Schema 3 changed run keys only: every cached source and threshold is found under its old name, and the
    migration rebuilds the schema-2 run id."""
    assert _ids() == COMMITTED
    lander = envs.make("lunar")
    assert runkey.digest(runkey.source_key(lander, ej.PPOConfig(eval_group=8), "L", "L", 2, 3, 1,
                                           {"learning_rate": 3e-4}, "class")) == "0022b90ee53181af"
    deeper = ej.PPOConfig(network=ej.NetworkConfig(hidden=(64, 64, 64, 64)))
    assert runkey.digest(runkey.threshold_key(envs.make("fetch"), deeper, "fetch", 3, {})) == "9b482289c65f4797"
    key = runkey.source_key(envs.Navigation1(), _config(), "size1", "left", 3, 1, 3, {}, "return")
    assert key["schema"] == runkey.CACHE_SCHEMA == 2 and key["config"]["lr_decay"] is False  # listed as in schema 2
    assert "eval_group" not in key["config"] and runkey.config_key(ej.PPOConfig(eval_group=16))["eval_group"] == 16
    assert "bar" not in key and runkey.source_key(*_source_args(), bar=None) == key  # no bar: the old key
    assert runkey.source_key(*_source_args(), bar=1200.0)["bar"] == 1200.0


def _source_args():
    return envs.Navigation1(), _config(), "size1", "left", 3, 1, 3, {}, "return"


def test_run_keys_are_data_with_stable_digests():
    env, config = envs.Navigation1(), _config()
    key = runkey.run_key(env, config, ej.METHODS["l2sp"], None, "x/s0", THRESHOLDS + [math.inf], "return+class",
                         _plan(), "online", [64000, 64000], StageRule.online(scale=60.0), {})
    assert key["schema"] == runkey.SCHEMA == 3 and key["env"] == {"class": "Navigation1", "options": {}}
    assert key["config"] == {"n_stages": 3, "with_bss": False}  # defaults left out (total_steps too: 256000)
    assert key["method"] == {"name": "l2sp", "hp": {"l2sp_alpha": 0.01, "l2sp_beta": 5e-4}}
    assert key["stage_thresholds"][-1] == "inf" and key["rule"]["relax_gate"] == 1
    d = runkey.digest(key)
    assert len(d) == 16 and d == runkey.digest(dict(reversed(list(key.items()))))  # order of keys does not matter
    # any input changes it: an env option, a config field, the rule, the schedule
    assert runkey.digest({**key, "env": runkey.env_key(envs.Navigation1(persist_pid=True), {})}) != d
    assert runkey.digest({**key, "config": runkey.config_key(ej.PPOConfig(lr_decay=True), {})}) != d
    assert runkey.digest({**key, "rule": runkey.lean(StageRule.online(scale=60.0, relax_gate="left"))}) != d
    assert runkey.digest({**key, "schedule": "forward"}) != d


def _changed(value):
    """Another value of a ``Method`` field's type."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, str):
        return value + "-x"
    if isinstance(value, Mapping):
        return {**value, "ent_coef": 0.123}
    if isinstance(value, ej.NetworkConfig):
        return dataclasses.replace(value, hidden=(32, 32))
    raise AssertionError(f"no other value for a {type(value).__name__}: teach _changed one")


@pytest.mark.parametrize("name", sorted(ej.METHODS))
def test_changing_any_method_field_changes_the_run_id(name):
    method = ej.METHODS[name]
    base, pinned = _ids(method=method)["run"], runkey.renamable(method, "paper")
    for f in dataclasses.fields(ej.Method):
        other = dataclasses.replace(method, **{f.name: _changed(getattr(method, f.name))})
        if f.name in runkey.DESCRIPTIVE_FIELDS:
            assert _ids(method=other)["run"] == base, f.name
            assert runkey.renamable(other, "paper") == pinned, f.name
        else:
            assert _ids(method=other)["run"] != base, f.name
            # nor does a changed method take over the record of its old definition
            assert not runkey.renamable(other, "paper"), f.name
    assert _ids(method=dataclasses.replace(method, hp={**method.hp, "l2sp_alpha": 0.02}))["run"] != base
    assert _ids(method=dataclasses.replace(method, network=ej.NetworkConfig(dropout=0.25)))["run"] != base


def _with_field(cls, name, default):
    """``cls`` with one more field, at ``default`` (same class name: as if it had been added to ``cls``)."""
    return dataclasses.make_dataclass(cls.__name__, [(name, type(default), dataclasses.field(default=default))],
                                      bases=(cls,), frozen=True)


def _copy(x, cls, **extra):
    return cls(**{f.name: getattr(x, f.name) for f in dataclasses.fields(x)}, **extra)


class Navigation1(envs.Navigation1):
    """Navigation 1 with one more static option, at a default that changes nothing."""

    static_fields = envs.Navigation1.static_fields + ("wind",)

    def __init__(self, wind: float = 0.0, **kw):
        super().__init__(**kw)
        self.wind = wind


@struct.dataclass
class _Rule(StageRule):
    patience: jax.Array = 0


def test_a_field_added_with_its_default_keeps_every_committed_id():
    """The one rule (defaults left out, for every field): a new field of the config, the network, the method, the
    stage plan, the stage rule or the env, at its default, keeps every id; set, it changes the run's."""
    config, plan, rule = _config(), _plan(), StageRule.online(scale=THRESHOLDS[1])
    Config, Net = _with_field(ej.PPOConfig, "clip_value", 0.0), _with_field(ej.NetworkConfig, "layer_norm", False)
    Method, Plan = _with_field(ej.Method, "temperature", 1.0), _with_field(type(plan), "warmup", 0)
    Rule = type("StageRule", (_Rule,), {})
    cases = {"config": dict(config=_copy(config, Config)),
             "network": dict(config=dataclasses.replace(config, network=_copy(config.network, Net))),
             "method": dict(method=_copy(ej.METHODS["ours"], Method)), "plan": dict(plan=_copy(plan, Plan)),
             "rule": dict(rule=_copy(rule, Rule)), "env": dict(env=Navigation1())}
    for what, kw in cases.items():
        assert _ids(**kw) == COMMITTED, what
    set_ = {"config": dict(config=_copy(config, Config, clip_value=0.2)),
            "network": dict(config=dataclasses.replace(config, network=_copy(config.network, Net, layer_norm=True))),
            "method": dict(method=_copy(ej.METHODS["ours"], Method, temperature=0.5)),
            "plan": dict(plan=_copy(plan, Plan, warmup=3)), "rule": dict(rule=_copy(rule, Rule, patience=2)),
            "env": dict(env=Navigation1(wind=0.1))}
    for what, kw in set_.items():
        assert _ids(**kw)["run"] != RUN_V3, what


def test_migrate_records_renames_once_and_keeps_the_old_id():
    records = [{"run_id": "a1", "v": 1}, {"run_id": "b1", "v": 2}, {"run_id": "c2", "v": 3}, {"run_id": "c1", "v": 4}]
    out, n = runkey.migrate_records(records, {"a1": "a2", "c1": "c2"})
    assert n == 1
    assert out == [{"run_id": "a2", "v": 1, "renamed_from": "a1"}, {"run_id": "b1", "v": 2}, {"run_id": "c2", "v": 3}]
