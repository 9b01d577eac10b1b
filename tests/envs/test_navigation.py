"""Navigation 1 against the reference's numbers (SPEC §11) and the contract of envs.core."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import LEFT, NOT_REACHED, RIGHT, THROUGH, Trajectory

# SPEC §11: b = 1, target left, actions +0.04, +0.04, -0.04 from a fresh env.
FIRST_STEPS = [
    ([24.998752, 5.499622, -0.024962, 4.992438, 1.580796, 0.2, -0.3], 0.028999),
    ([24.992528, 5.998105, -0.099520, 4.977216, 1.600781, 0.1997, -0.271569], 0.071368),
    ([24.980104, 6.495152, -0.148953, 4.963733, 1.600810, -0.199128, -0.218173], 0.078964),
]
ZERO_STEER_RETURNS = {1: -3951.199, 3: -11951.199, 5: -15951.199, 7: -19951.199}
# float32 tolerances, measured against the float64 run: observations agree to ~1e-6, episode returns
# (91 steps of sums) to ~2e-4, the carried PID state to ~3e-6.
F32_OBS_ATOL, F32_RETURN_ATOL, F32_PID_ATOL = 1e-5, 2e-3, 2e-5

ZERO = lambda obs, key: jnp.zeros((1,), obs.dtype)  # noqa: E731


def _first_steps(env, params):
    state = env.reset(jax.random.key(0), params)
    out = []
    for a in (0.04, 0.04, -0.04):
        state = env.step(state, jnp.array([a]), params)
        out.append((np.asarray(state.obs), float(state.reward)))
    return out


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_first_three_steps_match_reference(dtype):
    with jax.enable_x64(dtype == "float64"):
        env = envs.Navigation1()
        got = _first_steps(env, env.make_params(barrier_size=1.0, homotopy="left"))
        assert got[0][0].dtype == np.dtype(dtype)
        atol = 1e-4 if dtype == "float64" else F32_OBS_ATOL + 1e-4  # reference values have 6 decimals
        for (obs, rew), (ref_obs, ref_rew) in zip(got, FIRST_STEPS):
            np.testing.assert_allclose(obs, ref_obs, atol=atol)
            assert rew == pytest.approx(ref_rew, abs=atol)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_zero_steering_returns_match_reference(dtype):
    with jax.enable_x64(dtype == "float64"):
        env = envs.Navigation1()
        sizes = jnp.asarray(list(ZERO_STEER_RETURNS), dtype=dtype)
        params = jax.vmap(lambda b: env.make_params().replace(barrier_size=b))(sizes)
        episode = jax.jit(jax.vmap(lambda p: envs.run_episode(env, ZERO, jax.random.key(0), p)[0]))
        summary = episode(params)
        atol = 1e-4 if dtype == "float64" else F32_RETURN_ATOL
        np.testing.assert_allclose(summary.ret, list(ZERO_STEER_RETURNS.values()), atol=atol)
        np.testing.assert_array_equal(summary.length, 91)
        np.testing.assert_array_equal(summary.n_collisions, [4, 12, 16, 20])
        np.testing.assert_array_equal(summary.homotopy_class[:, 0], THROUGH)


def _play(step, state, params, actions):
    """Step until the episode ends, taking ``actions`` first and zero steering after; return (state, return)."""
    ret, i = 0.0, 0
    while True:
        a = actions[i] if i < len(actions) else 0.0
        state = step(state, jnp.array([a], state.obs.dtype), params)
        ret, i = ret + float(state.reward), i + 1
        if bool(state.done):
            return state, ret


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_persisted_pid_reproduces_reference(dtype):
    with jax.enable_x64(dtype == "float64"):
        env = envs.AutoReset(envs.Navigation1(persist_pid=True))
        params = env.make_params(barrier_size=1.0)
        step = jax.jit(env.step)
        atol = 1e-4 if dtype == "float64" else F32_PID_ATOL + 1e-5
        # The vector episode, then zero steering to the end: the carried PID state (SPEC §11).
        state, _ = _play(step, env.reset(jax.random.key(0), params), params, [0.04, 0.04, -0.04])
        assert float(state.env_state.pid.integral) == pytest.approx(0.292004, abs=atol)
        assert float(state.env_state.pid.prev_error) == pytest.approx(0.003709, abs=atol)
        # Zero steering twice: the second episode starts with the carried PID state.
        state, first = _play(step, env.reset(jax.random.key(0), params), params, [])
        _, second = _play(step, state, params, [])
        ret_atol = 1e-3 if dtype == "float64" else F32_RETURN_ATOL  # reference value has 3 decimals
        assert first == pytest.approx(-3951.199, abs=ret_atol)
        assert second == pytest.approx(-3950.849, abs=ret_atol)


def test_fresh_pid_by_default():
    env = envs.AutoReset(envs.Navigation1())
    params = env.make_params()
    step = jax.jit(env.step)
    state, first = _play(step, env.reset(jax.random.key(0), params), params, [])
    assert float(state.env_state.pid.integral) == 0.0  # the new episode's controller is fresh
    _, second = _play(step, state, params, [])
    assert second == pytest.approx(first, abs=1e-3)


def test_one_program_serves_every_size_alpha_and_target():
    env = envs.Navigation1()
    traces = []

    def batched_step(states, actions, params):
        traces.append(1)  # runs once per trace (= per compilation of this jitted function)
        return jax.vmap(env.step)(states, actions, params)

    step = jax.jit(batched_step)
    for sizes, alphas, targets in [
        ([1.0, 3.0, 5.0, 7.0], [1.0, 1.0, 0.5, 0.0], ["left", "right", "left", "right"]),
        ([4.0, 7.0, 2.5, 9.0], [0.1, 0.3, 1.0, 1.0], ["right", "right", "left", "left"]),
    ]:
        params = [env.make_params(barrier_size=b, barrier_alpha=a, homotopy=h)
                  for b, a, h in zip(sizes, alphas, targets)]
        params = jax.tree.map(lambda *x: jnp.stack(x), *params)
        params = params.replace(barrier_mask=params.barrier_mask.at[2].set(False))  # one relaxed task
        states = envs.batch_reset(env, jax.random.split(jax.random.key(1), 4), params)
        out = step(states, jnp.full((4, 1), 0.01), params)
        assert out.obs.shape == (4, 7)
    assert len(traces) == 1


def test_alpha_and_mask_scale_the_penalty():
    env = envs.Navigation1()
    def ret(**kw):
        return float(envs.run_episode(env, ZERO, jax.random.key(0), env.make_params(barrier_size=3.0, **kw))[0].ret)
    full, half, relaxed = ret(), ret(barrier_alpha=0.5), ret(barrier_mask=[False])
    assert full == pytest.approx(-11951.199, abs=F32_RETURN_ATOL)
    assert half == pytest.approx(relaxed - 0.5 * 12 * 1000.0, abs=F32_RETURN_ATOL)
    assert relaxed == pytest.approx(full + 12 * 1000.0, abs=F32_RETURN_ATOL)


def test_terminates_out_of_world_and_collisions_do_not():
    env = envs.Navigation1()
    params = env.make_params(barrier_size=7.0)
    summary = envs.run_episode(env, lambda o, k: jnp.full((1,), 0.04), jax.random.key(0), params)[0]
    assert bool(summary.terminated)  # constant +0.04 leaves through x <= 0 (SPEC §2.3: 63 steps)
    assert int(summary.length) == 63
    assert float(summary.ret) == pytest.approx(26.63, abs=0.01)
    zero = envs.run_episode(env, ZERO, jax.random.key(0), params)[0]
    assert int(zero.n_collisions) == 20 and int(zero.length) == 91  # drove through, kept going


def test_truncation_is_separate_from_termination():
    env = envs.Navigation1(max_steps=10)
    params = env.make_params()
    state = env.reset(jax.random.key(0), params)
    for _ in range(10):
        state = env.step(state, jnp.zeros(1), params)
    assert bool(state.truncated) and not bool(state.terminated)


def test_same_key_same_trajectory():
    env = envs.AutoReset(envs.Navigation1())
    params = env.make_params(barrier_size=5.0)
    policy = lambda obs, key: jax.random.uniform(key, (obs.shape[0], 1), minval=-0.04, maxval=0.04)  # noqa: E731
    run = jax.jit(lambda key: envs.rollout(
        env, policy, envs.batch_reset(env, jax.random.split(key, 8), params), params, key, 200)[1])
    a, b = run(jax.random.key(3)), run(jax.random.key(3))
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(a.reward, b.reward)
    assert a.obs.shape == (200, 8, 7)
    assert bool(jnp.any(a.done))  # episodes ended and were auto-reset inside the rollout
    c = run(jax.random.key(4))
    assert not np.array_equal(a.obs, c.obs)


# ---- oracles on hand-made trajectories ----------------------------------------------------------------------

def _line(xs, ys, heading=np.pi / 2):
    pose = np.stack([xs, ys, np.full_like(xs, heading)], -1)
    return Trajectory(feature=jnp.asarray(pose, jnp.float32), valid=jnp.ones(len(xs), bool))


def _detour(x_mid):
    """Up the middle, swing to x_mid around y = 25, back to the middle, up to the top."""
    ys = np.linspace(5.0, 49.0, 89)
    xs = 25.0 + (x_mid - 25.0) * np.exp(-(((ys - 25.0) / 6.0) ** 2))
    return _line(xs, ys)


@pytest.fixture(scope="module")
def oracles():
    env = envs.Navigation1(cells_per_side=2)
    return env, jax.jit(env.trajectory_collides), jax.jit(env.homotopy_class)


def test_oracles_straight_through(oracles):
    env, collides, cls = oracles
    params = env.make_params(barrier_size=7.0)
    traj = _line(np.full(89, 25.0), np.linspace(5.0, 49.0, 89))
    assert bool(collides(traj, params, params.barrier_mask))
    assert int(cls(traj, params, params.barrier_mask)[0]) == THROUGH
    # Sub-masks: the two cells left of centre (column 0) are still hit by a car at x = 25 (2 wide).
    assert bool(collides(traj, params, jnp.asarray([True, False, True, False])))


@pytest.mark.parametrize("side,x_mid,code", [("left", 10.0, LEFT), ("right", 40.0, RIGHT)])
def test_oracles_around(oracles, side, x_mid, code):
    env, collides, cls = oracles
    params = env.make_params(barrier_size=7.0)
    traj = _detour(x_mid)
    assert not bool(collides(traj, params, params.barrier_mask))
    assert int(cls(traj, params, params.barrier_mask)[0]) == code
    # Relative to the half of the barrier on the other side the class is the same...
    other = jnp.asarray([False, True, False, True]) if side == "left" else jnp.asarray([True, False, True, False])
    assert int(cls(traj, params, other)[0]) == code


def test_oracle_sub_mask_separates(oracles):
    """A trajectory through the right half of the barrier passes *right* of its left half."""
    env, collides, cls = oracles
    params = env.make_params(barrier_size=7.0)
    traj = _detour(27.0)  # the car (centre 27) overlaps the right column only around y = 25
    left_half, right_half = jnp.asarray([True, False, True, False]), jnp.asarray([False, True, False, True])
    assert int(cls(traj, params, left_half)[0]) == RIGHT
    assert int(cls(traj, params, right_half)[0]) == THROUGH
    assert bool(collides(traj, params, right_half))


def test_oracle_not_reached(oracles):
    env, _, cls = oracles
    params = env.make_params(barrier_size=7.0)
    assert int(cls(_line(np.full(10, 25.0), np.linspace(5.0, 10.0, 10)), params, params.barrier_mask)[0]) == NOT_REACHED


def test_step_metrics_track_class():
    env = envs.Navigation1()
    params = env.make_params(barrier_size=3.0)
    for policy, code in [(ZERO, THROUGH)]:
        summary, traj = envs.run_episode(env, policy, jax.random.key(0), params, record=True)
        assert int(summary.homotopy_class[0]) == code
        assert int(env.homotopy_class(traj, params)[0]) == code


# ---- bad input ----------------------------------------------------------------------------------------------

def test_bad_inputs_raise_clear_errors():
    env = envs.Navigation1()
    with pytest.raises(ValueError, match="barier_size"):
        env.make_params(barier_size=3.0)
    with pytest.raises(ValueError, match=r"barrier_mask.*shape \(1,\).*\(4,\)"):
        env.make_params(barrier_mask=[True] * 4)
    with pytest.raises(ValueError, match="'up'"):
        env.make_params(homotopy="up")
    with pytest.raises(ValueError, match="0.5"):
        env.make_params(homotopy=0.5)
    with pytest.raises(ValueError, match="relaxed task"):
        env.make_params(barrier_size=0.0)
    params = env.make_params()
    state = env.reset(jax.random.key(0), params)
    with pytest.raises(ValueError, match=r"action must have shape \(1,\), got \(2,\)"):
        env.step(state, jnp.zeros(2), params)
    with pytest.raises(ValueError, match="unknown environment"):
        envs.make("nav9")
