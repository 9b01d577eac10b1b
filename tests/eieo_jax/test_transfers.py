"""``eieo_jax.transfer``: the one-call comparison (records, outputs per method, summary, table), the sweep's stage
rule (caps, relaxed threshold), chunked training with progress lines equal to one ``train`` call, saved results
that load back and that ``python -m experiments.verdicts`` reads, and clear errors. A tiny budget: what is checked
is the plumbing, the notebook ``own_env.ipynb`` checks learning."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import eieo_jax as ej
import envs
from eieo_jax import transfers
from eieo_jax.transfers import markdown, online_table, stage_cap_steps, stage_table, summarise
from envs import regions
from tests.envs.walk_env import Walk, WalkParams

CONFIG = ej.PPOConfig(total_steps=1024, n_envs=2, n_steps=64, with_bss=False)
ARGS = dict(threshold=8.0, target_class=envs.RIGHT, source_class=envs.LEFT, methods=("ours", "finetune", "random"),
            seeds=2, config=CONFIG, scales=(0.5, 1.0))


@pytest.fixture(scope="module")
def walk():
    env = envs.from_gymnax(Walk(), feature=lambda s: s.pos, region=regions.ball([0.0, 2.0], 0.8), penalty=3.0,
                           classes=regions.SideAtCrossing(along=1, at=2.0, side=0))
    return env, env.make_params(inner=WalkParams(side=1.0))


@pytest.fixture(scope="module")
def source(walk):
    return ej.make_train(walk[0], CONFIG).network.init(jax.random.key(0), walk[0].obs_size)


@pytest.fixture(scope="module")
def result(walk, source):
    lines = []
    res = ej.transfer(walk[0], source, walk[1], **ARGS, progress=lines.append)
    return res, lines


def test_transfer_runs_every_method_and_seed_and_tabulates_them(result):
    res, _ = result
    assert [(r["method"], r["seed"]) for r in res.records] == [(m, s) for m in ("ours", "finetune", "random")
                                                               for s in (0, 1)]
    assert set(res.outputs) == {"ours", "finetune", "random"}
    assert res.outputs["ours"].final.solved_at.shape == (2,)
    assert int(np.max(res.outputs["ours"].history.stage)) <= 2  # relaxed, half size, full size
    for m, s in res.summary.items():
        assert s["runs"] == 2 and 0 <= s["successes"] <= 2 and s["mean"] <= CONFIG.total_steps
    assert res.table.count("\n") == 2 + 3 and "| ours |" in res.table
    assert [r["source_index"] for r in res.records] == [0, 0, 0, 0, None, None]
    assert len(res.records[0]["history"]["steps"]) == CONFIG.n_evals + 1


def test_chunks_print_progress_and_equal_one_train_call(walk, source, result):
    res, lines = result
    assert lines[0].startswith("[transfer] 3 method(s) × 2 seed(s), budget 1024 env steps")
    assert "stage cap 256 env steps; plateau 20 evaluations = 2560 env steps" in lines[0]
    assert "[ours] update 1/8  runs 2  solved" in lines[1] and "[finetune+random] update 8/8  runs 4" in lines[-1]
    plan = transfers._plan(walk[0], source, walk[1], **ARGS, curriculum="barrier", alphas=(0.1, 1.0), rows=6, key=0,
                           stage_cap=0.25, rule=None, hp=None, class_quorum=ej.MAJORITY)
    trainer, group, keys, runs = next(transfers._batches(walk[0], plan, CONFIG, walk[1], 8.0, envs.RIGHT, None,
                                                         ej.MAJORITY))
    assert group == ["ours"]
    whole = jax.jit(jax.vmap(trainer.train))(keys, runs)
    data = lambda x: jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x  # noqa: E731
    chunked = res.outputs["ours"]
    for x, y in zip(jax.tree.leaves(jax.tree.map(data, whole)), jax.tree.leaves(jax.tree.map(data, chunked))):
        np.testing.assert_array_equal(x, y)


def test_the_sweeps_stage_rule_caps_stages_and_gates_the_relaxed_one(walk, result):
    res, _ = result
    np.testing.assert_array_equal(res.outputs["ours"].final.curriculum.caps[0], [256, 256, 256])
    assert res.settings["stage_caps"] == [256, 256, 256] and res.settings["stage_thresholds"] == [8.0] * 3
    assert stage_cap_steps(0.25, 100_000) == 24_960 and stage_cap_steps(0.0, 100_000) == 0
    assert stage_cap_steps(0.0001, 100_000) == 128
    table = stage_table("barrier", walk[1], 5.0)
    np.testing.assert_array_equal(online_table(table, 0, int(ej.StageRule.online().relax_gate)).thresholds,
                                  [5.0] * 3)
    ungated = online_table(table, 384, int(ej.StageRule.online(relax_gate="none").relax_gate))
    np.testing.assert_array_equal(ungated.thresholds, [np.inf, 5.0, 5.0])
    np.testing.assert_array_equal(ungated.caps, [384] * 3)


def test_hyperparameters_quorum_rule_and_sources_reach_the_runs(walk, source):
    env, target = walk
    other = jax.tree.map(lambda x: x + 1.0, source)
    two = ej.SourceResult(params=jax.tree.map(lambda *x: jnp.stack(x), source, other), kept=[3, 1], candidates=[],
                          rule=ej.SourceRule(), settings={"source_class": [envs.LEFT]})
    rule = ej.StageRule.online(plateau_window=5)
    plan = transfers._plan(env, two, target, 8.0, ("ours", "finetune"), "barrier", 3, CONFIG, envs.RIGHT, None,
                           (0.5, 1.0), (0.1, 1.0), 6, 0, 0.0, rule, {"learning_rate": 3e-4}, 0.9)
    assert plan.settings["source_class"] == [envs.LEFT] and plan.settings["stage_caps"] == [0, 0, 0]
    batches = list(transfers._batches(env, plan, CONFIG, target, 8.0, envs.RIGHT, {"learning_rate": 3e-4}, 0.9))
    for _, group, _, runs in batches:
        np.testing.assert_allclose(runs.hp.learning_rate, 3e-4)
        np.testing.assert_allclose(runs.class_quorum, 0.9)
        np.testing.assert_array_equal(runs.rule.plateau_window, 5)
    runs = batches[1][3]  # finetune: seeds 0, 1, 2 from sources 0, 1, 0
    leaf = lambda p: jax.tree.leaves(p)[0]  # noqa: E731
    for seed, src in enumerate((source, other, source)):
        np.testing.assert_array_equal(leaf(runs.init_params)[seed], leaf(src))


def test_a_saved_result_loads_back_and_feeds_the_verdicts(result, source, tmp_path):
    res, _ = result
    out = res.save(tmp_path / "t")
    assert {p.name for p in out.iterdir()} == {"records.jsonl", "runs.jsonl.gz", "table.md", "result.json",
                                               "learning_curves.png", "params"}
    for back in (ej.TransferResult.load(out), ej.TransferResult.load(out, like=source)):
        assert back.records == res.records and back.table == res.table and back.budget == res.budget
        assert back.settings == res.settings and back.summary.keys() == res.summary.keys()
        for a, b in zip(jax.tree.leaves(res.params), jax.tree.leaves(back.params)):
            np.testing.assert_array_equal(a, b)
    from experiments import verdicts
    from experiments.report import runs as runs_file

    runs = runs_file.read_runs(out / "runs.jsonl.gz")
    assert transfers.COMPACT_KEYS == runs_file.KEYS and all(tuple(r) == runs_file.KEYS for r in runs)
    assert sorted(r["event"] for r in runs) == sorted(r["success"] for r in res.records)
    summary = verdicts.main([str(out / "runs.jsonl.gz"), "--no-paper", "--no-power"])
    assert (out / "survival.png").exists() and summary["verdict_lines"]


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
    call = lambda **kw: ej.transfer(env, None, target, **{"threshold": 1.0, "config": CONFIG, **kw})  # noqa: E731
    with pytest.raises(ValueError, match="seeds"):
        call(seeds=0)
    with pytest.raises(ValueError, match="unknown method"):
        call(methods=("magic",))
    with pytest.raises(ValueError, match="stage_cap \\(a fraction of the budget; 0 = no cap\\) must be"):
        call(stage_cap=2.0)
    with pytest.raises(ValueError, match="class_quorum must be"):
        call(class_quorum=0.0)
    with pytest.raises(TypeError, match="rule must be an eieo_jax.StageRule"):
        call(rule="online")
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        call(hp={"lr": 1e-3})
    with pytest.raises(TypeError, match="progress \\(True, False or a callable\\)"):
        call(progress="yes")
    with pytest.raises(ValueError, match="no source candidate passed"):
        ej.transfer(env, ej.SourceResult(params=None, kept=[], candidates=[], rule=ej.SourceRule(), settings={}),
                    target, threshold=1.0, config=CONFIG)
