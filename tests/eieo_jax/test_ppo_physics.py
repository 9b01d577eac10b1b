"""The physics-ready trainer: a discrete (categorical) policy on the MJX lander, the evaluation cadence and the
observation normaliser. Each trainer here compiles once for the module."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import eieo_jax as ej
import envs
from eieo_jax import curriculum as curricula
from eieo_jax import losses
from eieo_jax.distributions import Categorical, ClippedGaussian, Gaussian
from eieo_jax.networks import OBS_NORM, init_obs_norm, normalize, trainable, update_obs_norm

LANDER = envs.make("lunar", max_steps=40)
LANDER_CFG = ej.PPOConfig(n_envs=2, n_steps=16, n_minibatches=2, n_epochs=1, total_steps=2 * 16 * 4, n_stages=2,
                          eval_every=2, eval_episodes=2)


@pytest.fixture(scope="module")
def lander_out():
    trainer = ej.make_train(LANDER, LANDER_CFG)
    target = LANDER.make_params(homotopy="R")
    keys = jax.random.split(jax.random.key(0), 3)
    source = trainer.network.init(keys[0], LANDER.obs_size)
    cur = curricula.reward_weight(target, [1.0], [250.0, 250.0])
    runs = ej.stack_runs([
        ej.make_run(trainer, keys[0], "random", target, 250.0),
        ej.make_run(trainer, keys[1], "finetune", target, 250.0, source_params=source),
        ej.make_run(trainer, keys[2], "ours-reward", target, 250.0, source_params=source, curriculum=cur),
    ])
    return trainer, jax.jit(jax.vmap(trainer.train))(keys, runs)


def test_lander_trains_with_a_categorical_policy(lander_out):
    trainer, out = lander_out
    assert trainer.distribution == Categorical(4)
    assert "log_std" not in out.final.params  # no Gaussian parameters in a categorical network
    # eval every 2 updates: 2 evaluations after the initial one, at 64 and 128 steps
    np.testing.assert_array_equal(out.history.steps, np.tile([0, 64, 128], (3, 1)))
    assert np.all(np.isfinite(out.history.target.ret)) and not np.any(out.final.failed)
    assert np.all(out.history.losses.entropy[:, 1:] > 0)  # a categorical's entropy, ≤ ln 4
    assert np.all(out.history.losses.entropy[:, 1:] <= np.log(4) + 1e-5)


def test_lander_deterministic_policy_is_the_argmax(lander_out):
    trainer, out = lander_out
    params = jax.tree.map(lambda x: x[0], out.final.params)
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(5, LANDER.obs_size)), jnp.float32)
    action = trainer.deterministic_policy(params)(obs, jax.random.key(0))
    logits = trainer.network.apply(params, obs).pi
    np.testing.assert_array_equal(action, np.argmax(logits, -1))
    assert action.dtype == jnp.int32


NAV = envs.Navigation1()
NORM_CFG = ej.PPOConfig(n_steps=32, n_minibatches=2, n_epochs=1, total_steps=32 * 6, eval_every=3,
                        normalize_obs=True)


@pytest.fixture(scope="module")
def nav_norm_out():
    trainer = ej.make_train(NAV, NORM_CFG)
    target = NAV.make_params(barrier_size=1.0)
    run = ej.make_run(trainer, jax.random.key(1), "random", target, 60.0)
    return trainer, jax.jit(trainer.train)(jax.random.key(2), run), run


def test_eval_every_gives_one_record_per_evaluation(nav_norm_out):
    _, out, _ = nav_norm_out
    np.testing.assert_array_equal(out.history.steps, [0, 96, 192])
    assert NORM_CFG.n_updates == 6 and NORM_CFG.n_evals == 2


def test_the_normaliser_tracks_every_rollout_and_the_optimiser_leaves_it_alone(nav_norm_out):
    trainer, out, run = nav_norm_out
    stats = out.final.params[OBS_NORM]
    assert float(stats["count"]) == NORM_CFG.n_updates * NORM_CFG.batch_size
    assert np.all(np.asarray(stats["var"]) > 0) and not np.allclose(stats["mean"], 0.0)
    # the network's own weights did train
    before, after = trainable(run.init_params), trainable(out.final.params)
    assert any(not np.allclose(a, b) for a, b in zip(jax.tree.leaves(before), jax.tree.leaves(after)))


def test_running_statistics_equal_the_batch_statistics():
    rng = np.random.default_rng(0)
    a, b = rng.normal(2.0, 3.0, (50, 4)), rng.normal(-1.0, 0.5, (30, 4))
    stats = update_obs_norm(update_obs_norm(init_obs_norm(4), jnp.asarray(a)), jnp.asarray(b))
    both = np.concatenate([a, b])
    np.testing.assert_allclose(stats["mean"], both.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats["var"], both.var(0), rtol=1e-4)
    z = normalize(stats, jnp.asarray(both))
    np.testing.assert_allclose(np.asarray(z).mean(0), 0.0, atol=1e-4)


def test_l2sp_ignores_the_observation_statistics():
    params = {"w": jnp.ones(3), OBS_NORM: init_obs_norm(3)}
    moved = {"w": jnp.ones(3), OBS_NORM: {**init_obs_norm(3), "mean": jnp.full(3, 5.0)}}
    assert float(losses.l2sp_penalty(moved, params, 1.0, 0.0)) == 0.0
    assert float(losses.l2sp_penalty(params, params, 0.0, 1.0)) == pytest.approx(1.0)  # mean(w²) only


def test_sources_save_and_restore_the_statistics(tmp_path):
    from experiments.pipeline import sources

    net = ej.make_network(ej.NetworkConfig(), Gaussian(1, -1.0, 1.0), normalize_obs=True)
    params = net.init(jax.random.key(0), 7)
    params = net.observe(params, jnp.arange(14.0).reshape(2, 7))
    sources.save_source(tmp_path / "src", params, {"check": "ok"})
    loaded = sources.load_source(tmp_path / "src", net.init(jax.random.key(1), 7))
    np.testing.assert_allclose(loaded.params[OBS_NORM]["mean"], params[OBS_NORM]["mean"])
    assert float(loaded.params[OBS_NORM]["count"]) == 2.0


@pytest.mark.slow  # ~1.5-2.5 min of MJX Ant compile on 2 cores; the env's own jit smoke is in tests/envs
def test_ant_trains_a_clipped_action_policy_with_the_band_curriculum():
    """PPO on the MJX Ant (continuous Box(8), clipped-action Gaussian, observation normaliser): Random and Ours with
    the band curriculum (barrier_scale 0.01 → 1, traced) in one vmapped program."""
    ant = envs.make("ant", max_steps=10)
    cfg = ej.PPOConfig(n_envs=2, n_steps=8, n_minibatches=2, n_epochs=1, total_steps=2 * 8 * 2, n_stages=3,
                       normalize_obs=True)
    trainer = ej.make_train(ant, cfg)
    target = ant.make_params(homotopy="Up")
    keys = jax.random.split(jax.random.key(0), 2)
    source = trainer.network.init(keys[0], ant.obs_size)
    cur = curricula.barrier_scale(target, [0.01, 1.0], [1200.0] * 3, field="barrier_scale")
    runs = ej.stack_runs([ej.make_run(trainer, keys[0], "random", target, 1200.0),
                          ej.make_run(trainer, keys[1], "ours", target, 1200.0, source_params=source,
                                      curriculum=cur)])
    out = jax.jit(jax.vmap(trainer.train))(keys, runs)
    assert trainer.distribution == ClippedGaussian(8, low=-1.0, high=1.0)  # the default Box policy
    assert out.final.params["log_std"].shape == (2, 8)
    assert np.all(np.isfinite(out.history.target.ret)) and not np.any(out.final.failed)
    assert np.all(out.final.params[OBS_NORM]["count"] > 0)  # the normaliser saw the rollouts
    np.testing.assert_array_equal(out.history.steps, np.tile([0, 16, 32], (2, 1)))
