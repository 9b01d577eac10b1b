"""``eieo_jax.transfer``: the one-call comparison (records, outputs per method, summary, table), its stage tables,
and clear errors. A tiny budget: what is checked is the plumbing, the notebook ``own_env.ipynb`` checks learning."""

import jax
import numpy as np
import pytest

import eieo_jax as ej
import envs
from eieo_jax.transfers import markdown, stage_table, summarise
from envs import regions
from tests.envs.walk_env import Walk, WalkParams

CONFIG = ej.PPOConfig(total_steps=1024, n_envs=2, n_steps=64, with_bss=False)


@pytest.fixture(scope="module")
def walk():
    env = envs.from_gymnax(Walk(), feature=lambda s: s.pos, region=regions.ball([0.0, 2.0], 0.8), penalty=3.0,
                           classes=regions.SideAtCrossing(along=1, at=2.0, side=0))
    return env, env.make_params(inner=WalkParams(side=1.0))


def test_transfer_runs_every_method_and_seed_and_tabulates_them(walk):
    env, target = walk
    source = ej.make_train(env, CONFIG).network.init(jax.random.key(0), env.obs_size)
    res = ej.transfer(env, source, target, threshold=8.0, target_class=envs.RIGHT, source_class=envs.LEFT,
                      methods=("ours", "finetune", "random"), seeds=2, config=CONFIG, scales=(0.5, 1.0))
    assert [(r["method"], r["seed"]) for r in res.records] == [(m, s) for m in ("ours", "finetune", "random")
                                                               for s in (0, 1)]
    assert set(res.outputs) == {"ours", "finetune", "random"}
    assert res.outputs["ours"].final.solved_at.shape == (2,)
    assert int(np.max(res.outputs["ours"].history.stage)) <= 2  # relaxed, half size, full size
    for m, s in res.summary.items():
        assert s["runs"] == 2 and 0 <= s["successes"] <= 2 and s["mean"] <= CONFIG.total_steps
    assert res.table.count("\n") == 2 + 3 and "| ours |" in res.table


def test_stage_tables_by_kind(walk):
    env, target = walk
    assert stage_table("barrier", target, 5.0, scales=(0.25, 0.5, 1.0)).thresholds.shape == (4,)
    reward = stage_table("reward", target, 5.0, alphas=(0.01, 0.1, 1.0))
    np.testing.assert_allclose(reward.stages.barrier_alpha[1:], [0.01, 0.1, 1.0], rtol=1e-6)
    assert not np.any(reward.stages.barrier_mask[0])  # the relaxed stage
    assert stage_table("auto-reward", target, 5.0).thresholds.shape == (2,)
    with pytest.raises(ValueError, match="unknown curriculum"):
        stage_table("magic", target, 5.0)


def test_summary_counts_failures_at_the_budget_and_tests_against_ours():
    recs = ([{"method": "ours", "success": True, "solved_at": s} for s in (100, 120, 140)]
            + [{"method": "finetune", "success": False, "solved_at": -1} for _ in range(3)])
    s = summarise(recs, budget=1000)
    assert s["ours"]["successes"] == 3 and s["finetune"]["mean"] == 1000.0
    assert np.isnan(s["ours"]["p_vs_ours"]) and s["finetune"]["p_vs_ours"] < 0.01
    assert "| finetune | 0/3 | 1.0 ± 0.0 |" in markdown(s, 1000)


def test_bad_arguments_are_clear_errors(walk):
    env, target = walk
    with pytest.raises(ValueError, match="seeds"):
        ej.transfer(env, None, target, threshold=1.0, seeds=0, config=CONFIG)
    with pytest.raises(ValueError, match="unknown method"):
        ej.transfer(env, None, target, threshold=1.0, methods=("magic",), config=CONFIG)
