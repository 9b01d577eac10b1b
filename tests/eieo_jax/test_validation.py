"""Bad inputs to the library's constructors (``PPOConfig``, ``NetworkConfig``, ``Hyperparams``, ``StageRule``, the
curriculum builders, ``make_train``, ``make_run``, ``stack_runs``, ``transfer``) raise ``TypeError``/``ValueError``
before anything is traced, naming the argument, the value and what is allowed. Class names are accepted where
codes are; a method given twice runs once. Nothing here trains."""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import pytest

import eieo_jax as ej
import envs
from eieo_jax import transfers
from eieo_jax.validate import MAX_STEPS
from envs.core import LEFT, RIGHT

ENV = envs.Navigation1()
TARGET = ENV.default_params()
KEY = jax.random.key(0)


@pytest.fixture(scope="module")
def trainer():
    return ej.make_train(ENV, ej.PPOConfig(n_steps=128, total_steps=256))


def test_ppo_config_ranges_and_the_step_counters():
    with pytest.raises(ValueError, match="PPOConfig.adam_eps must be a finite number > 0, got -1"):
        ej.PPOConfig(adam_eps=-1)
    with pytest.raises(ValueError, match="PPOConfig.adam_eps must be a finite number > 0, got nan"):
        ej.PPOConfig(adam_eps=float("nan"))
    with pytest.raises(ValueError, match=rf"total_steps = {2**40} exceeds the step counters' range \(int32: at most "
                                         rf"{MAX_STEPS} env steps\)"):
        ej.PPOConfig(total_steps=2**40)
    assert ej.PPOConfig(total_steps=MAX_STEPS).total_steps == MAX_STEPS
    with pytest.raises(TypeError, match="PPOConfig.network must be an eieo_jax.NetworkConfig"):
        ej.PPOConfig(network=(64, 64))
    with pytest.raises(TypeError, match="the config must be an eieo_jax.PPOConfig"):
        ej.make_train(ENV, {"total_steps": 1000})


def test_network_config_types():
    with pytest.raises(TypeError, match="NetworkConfig.hidden width .* must be an integer, got '64'"):
        ej.NetworkConfig(hidden=("64",))
    with pytest.raises(TypeError, match="must be an integer, got 64.5"):
        ej.NetworkConfig(hidden=(64.5,))
    with pytest.raises(TypeError, match="NetworkConfig.dropout must be a number, got '0.5'"):
        ej.NetworkConfig(dropout="0.5")
    with pytest.raises(ValueError, match=r"NetworkConfig.dropout must be a finite number in \[0, 1\)"):
        ej.NetworkConfig(dropout=float("nan"))
    with pytest.raises(TypeError, match="make_network's normalize_obs must be True or False"):
        ej.make_network(ej.NetworkConfig(), 1, normalize_obs=1)


def test_the_observation_normaliser_has_one_place_the_trainer_config():
    """``PPOConfig.normalize_obs`` is the only switch: ``NetworkConfig`` has none, and the trainer's network follows
    the config."""
    assert "normalize_obs" not in {f.name for f in dataclasses.fields(ej.NetworkConfig)}
    with pytest.raises(TypeError):
        ej.NetworkConfig(normalize_obs=True)
    env = envs.Navigation1()
    for on in (False, True):
        trainer = ej.make_ppo(env, ej.PPOConfig(normalize_obs=on))
        assert trainer.network.normalize_obs is on
        assert ("obs_norm" in trainer.network.init(jax.random.key(0), env.obs_size)) is on


def test_hyperparameters_are_finite_and_in_range_traced_ones_pass():
    with pytest.raises(ValueError, match="hyperparameter learning_rate must be finite"):
        ej.Hyperparams.make(learning_rate=float("nan"))
    with pytest.raises(ValueError, match=r"hyperparameter gamma must be in \(0, 1\]"):
        ej.Hyperparams.make(gamma=0.0)
    with pytest.raises(ValueError, match="hyperparameter ent_coef must be >= 0"):
        ej.Hyperparams.make(ent_coef=-0.1)
    with pytest.raises(TypeError, match="hyperparameter learning_rate must be numeric.*a string"):
        ej.Hyperparams.make(learning_rate="1e-3")
    assert ej.Hyperparams.make(learning_rate=[1e-3, 3e-4]).learning_rate.shape == (2,)  # one per run
    lr = jax.jit(lambda x: ej.Hyperparams.make(learning_rate=x).learning_rate)(jnp.float32(2e-4))
    assert float(lr) == pytest.approx(2e-4)


def test_stage_rule_and_curriculum_values():
    with pytest.raises(TypeError, match=r"StageRule.plateau_window \(evaluations; 0 = off\) must be an integer"):
        ej.StageRule.make(plateau_window=2.5)
    with pytest.raises(ValueError, match="StageRule.plateau_delta must be a finite number >= 0, got inf"):
        ej.StageRule.make(plateau_delta=float("inf"))
    with pytest.raises(TypeError, match="StageRule.from_best must be True or False"):
        ej.StageRule.make(from_best=1)
    table = ej.curriculum.reward_weight(TARGET, [0.5, 1.0], [10.0, 20.0, 30.0])
    with pytest.raises(ValueError, match="stage caps must be finite"):
        table.with_caps(float("nan"))
    with pytest.raises(ValueError, match="stage caps must be whole numbers"):
        table.with_caps(2.5)
    with pytest.raises(ValueError, match=r"stage caps\[0\].*exceeds the step counters' range"):
        table.with_caps(2**40)
    with pytest.raises(ValueError, match="stage thresholds must be a number \\(not NaN\\)"):
        ej.curriculum.reward_weight(TARGET, [0.5, 1.0], [10.0, float("nan"), 30.0])
    with pytest.raises(TypeError, match=r"alpha\[0\] must be a number"):
        ej.curriculum.reward_weight(TARGET, ["0.5", 1.0], [10.0, 20.0, 30.0])


def test_make_run_takes_class_names_and_refuses_bad_codes(trainer):
    assert ej.make_run(trainer, KEY, "random", TARGET, 60.0, target_class="left").target_class.tolist() == [LEFT]
    run = ej.make_run(trainer, KEY, "random", TARGET, 60.0, target_class=["right"], source_class=LEFT)
    assert run.target_class.tolist() == [RIGHT] and run.source_class.tolist() == [LEFT]
    with pytest.raises(ValueError, match=r"target_class must be a class code \[0, 1, 2, 3\] or name \['left', "
                                         r"'none', 'right', 'through'\], got 7"):
        ej.make_run(trainer, KEY, "random", TARGET, 60.0, target_class=7)
    with pytest.raises(ValueError, match="source_class must be a class code .* got 'up'"):
        ej.make_run(trainer, KEY, "random", TARGET, 60.0, source_class="up")
    with pytest.raises(TypeError, match="target_class must be a class code .* got 1.5"):
        ej.make_run(trainer, KEY, "random", TARGET, 60.0, target_class=1.5)
    with pytest.raises(ValueError, match=r"one class per barrier \(1\)"):
        ej.make_run(trainer, KEY, "random", TARGET, 60.0, target_class=[LEFT, RIGHT])


def test_make_run_scalar_arguments(trainer):
    with pytest.raises(ValueError, match="target_threshold must be a number \\(not NaN\\), got nan"):
        ej.make_run(trainer, KEY, "random", TARGET, float("nan"))
    with pytest.raises(ValueError, match=r"stage_budget \(env steps; 0 = off\) must be an integer >= 0, got -5"):
        ej.make_run(trainer, KEY, "random", TARGET, 60.0, stage_budget=-5)
    with pytest.raises(ValueError, match="stage_budget .* exceeds the step counters' range"):
        ej.make_run(trainer, KEY, "random", TARGET, 60.0, stage_budget=2**40)
    with pytest.raises(ValueError, match="hyperparameter learning_rate must be finite"):
        ej.make_run(trainer, KEY, "random", TARGET, 60.0, learning_rate=float("nan"))
    with pytest.raises(TypeError, match="rule must be an eieo_jax.StageRule"):
        ej.make_run(trainer, KEY, "random", TARGET, 60.0, rule="online")
    with pytest.raises(TypeError, match="make_run expects the trainer of eieo_jax.make_train"):
        ej.make_run(ENV, KEY, "random", TARGET, 60.0)


def test_stack_runs_names_the_run_and_the_field_that_differ(trainer):
    run = ej.make_run(trainer, KEY, "random", TARGET, 60.0)
    assert ej.stack_runs([run, run]).target_threshold.shape == (2,)
    wide = ej.make_train(ENV, ej.PPOConfig(n_steps=128, total_steps=256, n_stages=3))
    with pytest.raises(ValueError, match=r"runs\[1\]\.curriculum\.stages\.barrier_alpha is float32\[3\], runs\[0\]'s "
                                         r"float32\[1\]"):
        ej.stack_runs([run, ej.make_run(wide, KEY, "random", TARGET, 60.0)])
    with pytest.raises(TypeError, match=r"runs\[1\] is a int, not a Run"):
        ej.stack_runs([run, 5])
    with pytest.raises(TypeError, match="stack_runs takes a list of Runs"):
        ej.stack_runs(run)


def test_transfer_arguments_are_refused_before_any_work():
    call = lambda **kw: ej.transfer(ENV, None, TARGET, **{"threshold": 60.0, "methods": ("random",), **kw})  # noqa
    with pytest.raises(TypeError, match="seeds must be an integer, got 2.5"):
        call(seeds=2.5)
    with pytest.raises(ValueError, match="seeds must be an integer >= 1, got 0"):
        call(seeds=0)
    with pytest.raises(ValueError, match="threshold must be a number \\(not NaN\\)"):
        call(threshold=float("nan"))
    with pytest.raises(ValueError, match="unknown method 'rnadom'"):
        call(methods=("random", "rnadom"))
    with pytest.raises(TypeError, match="config must be an eieo_jax.PPOConfig"):
        call(config={"total_steps": 1000})
    with pytest.raises(TypeError, match="key must be an integer seed or a jax.random.key"):
        call(key="0")


def test_a_method_given_twice_runs_once():
    with pytest.warns(UserWarning, match=r"method\(s\) \['random'\] given more than once; each runs once"):
        assert transfers._methods(("random", "finetune", "random")) == ("random", "finetune")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert transfers._methods("ours") == ("ours",)  # one name alone is one method, not its letters
    with pytest.raises(ValueError, match="methods is empty"):
        transfers._methods(())
