"""Source selection over rounds of candidates, saturation warnings, and the snapshot reproduce check."""

import jax
import numpy as np
import pytest

from eieo_jax.networks import NetworkConfig, make_network
from experiments.pipeline import sources
from experiments.report import check


def _cand(seed, cls, ret, collided=False):
    return {"seed": seed, "best_return": ret, "check": {"class": cls, "collided": collided}}


def test_pick_sources_takes_the_best_passing_candidates():
    cands = [_cand(0, "right", 50.0), _cand(1, "left", 70.0), _cand(2, "right", 55.0),
             _cand(3, "right", 60.0, collided=True), _cand(4, "right", 40.0)]
    got = sources.pick_sources(cands, "right", 2, require_class=True)
    assert [c["seed"] for c in got] == [2, 0] and all(c["class_ok"] for c in got)
    assert [c["seed"] for c in sources.pick_sources(cands, "right", 9, True)] == [2, 0, 4]  # fewer pass than asked
    with pytest.raises(RuntimeError, match="--source-rounds"):
        sources.pick_sources(cands, "through", 1, require_class=True)
    quick = sources.pick_sources(cands, "through", 2, require_class=False)
    assert [c["seed"] for c in quick] == [1, 3] and not any(c["class_ok"] for c in quick)


def test_a_source_bar_keeps_only_candidates_whose_best_evaluation_reached_it():
    cands = [_cand(0, "right", 1250.0), _cand(1, "right", 1190.0), _cand(2, "left", 1400.0)]
    assert [c["seed"] for c in sources.pick_sources(cands, "right", 2, True, bar=1200.0)] == [0]
    assert [sources.passes(c, "right", 1200.0) for c in cands] == [True, False, False]
    with pytest.raises(RuntimeError, match="best evaluation >= 1300"):
        sources.pick_sources(cands, "right", 1, True, bar=1300.0)
    assert [c["seed"] for c in sources.pick_sources(cands, "right", 2, True)] == [0, 1]  # no bar: the class only


def test_steerable_pick_prefers_the_least_saturated_passing_candidates():
    cands = [_cand(0, "right", 60.0), _cand(1, "right", 55.0), _cand(2, "right", 50.0), _cand(3, "left", 70.0)]
    for c, pinned in zip(cands, ([0.98], [0.14], [0.14], [0.0])):
        c["check"]["pinned"] = pinned
    got = sources.pick_sources(cands, "right", 2, require_class=True, by="steerable")
    assert [c["seed"] for c in got] == [1, 2]  # seed 0 has the best return but sits at its bound on 98 % of steps
    assert [c["seed"] for c in sources.pick_sources(cands, "right", 2, True)] == [0, 1]  # the default: by return
    assert sources.pinned_share(_cand(5, "right", 1.0)) == 0.0  # no pinned field (a discrete policy)
    with pytest.raises(ValueError, match="steerable"):
        sources.pick_sources(cands, "right", 1, True, by="pinned")


def test_sources_save_and_load_as_a_set(tmp_path):
    net = make_network(NetworkConfig(), 1)
    found = [sources.Source(net.init(jax.random.key(j), 7), {"index": j, "check": {}}) for j in range(2)]
    sources.save_sources(tmp_path / "d", found)
    back = sources.load_sources(tmp_path / "d", net.init(jax.random.key(9), 7))
    assert [s.meta["index"] for s in back] == [0, 1]
    np.testing.assert_array_equal(back[1].params["pi_head"]["kernel"], found[1].params["pi_head"]["kernel"])
    (tmp_path / "d" / "s1" / "meta.json").unlink()  # a damaged set is not taken
    assert sources.load_sources(tmp_path / "d", found[0].params) is None
    assert sources.load_sources(tmp_path / "none", found[0].params) is None


def test_saturation_warning_names_the_pinned_dimension():
    check_ = {"pinned": [0.1, 0.89], "stuck": [0.0, 0.8], "excess_sigma": [-1.0, 4.3]}
    warning = sources.saturation_warning(check_)
    assert warning and "dim 1: 89% of steps, +4.3 σ on average, 80% more than 2 σ past" in warning
    assert "dim 0" not in warning
    assert sources.saturation_warning({"pinned": [0.5], "excess_sigma": [0.0]}) is None  # not more than half
    assert sources.saturation_warning({"class": "left"}) is None  # a discrete policy has no such report


def test_check_compares_cells_within_tolerance():
    old = {"ours": {"7": {"n": 10, "successes": 8, "mean_k": 60.0, "std_k": 20.0, "text": "a"},
                    "1": {"n": 10, "successes": 9, "mean_k": 30.0, "std_k": 5.0, "text": "b"}}}
    new = {"ours": {"7": {"n": 10, "successes": 7, "mean_k": 66.0, "std_k": 25.0, "text": "c"},
                    "1": {"n": 10, "successes": 4, "mean_k": 90.0, "std_k": 10.0, "text": "d"}}}
    rows = {r["column"]: r for r in check.compare_cells(old, new, None, 0.01)}
    assert rows["7"]["ok"] and rows["7"]["successes_tolerance"] == 2
    assert not rows["1"]["ok"] and "successes differ by 5 > 2" in rows["1"]["why"] and "Welch" in rows["1"]["why"]
    missing = check.compare_cells(old, {}, None, 0.01)
    assert not any(r["ok"] for r in missing) and missing[0]["why"] == "not in the rerun"


def test_check_reruns_the_snapshot_command_elsewhere(tmp_path):
    argv = check.rerun_argv(".venv/bin/python -m experiments.sweep nav1 --seeds 10 --out results/t1", tmp_path)
    assert argv == ["nav1", "--seeds", "10", "--out", str(tmp_path)]
    # a child process (the report imports no entry point), without the XLA cache as a sweep called from code
    assert check.rerun_command(argv)[1:] == ["-m", "experiments.sweep", *argv, "--no-xla-cache"]
    assert check.rerun_command(argv + ["--xla-cache=x"])[-1] == "--xla-cache=x"
    with pytest.raises(SystemExit, match="not a sweep"):
        check.rerun_argv("python experiments/tables/landscape.py", tmp_path)
    with pytest.raises(SystemExit, match="no snapshot 'nonexistent'"):
        check.load_snapshot("nonexistent")


def test_a_diverged_candidate_is_never_a_source():
    cands = [dict(_cand(0, "right", 90.0), diverged=True), _cand(1, "right", 50.0)]
    assert [c["seed"] for c in sources.pick_sources(cands, "right", 2, require_class=True)] == [1]
    with pytest.raises(RuntimeError, match="diverged"):
        sources.pick_sources(cands[:1], "right", 1, require_class=True)
    assert [c["seed"] for c in sources.pick_sources(cands, "left", 1, require_class=False)] == [1]


def test_null_policies_fail_fetchs_rule_and_a_rule_that_passes_them_is_flagged():
    from experiments.report import scoring
    from experiments.tables.table4 import TABLE

    env = TABLE.make_env()
    task = TABLE.target_task(env, ("L", "R"))
    code = TABLE.class_codes(("L", "R"))[0]
    rows = sources.sanity_check(env, task, 10.0, code, 1, jax.random.key(0), TABLE.class_name)
    assert set(rows) == {"zero", "uniform"} and not any(r["success"] for r in rows.values())
    assert rows["zero"]["class"] == "none"  # the zero action never reaches the wall's x
    lax = sources.sanity_check(env, task, -1e9, None, 1, jax.random.key(0))  # any return, any class
    assert all(r["success"] for r in lax.values())
    md = scoring.sanity_markdown({"L-R": lax}, episodes=1)
    assert "WARNING" in md and "L-R zero" in md
    assert "WARNING" not in scoring.sanity_markdown({"L-R": rows})


def test_null_policies_of_a_discrete_space_are_integer_actions():
    import jax.numpy as jnp

    from envs.spaces import Box, Discrete

    obs = jnp.zeros(3)
    for space in (Discrete(4), Box(-1.0, 1.0, 2)):
        policies = sources._null_policies(space)
        zero, sample = policies["zero"](obs, jax.random.key(0)), policies["uniform"](obs, jax.random.key(1))
        assert zero.shape == sample.shape == space.shape and not np.any(np.asarray(zero))
        assert bool(space.contains(sample))
    assert sources._null_policies(Discrete(4))["zero"](obs, None).dtype == jnp.int32


def test_the_sweep_passes_and_picks_by_the_librarys_rule_and_order():
    """The sweep's source check is :class:`eieo_jax.sources.SourceRule` and :func:`eieo_jax.sources.select` on its
    candidates' rows, not a twin: the same candidates, the same order."""
    from eieo_jax.sources import select

    cands = [_cand(0, "right", 50.0), _cand(1, "right", 90.0, collided=True), _cand(2, "left", 95.0),
             _cand(3, "right", 70.0), dict(_cand(4, "right", 99.0), diverged=True), _cand(5, "right", 1250.0)]
    for bar in (None, 60.0):
        rows = [sources.candidate_row(i, c, "right") for i, c in enumerate(cands)]
        want = select(rows, sources.source_rule(bar), 3, "return")
        assert [c["seed"] for c in sources.pick_sources(cands, "right", 3, True, bar=bar)] == want
    assert want == [5, 3]


def test_scoring_episodes_decide_by_majority_over_the_check_episode():
    """With ``--source-episodes N`` a candidate passes when more than half of its N episodes are on the source side
    without colliding, whatever its one check episode says."""
    few = dict(_cand(0, "right", 50.0), score={"episodes": 8, "class_fraction": 0.5, "clean_fraction": 0.5})
    most = dict(_cand(1, "left", 40.0), score={"episodes": 8, "class_fraction": 0.75, "clean_fraction": 0.625})
    assert not sources.passes(few, "right") and sources.passes(most, "right")
    assert [c["seed"] for c in sources.pick_sources([few, most], "right", 2, True)] == [1]
    with pytest.raises(RuntimeError, match="clean fraction"):
        sources.pick_sources([few], "right", 1, True)


def test_scoring_episodes_enter_the_source_key_only_when_set():
    import envs
    from eieo_jax.ppo import PPOConfig
    from experiments.pipeline import runkey

    args = (envs.make("nav1"), PPOConfig(), "L", "left", 4, 1, 3, {}, "return")
    assert runkey.source_key(*args) == runkey.source_key(*args, None, 1)
    assert runkey.source_key(*args, None, 8)["episodes"] == 8
    assert runkey.digest(runkey.source_key(*args, None, 8)) != runkey.digest(runkey.source_key(*args))
