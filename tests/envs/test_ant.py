"""MuJoCo Ant with the hip-angle barrier (SPEC §6.1): the paper's reward terms, the band and its first-step
exemption, the class oracle, terminations, the contact-force options, and MJX against native MuJoCo.
One env object (one set of compiled programs) per option for the whole module."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.ant import HIP, Ant, ant_xml
from envs.core import LEFT, NOT_REACHED, RIGHT, Trajectory

ENV = Ant(max_steps=20)
PARAMS = ENV.default_params()  # Up, full band, α = 1
STEP = jax.jit(ENV.step)
RESET = jax.jit(ENV.reset)


def test_reference_model_and_observation_layout():
    m = ENV.mj_model
    assert (m.nq, m.nv, m.nu, m.nbody) == (15, 14, 8, 14)
    assert ENV.obs_size == 111 and Ant(contact_forces="none").obs_size == 27
    hip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "hip_1")
    assert m.jnt_qposadr[hip] == HIP
    np.testing.assert_allclose(np.degrees(m.jnt_range[hip]), [-40, 40])  # widened from gym's ±30°
    np.testing.assert_allclose(m.actuator_gear[:, 0], 150.0)
    assert ENV.control_dt == pytest.approx(0.05)
    s = RESET(jax.random.key(0), PARAMS)
    np.testing.assert_allclose(np.asarray(s.obs[:13]), np.asarray(s.env_state.physics.qpos[2:]))  # qpos[2:] first
    assert abs(float(s.env_state.physics.qpos[2]) - 0.75) <= 0.1  # gym's qpos0 + U(−0.1, 0.1)
    assert float(jnp.linalg.norm(s.env_state.physics.qpos[3:7])) == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("q, t, up, alpha, scale, expected", [
    (0.5, 2, 1.0, 1.0, 1.0, 1.0),          # Up side, outside the band
    (-0.5, 2, 1.0, 1.0, 1.0, -1.0),        # wrong side
    (-0.5, 2, -1.0, 1.0, 1.0, 1.0),        # Down task: the mirror
    (0.1, 2, 1.0, 1.0, 1.0, 1.0 - 1000),   # in the band (|q| < 0.2)
    (0.1, 1, 1.0, 1.0, 1.0, 1.0),          # ... but the first step is exempt
    (0.1, 2, 1.0, 0.01, 1.0, 1.0 - 10),    # reward curriculum: −1000·α
    (0.1, 2, 1.0, 1.0, 0.1, 1.0),          # band curriculum: |q| < 0.02 only
    (0.01, 2, 1.0, 1.0, 0.1, 1.0 - 1000),
    (0.0, 2, 1.0, 1.0, 1.0, -1.0 - 1000),  # q = 0 is on neither side (the reference's strict tests)
])
def test_paper_reward_terms(q, t, up, alpha, scale, expected):
    params = ENV.make_params(homotopy=up, barrier_alpha=alpha, barrier_scale=scale)
    reward, hit = ENV.task_terms(jnp.float32(q), jnp.int32(t), jnp.bool_(False), params)
    assert float(reward) == pytest.approx(expected)
    in_band = abs(q) < 0.2 * scale and t > 1
    assert bool(hit) == in_band  # the band is geometry: α weights the penalty, not the hit


def test_relaxed_task_and_exit_penalty():
    relaxed = PARAMS.replace(barrier_mask=jnp.zeros(1, bool))
    reward, hit = ENV.task_terms(jnp.float32(0.1), jnp.int32(5), jnp.bool_(True), relaxed)
    assert float(reward) == pytest.approx(1.0 - 2000) and not bool(hit)  # the exit penalty is not a barrier
    assert bool(ENV.height_exit(jnp.float32(0.29))) and bool(ENV.height_exit(jnp.float32(1.01)))
    assert not bool(ENV.height_exit(jnp.float32(0.3))) and not bool(ENV.height_exit(jnp.float32(1.0)))
    with pytest.raises(ValueError, match="barrier_scale"):
        ENV.make_params(barrier_scale=0.0)
    with pytest.raises(ValueError, match="homotopy"):
        ENV.make_params(homotopy="sideways")


def test_class_oracle_reads_the_side_of_most_steps_after_the_first():
    def cls(qs, valid=None):
        qs = jnp.asarray(qs, jnp.float32)[:, None]
        valid = jnp.ones(qs.shape[0], bool) if valid is None else jnp.asarray(valid)
        return int(ENV.homotopy_class(Trajectory(feature=qs, valid=valid), PARAMS)[0])

    assert cls([-0.05, 0.3, 0.3, -0.1]) == RIGHT  # Up
    assert cls([0.05, -0.3, -0.3, 0.1]) == LEFT  # Down
    assert cls([0.3]) == NOT_REACHED  # the first step does not count
    assert cls([0.0, -0.3, 0.3, 0.3], valid=[True, True, True, False]) == NOT_REACHED  # a tie
    assert ENV.class_names[RIGHT] == "Up" and ENV.class_names[LEFT] == "Down"
    # the first step is exempt from the collision oracle too
    traj = Trajectory(feature=jnp.asarray([[0.0], [0.5]]), valid=jnp.ones(2, bool))
    assert not bool(ENV.trajectory_collides(traj, PARAMS))
    traj = Trajectory(feature=jnp.asarray([[0.5], [0.1]]), valid=jnp.ones(2, bool))
    assert bool(ENV.trajectory_collides(traj, PARAMS))


def test_step_reward_is_gyms_plus_the_paper_terms():
    s = RESET(jax.random.key(1), PARAMS)
    action = jnp.full((8,), 0.5)
    nxt = STEP(s, action, PARAMS)
    qpos0, qpos1 = s.env_state.physics.qpos, nxt.env_state.physics.qpos
    cfrc = np.asarray(nxt.obs[27:])
    assert np.all(np.abs(cfrc) <= 1.0)
    base = (float(qpos1[0] - qpos0[0]) / 0.05 - 0.5 * 8 * 0.25 - 0.5e-3 * float(np.sum(cfrc ** 2)) + 1.0)
    terms, _ = ENV.task_terms(qpos1[HIP], jnp.int32(1), ENV.height_exit(qpos1[2]), PARAMS)
    assert float(nxt.reward) == pytest.approx(base + float(terms), rel=1e-5, abs=1e-4)
    assert int(nxt.env_state.t) == 1 and not bool(nxt.metrics.collided)  # step 1 is exempt


def test_contact_forces_computed_on_the_ground_and_the_zeros_option_keeps_the_layout():
    s = RESET(jax.random.key(2), PARAMS)
    for _ in range(30):  # settle onto the feet
        s = STEP(s, jnp.zeros(8), PARAMS)
    assert 0.45 < float(s.env_state.physics.qpos[2]) < 0.6
    assert np.abs(np.asarray(s.obs[27:])).max() > 0.0  # feet on the floor push back
    # the reference as it ran: the same 111 inputs, the 84 contact ones zero (traced only: no second compile)
    zeros = Ant(max_steps=20, contact_forces="zeros")
    out = jax.eval_shape(zeros.step, zeros.reset(jax.random.key(2), PARAMS), jnp.zeros(8), PARAMS)
    assert out.obs.shape == (111,) and out.reward.shape == ()


def test_leaving_the_height_band_terminates_with_the_exit_penalty():
    s = RESET(jax.random.key(3), PARAMS)
    es = s.env_state
    high = es.replace(physics=es.physics.replace(qpos=es.physics.qpos.at[2].set(1.5),
                                                 qvel=jnp.zeros_like(es.physics.qvel)))
    nxt = STEP(s.replace(env_state=high), jnp.zeros(8), PARAMS)  # still above 1.0 after 0.05 s of fall
    assert bool(nxt.terminated) and not bool(nxt.truncated) and float(nxt.reward) < -1900
    ok = STEP(s, jnp.zeros(8), PARAMS)
    assert not bool(ok.terminated)


def test_mjx_matches_native_mujoco_for_a_few_steps():
    """The same model, state and controls in native MuJoCo (float64, Euler) and in MJX: the positions agree."""
    m = mujoco.MjModel.from_xml_string(ant_xml())
    m.opt.timestep, m.opt.iterations, m.opt.ls_iterations = 0.01, ENV.iterations, ENV.ls_iterations
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP  # the env's default, written in the XML
    d = mujoco.MjData(m)
    s = RESET(jax.random.key(4), PARAMS)
    d.qpos[:] = np.asarray(s.env_state.physics.qpos, np.float64)
    d.qvel[:] = np.asarray(s.env_state.physics.qvel, np.float64)
    rng = np.random.default_rng(0)
    for _ in range(4):
        a = rng.uniform(-1, 1, 8).astype(np.float32)
        s = STEP(s, jnp.asarray(a), PARAMS)
        d.ctrl[:] = a
        for _ in range(5):
            mujoco.mj_step(m, d)
    np.testing.assert_allclose(np.asarray(s.env_state.physics.qpos), d.qpos, atol=2e-3)
