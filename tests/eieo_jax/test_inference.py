"""``eieo_jax.inference``: Brax's ``make_inference_fn``, rollouts and scores over many episodes (the class as a
fraction), and the saturation check. No training: fresh and hand-set params on the tiny walk env."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import eieo_jax as ej
import envs
from envs import regions
from tests.envs.walk_env import Walk, WalkParams

CONFIG = ej.PPOConfig(total_steps=1024, n_envs=2, n_steps=64, with_bss=False, eval_episodes=4)


@pytest.fixture(scope="module")
def walk():
    env = envs.from_gymnax(Walk(), feature=lambda s: s.pos, region=regions.ball([0.0, 2.0], 0.8), penalty=3.0,
                           classes=regions.SideAtCrossing(along=1, at=2.0, side=0))
    trainer = ej.make_train(env, CONFIG)
    return trainer, trainer.network.init(jax.random.key(0), env.obs_size), env.make_params(inner=WalkParams(side=1.0))


def _pushed(params, x: float):
    """Params whose policy mean is ``(x, 0.5)`` everywhere (a zero kernel): walk sideways by ``x`` and up."""
    head = params["pi_head"]
    return {**params, "pi_head": {"kernel": jnp.zeros_like(head["kernel"]), "bias": jnp.asarray([x, 0.5])}}


def test_inference_fn_is_the_trainers_policy(walk):
    trainer, params, _ = walk
    obs, key = jnp.asarray([0.1, 0.2, 0.0]), jax.random.key(1)
    make_policy = ej.make_inference_fn(trainer)
    np.testing.assert_array_equal(make_policy(params)(obs, key), trainer.deterministic_policy(params)(obs, key))
    sampled = make_policy(params, deterministic=False)
    a, b = sampled(obs, jax.random.key(1)), sampled(obs, jax.random.key(2))
    assert a.shape == (2,) and not np.allclose(a, b) and np.all(np.abs(a) <= 1.0)
    with pytest.raises(TypeError, match="deterministic must be True or False"):
        make_policy(params, deterministic="yes")
    with pytest.raises(TypeError, match="trainer must be eieo_jax.make_train"):
        ej.make_inference_fn(params)


def test_scores_are_the_trainers_evaluation_and_count_classes_per_episode(walk):
    trainer, params, task = walk
    key = jax.random.key(3)
    own = trainer.evaluate(params, task, key)  # eval_episodes = 4 episodes from the same keys
    score = ej.evaluate(trainer, params, task, key, episodes=CONFIG.eval_episodes, target_class="right")
    np.testing.assert_allclose(score.ret, own.ret, rtol=1e-6)
    np.testing.assert_array_equal(score.episodes.homotopy_class, own.classes)
    right = np.mean(np.asarray(own.classes)[:, 0] == envs.RIGHT)
    np.testing.assert_allclose(score.class_fraction, right)
    assert score.episodes.ret.shape == (4,) and 0.0 <= float(score.clean_fraction) <= float(score.class_fraction)
    left = ej.evaluate(trainer, _pushed(params, -0.6), task, key, episodes=8, target_class=envs.LEFT)
    assert float(left.class_fraction) == 1.0 and float(left.collided) == 0.0
    assert float(ej.evaluate(trainer, _pushed(params, 0.6), task, key, 8, "left").class_fraction) == 0.0
    with pytest.raises(ValueError, match="episodes must be an integer >= 1"):
        ej.evaluate(trainer, params, task, key, episodes=0)
    with pytest.raises(ValueError, match="target_class must be a class code"):
        ej.evaluate(trainer, params, task, key, target_class="up")


def test_rollout_records_the_episodes_of_run_episode(walk):
    trainer, params, task = walk
    key = jax.random.key(4)
    out = ej.rollout(trainer, _pushed(params, 0.6), task, key, episodes=3, record=True)
    assert out.trajectory.feature.shape == (3, trainer.env.max_steps, 2) and out.summary.ret.shape == (3,)
    first = jax.random.split(key, 3)[0]
    summary, _ = envs.run_episode(trainer.env, trainer.deterministic_policy(_pushed(params, 0.6)), first, task)
    np.testing.assert_allclose(out.summary.ret[0], summary.ret, rtol=1e-6)
    # vmappable over candidates' params (the source check scores K candidates in one program)
    both = jax.tree.map(lambda *x: jnp.stack(x), _pushed(params, -0.6), _pushed(params, 0.6))
    scores = jax.vmap(lambda p: ej.evaluate(trainer, p, task, key, 4, envs.LEFT))(both)
    np.testing.assert_array_equal(scores.class_fraction, [1.0, 0.0])


def test_saturation_reads_pinned_and_stuck_actions(walk):
    trainer, params, task = walk
    key = jax.random.key(5)
    calm = ej.saturation(trainer, params, task, key, episodes=2)
    assert calm.pinned.shape == (2,) and float(jnp.max(calm.pinned)) == 0.0
    assert ej.saturation_warning(calm) is None
    pinned = ej.saturation(trainer, _pushed(params, 10.0), task, key)  # the mean 9 σ past the box on x
    np.testing.assert_allclose(pinned.pinned, [1.0, 0.0])
    np.testing.assert_allclose(pinned.stuck, [1.0, 0.0])
    assert float(pinned.excess_sigma[0]) == pytest.approx(9.0, rel=1e-5)
    assert "dim 0: 100% of steps, +9.0 σ" in ej.saturation_warning(pinned)
    assert ej.saturation_warning(None) is None
