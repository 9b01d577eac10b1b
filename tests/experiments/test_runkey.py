"""Run identity: schema-2 keys are data and their digests are stable; the schema-1 names the migration rebuilds
are exactly those the code made before (literal ids of a `make sweep` record made at fad2ef2)."""

import math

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


def _config():
    return ej.PPOConfig(total_steps=256_000, n_stages=3, with_bss=False)


def test_schema_1_names_are_rebuilt_exactly():
    env = envs.Navigation1()
    assert runkey_v1.env_repr(env) == "Navigation1(max_steps=150, action_high=0.04, cells_per_side=1, persist_pid=False)"
    assert runkey_v1.config_repr(_config()) == CONFIG_V1
    assert "lr_decay=True" in runkey_v1.config_repr(ej.PPOConfig(lr_decay=True))  # left out only at the old value
    lander = envs.make("lunar")
    assert "iterations=2" in runkey_v1.env_repr(lander)
    assert "iterations" not in runkey_v1.env_repr(envs.make("lunar", iterations=4, ls_iterations=8, eulerdamp=True))
    plan = TABLE.plan(1.0, "paper", 256_000)
    rule = StageRule.online(scale=THRESHOLDS[1])
    setting = runkey_v1.run_setting(env, _config(), V1_SOURCE, THRESHOLDS, "return+class", plan, "online",
                                    [64000, 64000], rule, {})
    assert setting == V1_SETTING


def test_schema_2_keys_are_data_with_stable_digests():
    env, config = envs.Navigation1(), _config()
    key = runkey.run_key(env, config, "x/s0", THRESHOLDS + [math.inf], "return+class", TABLE.plan(1.0, "paper", 256_000),
                         "online", [64000, 64000], StageRule.online(scale=60.0), {})
    assert key["schema"] == runkey.SCHEMA and key["env"]["options"]["max_steps"] == 150
    assert key["config"]["network"]["hidden"] == [64, 64] and key["config"]["lr_decay"] is False
    assert key["stage_thresholds"][-1] == math.inf and runkey.canonical(key)["stage_thresholds"][-1] == "inf"
    assert key["rule"].relax_gate is not None and runkey.canonical(key["rule"])["relax_gate"] == 1
    d = runkey.digest(key)
    assert len(d) == 16 and d == runkey.digest(dict(reversed(list(key.items()))))  # order of keys does not matter
    # any input changes it: an env option, a config field, the rule
    assert runkey.digest({**key, "env": runkey.env_key(envs.Navigation1(persist_pid=True))}) != d
    assert runkey.digest({**key, "config": runkey.config_key(ej.PPOConfig(lr_decay=True))}) != d
    # a field added later enters the key only when set: every id named before it stays
    assert "eval_group" not in runkey.config_key(ej.PPOConfig())
    assert runkey.config_key(ej.PPOConfig(eval_group=16))["eval_group"] == 16
    assert runkey.digest({**key, "rule": StageRule.online(scale=60.0, relax_gate="left")}) != d


def test_migrate_records_renames_once_and_keeps_the_old_id():
    records = [{"run_id": "a1", "v": 1}, {"run_id": "b1", "v": 2}, {"run_id": "c2", "v": 3}, {"run_id": "c1", "v": 4}]
    out, n = runkey.migrate_records(records, {"a1": "a2", "c1": "c2"})
    assert n == 1
    assert out == [{"run_id": "a2", "v": 1, "run_id_v1": "a1"}, {"run_id": "b1", "v": 2}, {"run_id": "c2", "v": 3}]
