"""``eieo_jax.train_source``: candidates trained vmapped, scored over many episodes, kept by a stated rule, saved
and loaded with their settings; the rule and the pick order on their own. A tiny budget: what is checked is the
plumbing (the notebook ``own_env.ipynb`` checks that sources learn)."""

import jax
import numpy as np
import pytest

import eieo_jax as ej
import envs
from eieo_jax.sources import candidate_table, select
from envs import regions
from tests.envs.walk_env import Walk, WalkParams

# the transfer tests' config and run count (4): the same compiled programs
CONFIG = ej.PPOConfig(total_steps=1024, n_envs=2, n_steps=64, with_bss=False)


@pytest.fixture(scope="module")
def walk():
    env = envs.from_gymnax(Walk(), feature=lambda s: s.pos, region=regions.ball([0.0, 2.0], 0.8), penalty=3.0,
                           classes=regions.SideAtCrossing(along=1, at=2.0, side=0))
    return env, env.make_params(inner=WalkParams(side=-1.0))


@pytest.fixture(scope="module")
def trained(walk):
    env, task = walk
    lines = []
    res = ej.train_source(env, task, "left", config=CONFIG, candidates=4, keep=2, episodes=8,
                          rule=ej.SourceRule(quorum=0.25, allow_collisions=True), progress=lines.append)
    return res, lines


def test_candidates_are_scored_kept_by_the_rule_and_reported(trained):
    res, lines = trained
    assert [r["index"] for r in res.candidates] == [0, 1, 2, 3]
    for r in res.candidates:
        assert r["passed"] == res.rule.passes(r) and len(r["pinned"]) == 2 and 0 <= r["class_fraction"] <= 1
    passing = sorted((r for r in res.candidates if r["passed"]), key=lambda r: -r["return"])
    assert res.kept == [r["index"] for r in passing[:2]]
    assert res.outputs.final.best_return.shape == (4,)
    if res.kept:
        assert jax.tree.leaves(res.params)[0].shape[0] == len(res.kept)
        np.testing.assert_array_equal(jax.tree.leaves(res.best)[0],
                                      jax.tree.leaves(res.outputs.final.best_params)[0][res.kept[0]])
    assert res.table.count("\n") == 2 + 4
    assert any("[source] update 8/8" in line for line in lines) and "candidates pass" in lines[-1]
    assert res.config == CONFIG and res.settings["source_class"] == [envs.LEFT]


def test_save_and_load_round_trip(trained, walk, tmp_path):
    res, _ = trained
    if not res.kept:  # a tiny budget may leave none: keep candidate 0 to test the files
        res = ej.SourceResult(params=jax.tree.map(lambda x: x[:1], res.outputs.final.best_params), kept=[0],
                              candidates=res.candidates, rule=res.rule, settings=res.settings)
    res.save(tmp_path / "src")
    like = ej.make_train(walk[0], CONFIG).network.init(jax.random.key(0), walk[0].obs_size)
    for back in (ej.SourceResult.load(tmp_path / "src", like), ej.SourceResult.load(tmp_path / "src")):
        assert back.kept == res.kept and back.candidates == res.candidates and back.rule == res.rule
        assert back.config == CONFIG
        for a, b in zip(jax.tree.leaves(res.params), jax.tree.leaves(back.params)):
            np.testing.assert_array_equal(a, b)
    with pytest.raises(FileNotFoundError, match="holds no saved source"):
        ej.SourceResult.load(tmp_path / "nothing")


def test_none_passing_is_a_result_that_says_why(trained):
    res, _ = trained
    rule = ej.SourceRule(min_return=1e9)
    none = ej.SourceResult(params=None, kept=select(res.candidates, rule, 2), candidates=res.candidates, rule=rule,
                           settings=res.settings)
    assert not none.ok
    with pytest.raises(ValueError, match="no source candidate passed .*\n\\| candidate \\|"):
        none.best


def _row(i, ret, frac, clean, pinned=None, diverged=False):
    return {"index": i, "diverged": diverged, "return": ret, "return_std": 0.0, "class_fraction": frac,
            "clean_fraction": clean, "collided": frac - clean, "pinned": pinned}


def test_the_rule_and_the_pick_order():
    rows = [_row(0, 5.0, 1.0, 1.0, [0.9, 0.0]), _row(1, 9.0, 0.9, 0.2, [0.5, 0.0]), _row(2, 7.0, 0.8, 0.8, [0.2, 0.1]),
            _row(3, 20.0, 1.0, 1.0, diverged=True), _row(4, 8.0, 0.4, 0.4, [0.0, 0.0])]
    assert select(rows, ej.SourceRule(), 3) == [2, 0]  # clean majorities, best return first; diverged never
    assert select(rows, ej.SourceRule(allow_collisions=True), 3) == [1, 2, 0]
    assert select(rows, ej.SourceRule(allow_collisions=True), 3, pick="steerable") == [2, 1, 0]
    assert select(rows, ej.SourceRule(min_return=6.0), 3) == [2]
    assert "| 3 | diverged |" in candidate_table([{**r, "passed": False} for r in rows], [2, 0])
    with pytest.raises(ValueError, match="SourceRule.quorum must be"):
        ej.SourceRule(quorum=0.0)
    with pytest.raises(ValueError, match="pick must be one of"):
        select(rows, ej.SourceRule(), 1, pick="magic")


def test_bad_arguments_are_refused_before_any_work(walk):
    env, task = walk
    call = lambda **kw: ej.train_source(env, task, kw.pop("source_class", "left"), config=CONFIG, **kw)  # noqa: E731
    with pytest.raises(ValueError, match="candidates must be an integer >= 1"):
        call(candidates=0)
    with pytest.raises(ValueError, match="keep must be an integer >= 1"):
        call(keep=0)
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        call(hp={"lr": 1e-3})
    with pytest.raises(ValueError, match="source_class must be a class code"):
        call(source_class="up")
    with pytest.raises(TypeError, match="rule must be an eieo_jax.SourceRule"):
        call(rule={"quorum": 0.5})
    with pytest.raises(TypeError, match="progress \\(True, False or a callable\\) must be True or False"):
        call(progress="yes")


def test_the_sweeps_scoring_episodes_agree_with_the_librarys_scores(walk, trained):
    """``sweep --source-episodes N`` scores a candidate by the library's rollout: the same return and fractions as
    :func:`eieo_jax.sources.score_candidates` over the same episodes."""
    from experiments.pipeline import sources as sweep_sources

    env, task = walk
    res, _ = trained
    trainer = ej.make_train(env, res.config)
    params = jax.tree.map(lambda x: x[0], res.params)
    got = sweep_sources.score_episodes(trainer, params, task, None, "left", 8)
    scores, _ = ej.sources.score_candidates(trainer, jax.tree.map(lambda x: x[None], params), task, "left",
                                            jax.random.key(1), 8)
    assert got["episodes"] == 8
    assert got["return"] == pytest.approx(float(scores.ret[0]), abs=1e-3)
    assert got["class_fraction"] == pytest.approx(float(scores.class_fraction[0]), abs=1e-3)
    assert got["clean_fraction"] == pytest.approx(float(scores.clean_fraction[0]), abs=1e-3)
