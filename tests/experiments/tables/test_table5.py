"""Table 5's Ant column as the sweep sees it: the pair, the stage thresholds (the reference's 1000, the last 1200;
2000 / 2200 for the walking variant), the source bar, both curricula,
the table's learner hyperparameters and ``--hp``. Host-side only (the Ant's jitted paths are tested in tests/envs)."""

import numpy as np
import pytest

import eieo_jax as ej
from envs.core import LEFT, RIGHT
from experiments.pipeline import plan
from experiments import sweep
from experiments.tables import table5
from experiments.tables.table5 import TABLE
from experiments.tables.tabledef import TaskKey


def test_pair_classes_and_stage_thresholds():
    assert sweep.parse_args(["ant"]).columns == [("Down", "Up")]
    assert TABLE.class_codes(("Down", "Up")) == ([RIGHT], [LEFT])
    assert [t.name for t in TABLE.threshold_tasks(TABLE.columns, TABLE.methods)] == ["Up", "relaxed-Up", "stage-Up"]
    assert TABLE.paper_threshold(TaskKey(target="Up")) == 1200.0
    assert TABLE.paper_threshold(TaskKey("relaxed", "Up")) == 1000.0
    assert TABLE.paper_threshold(TaskKey("stage", "Up")) == 1000.0
    assert TABLE.source_bar == 1200.0 and TABLE.ppo_options["eval_stochastic"]
    walk = sweep.table_def("ant-walk")
    assert walk.name == "ant-walk" and walk.source_bar is None
    assert walk.paper_threshold(TaskKey(target="Up")) == 2200.0
    assert walk.paper_threshold(TaskKey("relaxed", "Up")) == 2000.0
    assert sweep.parse_args(["ant-walk"]).columns == [("Down", "Up")]
    band = TABLE.plan(("Down", "Up"), "paper", TABLE.budget)
    assert band.threshold_names == ("relaxed-Up", "stage-Up", "stage-Up", "Up")
    with pytest.raises(ValueError, match="no fixed steps"):
        TABLE.reference_steps(4)


def test_the_curricula_relax_then_grow_the_band_or_its_weight():
    env = TABLE.make_env()
    target = TABLE.target_task(env, ("Down", "Up"))
    assert float(target.homotopy) == 1.0 and bool(np.all(target.barrier_mask))
    assert not np.any(TABLE.task_of(env, TaskKey("relaxed", "Up")).barrier_mask)
    assert np.all(TABLE.task_of(env, TaskKey("stage", "Up")).barrier_mask)
    band = TABLE.plan(("Down", "Up"), "paper", TABLE.budget)
    cur = plan._curriculum(band, target, [1000.0] * 3 + [1200.0])
    np.testing.assert_allclose(cur.stages.barrier_scale[1:], table5.BAND_RATIOS)
    assert not np.any(cur.stages.barrier_mask[0]) and np.all(cur.stages.barrier_mask[1:])
    reward = TABLE.plan(("Down", "Up"), "reward", TABLE.budget)
    cur = plan._curriculum(reward, target, [1000.0] * 4 + [1200.0])
    np.testing.assert_allclose(cur.stages.barrier_alpha[1:], table5.REWARD_WEIGHTS)


def test_table_hyperparameters_sit_below_the_methods_and_hp_overrides_them():
    s = plan.resolve(sweep.parse_args(["ant"]), TABLE)
    assert s.budget == table5.BUDGET and s.seeds == table5.SEEDS
    assert TABLE.hp["learning_rate"] == 3e-4
    assert TABLE.hp["gamma"] == 0.995 and TABLE.hp["gae_lambda"] == 0.97  # the reference's
    sweep.parse_args(["ant", "--hp", "gamma=0.99", "gae_lambda=0.95"])
    assert TABLE.hp["gamma"] == 0.99 and TABLE.hp["learning_rate"] == 3e-4
    sweep.parse_args(["ant"])  # the next parse starts again from the table's own
    assert TABLE.hp["gamma"] == 0.995
    env = TABLE.make_env()
    trainer = ej.make_train(env, ej.PPOConfig(n_envs=2, n_steps=8, n_minibatches=2, total_steps=16))
    import jax

    target = TABLE.target_task(env, ("Down", "Up"))
    source = trainer.network.init(jax.random.key(1), env.obs_size)
    run = ej.make_run(trainer, jax.random.key(0), "entropy", target, source_params=source,
                      base_hp={"ent_coef": 0.0, "gamma": 0.9})
    assert float(run.hp.ent_coef) == pytest.approx(0.05) and float(run.hp.gamma) == pytest.approx(0.9)
    for bad in (["ant", "--hp", "gamma"], ["ant", "--hp", "nope=1"], ["ant", "--pairs", "Up-Down", "--sizes", "1"]):
        with pytest.raises(SystemExit):
            sweep.parse_args(bad)


def test_parsing_the_command_line_does_not_initialise_jax():
    """``--devices`` is applied after parsing; nothing in parse_args may create arrays (a bare subprocess)."""
    import subprocess
    import sys
    from pathlib import Path

    code = ("from experiments import sweep; sweep.parse_args(['ant', '--hp', 'gamma=0.995']); "
            "sweep.parse_args(['lunar']); import jax; "
            "assert not jax._src.xla_bridge.backends_are_initialized(), 'parse_args initialised JAX'")
    subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[3], check=True)


def test_the_standing_policy_holds_hip_1_on_the_target_side_in_the_actuators_order():
    import jax.numpy as jnp

    env = TABLE.make_env()
    act = np.asarray(table5.standing_policy(env, 1.0)(jnp.zeros(env.obs_size), None))
    # actuators: hip_4, ankle_4, hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3 (envs.ant.MOTORS)
    np.testing.assert_allclose(act, [0.0, 1.0, 2.0 * table5.STAND_HIP, 1.0, 0.0, -1.0, 0.0, -1.0], atol=1e-6)
    obs = jnp.zeros(env.obs_size).at[5].set(-0.1).at[19].set(1.0)  # hip_1 at −0.1 rad, moving at 1 rad/s
    down = np.asarray(table5.standing_policy(env, -1.0)(obs, None))
    assert down[2] == pytest.approx(2.0 * (-table5.STAND_HIP + 0.1) - 0.1)
    assert set(TABLE.sanity_policies(env, ("Down", "Up"))) == {"stand"}
