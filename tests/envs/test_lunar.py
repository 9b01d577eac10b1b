"""Lunar Lander on MJX (SPEC §4): observation and reward terms on hand-built states, engines, terminations,
barrier geometry and the class oracle. One env object (one set of compiled programs) for the whole module."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.core import LEFT, NOT_REACHED, RIGHT, THROUGH, Trajectory
from envs.lunar import FOOT_RADIUS, HELIPAD_Y, H, HULL_MASS, LEG_MASS, W, LunarLander, _FOOT
from envs.mjx_base import PhysicsState

ENV = LunarLander()
PARAMS = ENV.default_params()
STEP = jax.jit(ENV.step)
REST_Z = HELIPAD_Y - _FOOT[1] + FOOT_RADIUS  # hull height with the feet on the ground


def state_at(x, z, angle=0.0, vx=0.0, vz=0.0, w=0.0, key=0):
    """A reset state moved to a hand-built pose (``still`` and ``shaping`` recomputed)."""
    s = ENV.reset(jax.random.key(key), PARAMS)
    nq = ENV.mj_model.nq  # x, z, angle and the two leg hinges
    qpos = jnp.zeros(nq).at[:3].set(jnp.asarray([x, z, angle]))
    qvel = jnp.zeros(nq).at[:3].set(jnp.asarray([vx, vz, w]))
    legs = jnp.zeros(2)
    obs = ENV.observe(qpos, qvel, legs)
    es = s.env_state.replace(physics=PhysicsState(qpos=qpos, qvel=qvel), shaping=ENV.shaping(obs))
    return s.replace(obs=obs, env_state=es)


def test_observation_formulas_on_a_hand_built_state():
    qpos = jnp.asarray([12.0, 8.0, 0.1])
    qvel = jnp.asarray([1.0, -2.0, 0.5])
    obs = np.asarray(ENV.observe(qpos, qvel, jnp.asarray([1.0, 0.0])))
    expected = [(12 - 10) / 10, (8 - (H / 4 + 18 / 30)) / (H / 2), 1.0 * 10 / 50, -2.0 * (H / 2) / 50, 0.1,
                20 * 0.5 / 50, 1.0, 0.0]
    np.testing.assert_allclose(obs, expected, rtol=1e-6)
    phi = float(ENV.shaping(jnp.asarray(expected)))
    assert phi == pytest.approx(-100 * math.hypot(expected[0], expected[1]) - 100 * math.hypot(expected[2],
                                expected[3]) - 100 * 0.1 + 10, rel=1e-6)


def test_reset_is_gyms_start():
    s = ENV.reset(jax.random.key(3), PARAMS)
    x, z = np.asarray(s.env_state.physics.qpos[:2])
    assert abs(x - W / 2) <= 1000 / (HULL_MASS + 2 * LEG_MASS) / 2500 + 1e-6 and abs(z - H) < 0.1
    assert float(s.reward) == 0.0 and not bool(s.done)
    np.testing.assert_allclose(np.asarray(s.env_state.physics.qvel), 0.0)


def test_engines_push_the_right_way():
    s = state_at(10.0, 10.0)
    nop, left, main, right = (STEP(s, jnp.int32(a), PARAMS) for a in range(4))
    vz = lambda t: float(t.env_state.physics.qvel[1])  # noqa: E731
    vx = lambda t: float(t.env_state.physics.qvel[0])  # noqa: E731
    w = lambda t: float(t.env_state.physics.qvel[2])  # noqa: E731
    assert vz(nop) == pytest.approx(-10 / 50, abs=0.02)  # free fall for one step
    # main engine: ~13 * 4/30 N·s up on ~4.96 kg (dispersion up to ±50 %)
    assert 0.15 < vz(main) - vz(nop) < 0.6
    # orientation engines: opposite lateral pushes and opposite turns; "right" (3) pushes +x, turns clockwise
    assert vx(right) > 0 > vx(left) and w(right) < 0 < w(left)
    # reward = shaping difference − 0.3 (main) − 0.03 (side) − the L homotopy term 5·max(x_n, 0)
    phi0 = float(ENV.shaping(s.obs))
    for stepped, fuel in ((nop, 0.0), (main, 0.3), (left, 0.03), (right, 0.03)):
        x_n = float(stepped.obs[0])
        expected = float(ENV.shaping(stepped.obs)) - phi0 - fuel - 5 * max(x_n, 0.0)
        assert float(stepped.reward) == pytest.approx(expected, abs=1e-4)


def test_crash_and_out_of_bounds_terminate_with_minus_100():
    crash = STEP(state_at(10.0, HELIPAD_Y + 0.2, vz=-3.0), jnp.int32(0), PARAMS)  # hull below its legs' reach
    assert bool(crash.terminated)
    # −100 plus the L homotopy term (x_n = 0) and no barrier (outside the band)
    assert float(crash.reward) == pytest.approx(-100.0, abs=1e-4)
    out = STEP(state_at(20.3, 9.0), jnp.int32(0), PARAMS)  # |x_n| ≥ 1; also in the right wall
    assert bool(out.terminated)
    assert float(out.reward) == pytest.approx(-100.0 - 5 * 1.03 - 1000.0, abs=0.1)


def test_rest_on_the_pad_ends_with_the_bonus():
    s = state_at(9.0, REST_Z)
    for _ in range(150):
        s = STEP(s, jnp.int32(0), PARAMS)
        if bool(s.done):
            break
    assert bool(s.terminated) and np.all(np.asarray(s.obs[6:]) == 1.0)
    # +100 (at rest) + 100 (on the pad), x_n = −0.1 < 0 costs nothing in the L class
    assert float(s.reward) == pytest.approx(200.0, abs=1e-3)
    off_pad = state_at(13.0, REST_Z)
    for _ in range(150):
        off_pad = STEP(off_pad, jnp.int32(0), PARAMS)
        if bool(off_pad.done):
            break
    assert bool(off_pad.terminated)
    assert float(off_pad.reward) == pytest.approx(100.0 - 5 * 0.3, abs=1e-2)  # no pad bonus; L term at x_n 0.3


def test_homotopy_term_and_barrier_costs():
    y_band = H / 2 * (1 + 0.25)  # y_s = 0.25, inside [1/6, 1/3]
    inside = STEP(state_at(10.0, y_band, vz=0.0), jnp.int32(0), PARAMS)
    nop_outside = STEP(state_at(10.0, 11.0), jnp.int32(0), PARAMS)
    assert bool(inside.metrics.collided) and not bool(nop_outside.metrics.collided)
    # the obstacle costs α·100 per step, and α scales it
    half = PARAMS.replace(barrier_alpha=jnp.asarray(0.4))
    inside_half = STEP(state_at(10.0, y_band), jnp.int32(0), half)
    assert float(inside.reward - inside_half.reward) == pytest.approx(-60.0, abs=1e-3)
    relaxed = PARAMS.replace(barrier_mask=jnp.zeros(2, bool))
    assert not bool(STEP(state_at(10.0, y_band), jnp.int32(0), relaxed).metrics.collided)
    # homotopy: L pays 5·x_n right of the centre line, R pays 5·|x_n| left of it
    right_of_centre = state_at(14.0, 11.0)
    r_l = float(STEP(right_of_centre, jnp.int32(0), PARAMS).reward)
    r_r = float(STEP(right_of_centre, jnp.int32(0), PARAMS.replace(homotopy=jnp.asarray(-1.0))).reward)
    assert r_r - r_l == pytest.approx(5 * 0.4, abs=2e-3)


def test_barrier_geometry_and_scale():
    hits = jax.jit(ENV.barrier_hits)
    assert np.asarray(hits(jnp.asarray([0.04, 0.2]), PARAMS)).tolist() == [True, False]
    assert np.asarray(hits(jnp.asarray([0.06, 0.2]), PARAMS)).tolist() == [False, False]
    assert np.asarray(hits(jnp.asarray([0.0, 0.4]), PARAMS)).tolist() == [False, False]  # above the band
    assert np.asarray(hits(jnp.asarray([-0.95, 0.0]), PARAMS)).tolist() == [False, True]
    small = PARAMS.replace(barrier_scale=jnp.asarray(0.2))  # half-width 0.01
    assert np.asarray(hits(jnp.asarray([0.02, 0.2]), small)).tolist() == [False, False]
    with pytest.raises(ValueError, match="barrier_scale must be > 0"):
        ENV.make_params(barrier_scale=0.0)
    with pytest.raises(ValueError, match="homotopy target must be one of"):
        ENV.make_params(homotopy="up")


def _traj(xs, ys):
    feat = jnp.stack([jnp.asarray(xs, jnp.float32), jnp.asarray(ys, jnp.float32)], -1)
    return Trajectory(feature=feat, valid=jnp.ones(len(xs), bool))


def test_class_oracle_reads_the_side_of_the_obstacle():
    ys = np.linspace(0.9, -0.6, 30)  # from the start through the band to the pad
    classify = jax.jit(ENV.homotopy_class)
    collides = jax.jit(ENV.trajectory_collides)
    assert int(classify(_traj(np.full(30, -0.2), ys), PARAMS)[0]) == LEFT
    assert int(classify(_traj(np.full(30, 0.2), ys), PARAMS)[0]) == RIGHT
    through = _traj(np.full(30, 0.01), ys)
    assert int(classify(through, PARAMS)[0]) == THROUGH and bool(collides(through, PARAMS))
    assert not bool(collides(_traj(np.full(30, -0.2), ys), PARAMS))
    assert int(classify(_traj(np.full(30, 0.0), np.full(30, 0.9)), PARAMS)[0]) == NOT_REACHED
    # swerving left of a narrow (scaled) obstacle but within the full one: through the full, left of the small
    swerve = _traj(np.full(30, -0.03), ys)
    assert int(classify(swerve, PARAMS.replace(barrier_scale=jnp.asarray(0.2)))[0]) == LEFT
    assert int(classify(swerve, PARAMS)[0]) == THROUGH
    assert ENV.class_names[LEFT] == "L" and ENV.class_names[RIGHT] == "R"


def test_step_metrics_class_matches_the_oracle_on_a_rollout():
    from envs.core import run_episode

    policy = lambda obs, key: jnp.where(obs[1] > 0.9, jnp.int32(1), jnp.int32(2)) * 0  # noqa: E731  free fall
    summary, traj = jax.jit(lambda k: run_episode(ENV, policy, k, PARAMS, record=True))(jax.random.key(0))
    assert int(summary.homotopy_class[0]) == int(ENV.homotopy_class(traj, PARAMS)[0]) == THROUGH
    assert bool(summary.terminated)  # a free fall from the top crashes


def test_solver_options_reach_the_model_and_name_the_env():
    """The solver options are part of the env's identity (its repr names every static option); set options reach
    MuJoCo's model. (The schema-1 name that left the old default out: ``experiments.pipeline.runkey_v1``.)"""
    import mujoco

    assert repr(ENV) == "LunarLander(max_steps=1000, legs='spring', iterations=2, ls_iterations=4, eulerdamp=False)"
    old = LunarLander(iterations=4, ls_iterations=8, eulerdamp=True)
    assert repr(old) == "LunarLander(max_steps=1000, legs='spring', iterations=4, ls_iterations=8, eulerdamp=True)"
    assert old != ENV and hash(old) != hash(ENV)
    damp = int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    assert (old.mj_model.opt.iterations, old.mj_model.opt.ls_iterations) == (4, 8)
    assert ENV.mj_model.opt.disableflags & damp and not old.mj_model.opt.disableflags & damp
    assert (ENV.mj_model.opt.iterations, ENV.mj_model.opt.ls_iterations) == LunarLander.LEGS["spring"][1:3]
    with pytest.raises(ValueError, match="iterations must be >= 1"):
        LunarLander(iterations=0)

