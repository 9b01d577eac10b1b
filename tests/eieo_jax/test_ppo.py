"""The PPO engine: one compiled program for a mixed batch of methods, counting, curriculum, failure, variants."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import eieo_jax as ej
from eieo_jax import losses, networks
import envs
from eieo_jax.curriculum import Curriculum, StageRule

ENV = envs.Navigation1()
SMOKE = ej.PPOConfig(n_steps=32, n_minibatches=2, n_epochs=2, total_steps=128, n_stages=2)
MIXED = ["finetune", "l2sp", "bss", "entropy", "random", "ours"]


def _target(size=3.0, homotopy="left"):
    return ENV.make_params(barrier_size=size, homotopy=homotopy)


def _curriculum(size, first_threshold):
    """Relaxed stage (mask off) then the full barrier."""
    relaxed, full = _target(size).replace(barrier_mask=jnp.zeros(1, bool)), _target(size)
    return Curriculum(stages=jax.tree.map(lambda a, b: jnp.stack([a, b]), relaxed, full),
                      thresholds=jnp.asarray([first_threshold, math.inf], jnp.float32),
                      caps=jnp.zeros(2, jnp.int32), n_stages=jnp.asarray(2, jnp.int32))


def _mixed_runs(trainer, seed, size, **overrides):
    keys = jax.random.split(jax.random.key(seed), len(MIXED) + 1)
    source = trainer.network.init(keys[-1], ENV.obs_size)
    runs = []
    for method, key in zip(MIXED, keys):
        curriculum = _curriculum(size, -math.inf) if method == "ours" else None
        # thresholds end stages here (the default online rule only gates the relaxed stage's plateau by them)
        runs.append(ej.make_run(trainer, key, method, _target(size), target_threshold=-1e9,
                                source_params=source, curriculum=curriculum, rule=StageRule.make(),
                                **overrides.get(method, {})))
    return keys[: len(MIXED)], ej.stack_runs(runs), source


@pytest.fixture(scope="module")
def mixed():
    trainer = ej.make_train(ENV, SMOKE)
    traces = []

    def batched(keys, runs):
        traces.append(1)  # once per trace, i.e. per compilation
        return jax.vmap(trainer.train)(keys, runs)

    return trainer, jax.jit(batched), traces


def test_mixed_methods_compile_once(mixed):
    trainer, train, traces = mixed
    out1 = train(*_mixed_runs(trainer, 0, 3.0)[:2])
    out2 = train(*_mixed_runs(trainer, 1, 7.0, random=dict(learning_rate=3e-4))[:2])
    assert len(traces) == 1
    for out in (out1, out2):
        assert out.history.target.ret.shape == (len(MIXED), SMOKE.n_updates + 1)
        assert bool(jnp.all(jnp.isfinite(out.history.target.ret)))
        assert not bool(jnp.any(out.final.failed))


def test_steps_count_training_only(mixed):
    trainer, train, _ = mixed
    out = train(*_mixed_runs(trainer, 0, 3.0)[:2])
    expected = np.arange(SMOKE.n_updates + 1) * SMOKE.batch_size  # eval steps are not counted
    np.testing.assert_array_equal(out.history.steps, np.broadcast_to(expected, out.history.steps.shape))
    # solved_at is the steps of the first evaluation at or above the threshold (here -1e9: the initial one)
    np.testing.assert_array_equal(out.final.solved_at, 0)


def test_curriculum_advances_only_the_curriculum_run(mixed):
    trainer, train, _ = mixed
    out = train(*_mixed_runs(trainer, 0, 3.0)[:2])
    ours = MIXED.index("ours")
    stages = np.asarray(out.history.stage)
    # entry 0 is the initial eval; update 1 trains on stage 0 and its eval passes -inf -> stage 1 afterwards
    np.testing.assert_array_equal(stages[ours], [0, 0, 1, 1, 1])
    assert bool(out.history.advanced[ours, 1]) and int(out.history.advanced[ours].sum()) == 1
    others = np.delete(stages, ours, axis=0)
    assert not others.any()
    # stage 0 is the relaxed task: its eval return differs from the target's when the barrier is hit
    assert out.history.stage_return.shape == out.history.target.ret.shape


def test_methods_differ_only_by_coefficients(mixed):
    trainer, train, _ = mixed
    out = train(*_mixed_runs(trainer, 0, 3.0)[:2])
    terms = out.history.losses
    i = {m: MIXED.index(m) for m in MIXED}
    assert float(terms.l2sp[i["l2sp"], 1]) > 0 and float(terms.l2sp[i["finetune"], 1]) == 0
    assert float(terms.bss[i["bss"], 1]) > 0 and float(terms.bss[i["l2sp"], 1]) == 0
    # fine-tune and L2-SP start from the same source: identical initial evaluation
    assert float(out.history.target.ret[i["finetune"], 0]) == float(out.history.target.ret[i["l2sp"], 0])


def test_non_finite_run_is_marked_failed_and_others_go_on(mixed):
    trainer, train, _ = mixed
    keys, runs, source = _mixed_runs(trainer, 0, 3.0)
    # make_run refuses NaN hyperparameters; set them on the built runs to reach the learner's failure path
    b, e = MIXED.index("bss"), MIXED.index("entropy")
    runs = runs.replace(hp=runs.hp.replace(bss_eta=runs.hp.bss_eta.at[b].set(math.nan),
                                           learning_rate=runs.hp.learning_rate.at[e].set(math.nan)))
    out = train(keys, runs)
    failed = dict(zip(MIXED, np.asarray(out.final.failed)))
    assert failed["bss"] and failed["entropy"]
    assert not any(v for k, v in failed.items() if k not in ("bss", "entropy"))
    # the failed runs kept finite parameters: the bad steps were not applied
    e = MIXED.index("entropy")
    params = jax.tree.map(lambda x: x[e], out.final.params)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(params))
    np.testing.assert_array_equal(out.history.failed[e], [False, True, True, True, True])


def test_same_key_same_result(mixed):
    trainer, train, _ = mixed
    a = train(*_mixed_runs(trainer, 5, 5.0)[:2])
    b = train(*_mixed_runs(trainer, 5, 5.0)[:2])
    for x, y in zip(jax.tree.leaves(a.history), jax.tree.leaves(b.history)):
        np.testing.assert_array_equal(x, y)


def test_train_equals_init_then_updates(mixed):
    """``train`` (one scan, the first evaluation folded in) is ``init`` then ``updates`` (the runner's chunks),
    stage switches included."""
    trainer, train, _ = mixed
    keys, runs, _ = _mixed_runs(trainer, 2, 3.0)
    whole = train(keys, runs)

    def split(key, run):
        state, first = trainer.init(key, run)
        state, rest = trainer.updates(state, run, SMOKE.n_updates)
        return ej.TrainOutput(history=jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, rest),
                              final=state)

    chunks = jax.jit(jax.vmap(split))(keys, runs)
    assert np.any(whole.history.advanced)  # the curriculum run switched stages
    data = lambda x: jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x  # noqa: E731
    for x, y in zip(jax.tree.leaves(jax.tree.map(data, whole)), jax.tree.leaves(jax.tree.map(data, chunks))):
        np.testing.assert_array_equal(x, y)


# ---- network variants: same train signature, own programs ------------------------------------------------------

VARIANT = ej.PPOConfig(n_steps=32, n_minibatches=2, n_epochs=1, total_steps=64)


def _train_variant(method, source=None):
    m = ej.get_method(method)
    trainer = ej.make_train(ENV, ej.PPOConfig(**{**VARIANT.__dict__, "network": m.network}))
    key = jax.random.key(0)
    if m.from_source and source is None:
        source = ej.make_train(ENV, VARIANT).network.init(jax.random.key(9), ENV.obs_size)
    run = ej.make_run(trainer, key, method, _target(), source_params=source)
    return trainer, run, jax.jit(trainer.train)(key, run)


def test_pnn_freezes_the_source_column():
    trainer, run, out = _train_variant("pnn")
    final = out.final.params
    for tower in ("source_pi", "source_vf"):
        for a, b in zip(jax.tree.leaves(run.init_params[tower]), jax.tree.leaves(final[tower])):
            np.testing.assert_array_equal(a, b)
    changed = [not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(run.init_params["pi"]),
                                                        jax.tree.leaves(final["pi"]))]
    assert any(changed)
    assert bool(jnp.all(jnp.isfinite(out.history.target.ret)))


def test_pnn_source_column_is_the_source():
    source = ej.make_train(ENV, VARIANT).network.init(jax.random.key(9), ENV.obs_size)
    trainer = ej.make_train(ENV, ej.PPOConfig(**{**VARIANT.__dict__, "network": ej.NetworkConfig(kind="pnn")}))
    run = ej.make_run(trainer, jax.random.key(0), "pnn", _target(), source_params=source)
    for a, b in zip(jax.tree.leaves(source["pi"]), jax.tree.leaves(run.init_params["source_pi"])):
        np.testing.assert_array_equal(a, b)


def test_deeper_network_smoke():
    trainer, run, out = _train_variant("deeper", source=ej.make_train(
        ENV, ej.PPOConfig(network=ej.NetworkConfig(hidden=(64,) * 4))).network.init(jax.random.key(1), 7))
    assert set(run.init_params["pi"]) == {"fc0", "fc1", "fc2", "fc3"}
    assert bool(jnp.all(jnp.isfinite(out.history.target.ret)))


def test_dropout_is_off_at_evaluation():
    trainer, run, out = _train_variant("dropout", source=ej.make_train(ENV, VARIANT).network.init(
        jax.random.key(1), 7))
    assert bool(jnp.all(jnp.isfinite(out.history.target.ret)))
    evaluate = jax.jit(trainer.evaluate)
    a = evaluate(out.final.params, run.target, jax.random.key(1))
    b = evaluate(out.final.params, run.target, jax.random.key(2))
    assert float(a.ret) == float(b.ret)  # deterministic: dropout is off
    net = trainer.network
    obs = jnp.ones((4, 7))
    t1 = net.apply(out.final.params, obs, jax.random.key(1), train=True).value
    t2 = net.apply(out.final.params, obs, jax.random.key(2), train=True).value
    assert not np.array_equal(t1, t2)  # ... and on while training


def test_reference_dropout_quirk_on_input_and_at_eval():
    cfg = ej.NetworkConfig(dropout=0.5, dropout_on_input=True, dropout_at_eval=True)
    net = ej.make_network(cfg, 1)
    params = net.init(jax.random.key(0), 7)
    obs = jnp.ones((4, 7))
    a = net.apply(params, obs, jax.random.key(1), train=False).value
    b = net.apply(params, obs, jax.random.key(2), train=False).value
    assert not np.array_equal(a, b)


# ---- bad input ---------------------------------------------------------------------------------------------

def test_bad_configuration_errors():
    with pytest.raises(ValueError, match="not divisible by n_minibatches = 5"):
        ej.PPOConfig(n_minibatches=5)
    with pytest.raises(ValueError, match="less than one evaluation period"):
        ej.PPOConfig(total_steps=10)
    with pytest.raises(ValueError, match="kind must be"):
        ej.NetworkConfig(kind="transformer")
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        ej.Hyperparams.make(learning_rte=1e-3)
    with pytest.raises(ValueError, match="PPOConfig.policy must be one of"):
        ej.PPOConfig(policy="beta")
    with pytest.raises(ValueError, match="PPOConfig.total_steps must be an integer"):
        ej.PPOConfig(total_steps=1000.5)
    with pytest.raises(ValueError, match="PPOConfig.n_steps must be an integer"):
        ej.PPOConfig(n_steps=128.0)
    n_cells = ENV.default_params().barrier_mask.shape[0]
    with pytest.raises(ValueError, match="'barrier_mask' is boolean"):
        ENV.make_params(barrier_mask=[0.5] * n_cells)
    assert bool(ENV.make_params(barrier_mask=[1] * n_cells).barrier_mask.all())
    trainer = ej.make_train(ENV, VARIANT)
    with pytest.raises(ValueError, match="takes NavParams"):
        ej.make_run(trainer, jax.random.key(0), "random", envs.Navigation2().default_params())
    with pytest.raises(ValueError, match="unknown method 'magic'"):
        ej.make_run(trainer, jax.random.key(0), "magic", _target())
    with pytest.raises(ValueError, match="pass source_params"):
        ej.make_run(trainer, jax.random.key(0), "finetune", _target())
    with pytest.raises(ValueError, match="needs network"):
        ej.make_run(trainer, jax.random.key(0), "pnn", _target())
    deep_source = ej.make_network(ej.NetworkConfig(hidden=(64,) * 4), 1).init(jax.random.key(0), 7)
    with pytest.raises(ValueError, match="do not match"):
        ej.make_run(trainer, jax.random.key(0), "finetune", _target(), source_params=deep_source)


# ---- learning ----------------------------------------------------------------------------------------------

@pytest.mark.slow  # a learning test (~1 min on 2 cores)
def test_random_ppo_learns_navigation1_left():
    """SPEC §1.1 PPO from scratch reaches return ≥ 60 on the size-1 left task within 256 k steps (most of 5).

    About 30 s on 2 cores, so it runs in the default suite (seeds 2021: all five solve within 45 k steps)."""
    trainer = ej.make_train(ENV, ej.PPOConfig(total_steps=256_000, with_bss=False))
    keys = jax.random.split(jax.random.key(2021), 5)
    runs = ej.stack_runs([ej.make_run(trainer, k, "random", _target(1.0), target_threshold=60.0) for k in keys])
    out = jax.jit(jax.vmap(trainer.train))(keys, runs)
    solved = np.asarray(out.final.solved_at) >= 0
    print("solved_at", out.final.solved_at, "best", out.final.best_return)
    assert solved.sum() >= 3


def test_stage_switch_resets_the_optimiser_and_snapshots_the_stage_policy(mixed):
    trainer, train, _ = mixed
    keys, runs, source = _mixed_runs(trainer, 0, 3.0)
    out = train(keys, runs)
    counts = np.asarray(out.final.opt_state[1].count)  # chain(clip, adam, lr): Adam's step counter
    per_update = SMOKE.n_epochs * SMOKE.n_minibatches
    ours = MIXED.index("ours")
    assert counts[ours] == (SMOKE.n_updates - 1) * per_update  # fresh Adam after the switch at update 1
    assert all(c == SMOKE.n_updates * per_update for i, c in enumerate(counts) if i != ours)
    # row 0 of the snapshots is the policy stage 0 handed over: its best of the initial and the first evaluation
    row0 = jax.tree.map(lambda x: x[ours, 0], out.final.stage_end_params)
    init = jax.tree.map(lambda x: x[ours], runs.init_params)
    same = all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(row0), jax.tree.leaves(init)))
    r0, r1 = (float(out.history.stage_return[ours, i]) for i in (0, 1))
    assert same == (r1 <= r0)
    assert int(out.final.stage_end_step[ours, 0]) == SMOKE.batch_size
    assert int(out.final.stage_end_reason[ours, 0]) == ej.curriculum.END_THRESHOLD
    # the old rule hands over the last parameters: trained for one update from the source
    last = train(keys, runs.replace(rule=jax.vmap(lambda _: StageRule.threshold_only())(jnp.arange(len(MIXED)))))
    row0 = jax.tree.map(lambda x: x[ours, 0], last.final.stage_end_params)
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(row0), jax.tree.leaves(init)))


def test_class_requirements_for_success_and_stage_convergence(mixed):
    trainer, train, _ = mixed
    keys, runs, source = _mixed_runs(trainer, 0, 3.0)
    n, r, ours = len(MIXED), MIXED.index("random"), MIXED.index("ours")
    plain = train(keys, runs)
    initial = int(plain.history.target.homotopy_class[r, 0, 0])  # class of the fresh policy's first evaluation
    other = envs.LEFT if initial != envs.LEFT else envs.RIGHT
    # success demands the target class: the initial class is met at step 0 (threshold -1e9), another is not
    same = train(keys, runs.replace(target_class=jnp.full((n, 1), initial, jnp.int32)))
    diff = train(keys, runs.replace(target_class=jnp.full((n, 1), other, jnp.int32)))
    assert int(same.final.solved_at[r]) == 0
    assert int(diff.final.solved_at[r]) != 0
    # with the old rule's class test, a stage converges only once its evaluation has left the source class;
    # the default rule (like the reference) does not test classes on stages
    stage0_class = int(plain.history.stage_class[ours, 1, 0])
    assert bool(plain.history.advanced[ours, 1])
    same_class = runs.replace(source_class=jnp.full((n, 1), stage0_class, jnp.int32))
    assert bool(train(keys, same_class).history.advanced[ours, 1])
    old = jax.vmap(lambda _: StageRule.threshold_only())(jnp.arange(n))
    stuck = train(keys, same_class.replace(rule=old))
    assert not bool(stuck.history.advanced[ours, 1])


def test_insert_midpoint_shifts_rows_and_halves_the_gap():
    target = _target(7.0)
    table = ej.curriculum.pad(ej.curriculum.reward_weight(target, [0.1, 1.0], [1.0, 2.0, 3.0]), 5)
    mid = ej.curriculum.insert_midpoint(table, jnp.asarray(2))
    np.testing.assert_allclose(mid.stages.barrier_alpha[1:4], [0.1, 0.55, 1.0], rtol=1e-6)
    np.testing.assert_array_equal(mid.thresholds[:4], [1.0, 2.0, 3.0, 3.0])
    assert int(mid.n_stages) == 4
    first = ej.curriculum.insert_midpoint(table, jnp.asarray(1))  # after the relaxed stage: half of the first weight
    np.testing.assert_allclose(first.stages.barrier_alpha[1:4], [0.05, 0.1, 1.0], rtol=1e-6)
    assert not bool(first.stages.barrier_mask[0].any()) and bool(first.stages.barrier_mask[1].all())


def test_auto_reward_inserts_one_midpoint_stage_when_a_stage_is_stuck():
    """A fixed policy (learning rate 0) that drives into the size-7 barrier: its α = 1 return is below the stage
    threshold, its α = 0.5 return above. After ``stage_budget`` steps stuck at α = 1, a stage at α = 0.5 is
    inserted, converges at once, and training returns to α = 1 — one insertion (the table then is full)."""
    cfg = ej.PPOConfig(n_steps=32, n_minibatches=2, n_epochs=2, total_steps=256, n_stages=3, with_bss=False)
    trainer = ej.make_train(ENV, cfg)
    key = jax.random.key(3)
    params = trainer.network.init(key, ENV.obs_size)
    target = _target(7.0)
    ret = {a: float(trainer.evaluate(params, target.replace(barrier_alpha=jnp.float32(a)), key).ret)
           for a in (0.5, 1.0)}
    assert ret[0.5] > ret[1.0] + 100  # the fixed policy collides
    thr = (ret[0.5] + ret[1.0]) / 2
    cur = ej.curriculum.reward_weight(target, [1.0], [-math.inf, thr])
    run = ej.make_run(trainer, key, "ours", target, source_params=params, curriculum=cur, stage_budget=64,
                      rule=StageRule.make(), learning_rate=0.0)
    train = jax.jit(trainer.train)
    out = train(key, run)
    assert int(run.max_stages) == 3  # default: the program's rows
    np.testing.assert_array_equal(out.history.stage, [0, 0, 1, 1, 1, 2, 2, 2, 2])
    np.testing.assert_array_equal(np.nonzero(np.asarray(out.history.inserted))[0], [3])
    assert int(out.final.inserted) == 1 and int(out.final.curriculum.n_stages) == 3
    np.testing.assert_allclose(out.final.curriculum.stages.barrier_alpha[1:], [0.5, 1.0])
    np.testing.assert_array_equal(out.final.progress.start, 128)  # the last switch: into the α = 1 stage
    no_room = run.replace(max_stages=jnp.asarray(2, jnp.int32))
    for off in (run.replace(stage_budget=jnp.asarray(0, jnp.int32)), no_room):
        out = train(key, off)  # refinement off, or no room to grow: the run stays at α = 1
        assert int(out.final.inserted) == 0 and np.all(np.asarray(out.history.stage)[2:] == 1)


def test_default_rule_trains_the_relaxed_stage_to_a_gated_plateau(mixed):
    """The online default: the relaxed stage's threshold does not end it; with W = 2 it plateaus once its
    evaluations are in the target class and at or above that threshold — here always, so after two evaluations
    without a gain (the policy's deterministic return under lr 0 never changes)."""
    trainer, train, _ = mixed
    keys, runs, _ = _mixed_runs(trainer, 0, 3.0, ours=dict(learning_rate=0.0))
    n, ours = len(MIXED), MIXED.index("ours")
    default = jax.vmap(lambda _: StageRule.online(plateau_window=2))(jnp.arange(n))
    out = train(keys, runs.replace(rule=default))
    np.testing.assert_array_equal(out.history.stage[ours], [0, 0, 0, 1, 1])
    assert int(out.final.stage_end_reason[ours, 0]) == ej.curriculum.END_PLATEAU
    # in the wrong class, the relaxed stage does not end
    cls = int(out.history.stage_class[ours, 1, 0])
    wrong = envs.LEFT if cls != envs.LEFT else envs.RIGHT
    stuck = train(keys, runs.replace(rule=default, target_class=jnp.full((n, 1), wrong, jnp.int32)))
    assert not np.asarray(stuck.history.stage[ours]).any()


def test_l2sp_gradient_reaches_the_update():
    """A dominating L²-SP pull towards an anchor one unit above every parameter moves every parameter up (Adam's
    first steps are ``lr·sign``); without it the PPO gradient alone does not. The reported term is the penalty at
    the update's starting parameters."""
    trainer = ej.make_train(ENV, SMOKE)
    key = jax.random.key(5)
    params = trainer.network.init(key, ENV.obs_size)
    run = ej.make_run(trainer, key, "l2sp", _target(), target_threshold=-1e9, source_params=params)
    anchor = jax.tree.map(lambda x: x + 1.0, params)
    n = SMOKE.batch_size
    ks = jax.random.split(key, 4)
    batch = losses.PPOBatch(
        obs=jax.random.normal(ks[0], (n, ENV.obs_size)), action=jax.random.normal(ks[1], (n, 1)),
        log_prob=jnp.zeros(n), value=jnp.zeros(n), advantage=jax.random.normal(ks[2], (n,)),
        ret=jax.random.normal(ks[3], (n,)))

    @jax.jit
    def optimise(alpha):
        r = run.replace(anchor_params=anchor, hp=run.hp.replace(l2sp_alpha=alpha, l2sp_beta=jnp.zeros(())))
        new, _, terms, bad = trainer.optimise(params, trainer.optimizer(r.hp).init(params), batch, r.hp,
                                              r.anchor_params, key)
        return new, terms, bad

    def moved_up(new):
        return all(bool(jnp.all(b > a)) for a, b in zip(jax.tree.leaves(networks.trainable(params)),
                                                      jax.tree.leaves(networks.trainable(new))))

    pulled, terms, bad = optimise(jnp.asarray(1e6, jnp.float32))
    free, _, _ = optimise(jnp.asarray(0.0, jnp.float32))
    assert not bool(bad)
    assert moved_up(pulled) and not moved_up(free)
    assert float(terms.l2sp) == pytest.approx(float(losses.l2sp_penalty(params, anchor, 1e6, 0.0)), rel=1e-6)


# ---- the Box policies -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("policy", ["tanh", "bounded", "capg", "gaussian"])
def test_every_box_policy_trains_and_keeps_env_actions_in_the_box(policy):
    """Each ``PPOConfig.policy`` jits, trains two updates (finite, params changed) and acts inside the box; the
    bounded ones keep the deterministic action inside it even from a head pushed far past the bound."""
    cfg = ej.PPOConfig(n_steps=32, n_minibatches=2, n_epochs=1, total_steps=64, with_bss=False, policy=policy)
    trainer = ej.make_train(ENV, cfg)
    key = jax.random.key(3)
    run = ej.make_run(trainer, key, "random", _target(1.0), target_threshold=1e9)
    out = jax.jit(trainer.train)(key, run)
    assert not bool(out.final.failed) and np.all(np.isfinite(out.history.target.ret))
    assert not np.allclose(out.final.params["pi_head"]["kernel"], run.init_params["pi_head"]["kernel"])
    pushed = jax.tree.map(lambda x: x, run.init_params)
    pushed["pi_head"]["bias"] = jnp.full_like(pushed["pi_head"]["bias"], 5.0)  # the measured |mean| of 5.7
    act = trainer.deterministic_policy(pushed)(jnp.zeros((4, ENV.obs_size)), key)
    assert np.all(np.abs(np.asarray(act)) <= ENV.action_high + 1e-7)
    sat = trainer.distribution.saturation(jnp.full((1, 1), 5.0), pushed["log_std"])
    assert bool(sat.pinned[0, 0])  # every policy reports a head this far out as pinned


def test_init_std_reference_starts_at_one_env_unit():
    key = jax.random.key(0)
    log_std = lambda **kw: float(ej.make_train(ENV, ej.PPOConfig(**kw)).network.init(key, 7)["log_std"][0])  # noqa: E731
    assert log_std(policy="capg") == 0.0  # half the steering box of ±0.04
    assert log_std(policy="capg", init_std="reference") == pytest.approx(math.log(1 / 0.04), rel=1e-6)
    assert log_std(policy="gaussian", init_std="reference") == 0.0  # the reference's own σ = 1
    assert log_std(policy="capg", init_std=0.135) == pytest.approx(math.log(0.135), rel=1e-6)  # σ, policy units
    with pytest.raises(ValueError, match="init_std must be"):
        ej.PPOConfig(init_std="wide")
    with pytest.raises(ValueError, match="init_std"):
        ej.PPOConfig(init_std=0.0)


# ---- the Feeding reference's learner options --------------------------------------------------------------------

def test_reward_normaliser_is_vecnormalize_step_by_step():
    """``networks.normalize_rewards`` against baselines' ``VecNormalize(ret=True)`` written out in numpy."""
    rng = np.random.default_rng(0)
    reward = rng.normal(3.0, 5.0, size=(7, 3)).astype(np.float32)
    done = np.zeros((7, 3), bool)
    done[2, 1] = done[5, 0] = True
    out, norm = networks.normalize_rewards(networks.RewardNorm.fresh(3), jnp.asarray(reward), jnp.asarray(done),
                                           jnp.asarray(0.9))
    mean, var, count, ret, expected = 0.0, 1.0, 1e-4, np.zeros(3), []
    for r, d in zip(reward, done):
        ret = ret * 0.9 + r
        bm, bv, n = ret.mean(), ret.var(), len(ret)
        delta, total = bm - mean, count + n
        var = (var * count + bv * n + delta**2 * count * n / total) / total
        mean, count = mean + delta * n / total, total
        expected.append(np.clip(r / np.sqrt(var + 1e-8), -10, 10))
        ret = np.where(d, 0.0, ret)
    np.testing.assert_allclose(out, np.asarray(expected), rtol=1e-5)
    np.testing.assert_allclose(norm.ret, ret, rtol=1e-5)
    assert float(norm.stats["count"]) == pytest.approx(count)


def test_lr_decay_and_reward_normalisation_train():
    cfg = ej.PPOConfig(n_steps=32, n_minibatches=2, n_epochs=1, total_steps=64, with_bss=False, lr_decay=True,
                       normalize_reward=True)
    trainer = ej.make_train(ENV, cfg)
    key = jax.random.key(3)
    run = ej.make_run(trainer, key, "random", _target(1.0), target_threshold=1e9)
    out = jax.jit(trainer.train)(key, run)
    assert not bool(out.final.failed) and np.all(np.isfinite(out.history.target.ret))
    assert float(out.final.reward_norm.stats["count"]) == pytest.approx(1e-4 + 64)  # 2 updates × 32 steps × 1 env
    grads = jax.tree.map(jnp.ones_like, run.init_params)
    step = lambda p: trainer.optimizer(run.hp, jnp.asarray(p)).update(  # noqa: E731
        grads, trainer.optimizer(run.hp).init(run.init_params), run.init_params)[0]
    np.testing.assert_allclose(step(0.5)["pi_head"]["bias"], 0.5 * step(0.0)["pi_head"]["bias"], rtol=1e-6)
    for name in ("lr_decay", "normalize_reward"):
        with pytest.raises(ValueError, match=name):
            ej.PPOConfig(**{name: 1})


def test_stochastic_evaluation_samples_the_policy_inside_the_box():
    trainer = ej.make_train(ENV, ej.PPOConfig(eval_stochastic=True))
    params = trainer.network.init(jax.random.key(0), ENV.obs_size)
    obs = jnp.zeros((ENV.obs_size,))
    policy = trainer.evaluation_policy(params)
    acts = np.asarray([policy(obs, jax.random.key(k)) for k in range(8)])
    assert len(np.unique(acts)) > 1 and np.all(np.abs(acts) <= ENV.action_high + 1e-7)
    mode = ej.make_train(ENV, ej.PPOConfig()).evaluation_policy(params)
    assert len({float(mode(obs, jax.random.key(k))[0]) for k in range(4)}) == 1  # the default: the mode


def test_queued_evaluation_gives_the_episodes_of_the_batched_one():
    """``eval_group``: the device's evaluation episodes (runs × tasks × episodes, folded across the vmaps) queued
    over a few workers, as the loop calls ``evaluate`` (runs, then both tasks), give the batched evaluation's
    summaries (sampled actions: episodes of different lengths)."""
    options = dict(eval_episodes=2, eval_stochastic=True)
    plain, queued = (ej.make_train(ENV, ej.PPOConfig(**options, eval_group=g)) for g in (0, 3))
    runs = 4
    params = jax.vmap(lambda k: plain.network.init(k, ENV.obs_size))(jax.random.split(jax.random.key(0), runs))
    params = jax.tree.map(lambda x: 30.0 * x, params)  # steering at its bounds: some episodes leave the world early
    tasks = jax.tree.map(lambda a, b: jnp.stack([a, b]), _target(1.0), _target(5.0, "right"))
    keys = jax.random.split(jax.random.key(1), (runs, 2))

    def evaluate(trainer):
        per_run = lambda p, k: jax.vmap(trainer.evaluate, in_axes=(None, 0, 0))(p, tasks, k)  # noqa: E731
        return jax.jit(jax.vmap(per_run))(params, keys)

    a, b = evaluate(plain), evaluate(queued)
    assert len(np.unique(np.asarray(a.length))) > 1
    for name in ("length", "collided", "n_collisions", "homotopy_class", "terminated"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
    np.testing.assert_allclose(b.ret, a.ret, rtol=1e-5)
    with pytest.raises(ValueError, match="eval_group"):
        ej.PPOConfig(eval_group=-1)
