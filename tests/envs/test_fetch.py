"""Fetch Reach around the wall (:mod:`envs.fetch`, SPEC §5): the reward terms on hand-built steps, success and
termination, the wall blocking the gripper, the contact geometry and the class oracle. One jitted step program is
shared (the contract test covers the auto-reset rollout)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import fetch
from envs.core import LEFT, NOT_REACHED, RIGHT, THROUGH, Trajectory


@pytest.fixture(scope="module")
def env():
    return envs.make("fetch")


@pytest.fixture(scope="module")
def step(env):
    return jax.jit(env.step)


def _drive(env, step, params, waypoint_y, n=12):
    """A scripted policy: sideways to ``waypoint_y`` and down to z 0.25, forward once clear of the wall."""
    s = env.reset(jax.random.key(0), params)
    out = []
    for _ in range(n):
        g = np.asarray(s.env_state.grip)
        clear = abs(g[1] - waypoint_y) < 0.08
        a = np.clip([(1.5 - g[0]) / 0.05 if clear else 0.0, (waypoint_y - g[1]) / 0.05, (0.25 - g[2]) / 0.05], -1, 1)
        s = step(s, jnp.asarray(a, jnp.float32), params)
        out.append(s)
        if bool(s.done):
            break
    return out


def test_reset_is_the_fixed_start_and_the_reference_observation_layout(env):
    s = env.reset(jax.random.key(3), env.default_params())
    again = env.reset(jax.random.key(4), env.default_params())
    np.testing.assert_array_equal(s.obs, again.obs)  # no randomness
    obs = np.asarray(s.obs)
    assert obs.shape == (16,)
    np.testing.assert_allclose(obs[:3], obs[10:13])  # achieved goal = gripper
    np.testing.assert_allclose(obs[13:], fetch.GOAL)
    assert np.all(obs[3:10] == 0)  # fingers blocked, no motion yet


@pytest.mark.parametrize("cls, side, code", [("R", -1, RIGHT), ("L", 1, LEFT)])
def test_reaching_around_the_wall_succeeds_with_the_reward_of_spec_5_3(env, step, cls, side, code):
    params = env.make_params(homotopy=cls)
    states = _drive(env, step, params, 0.745 + side * 0.25)
    last = states[-1]
    assert bool(last.terminated) and not bool(last.truncated) and len(states) < env.max_steps
    assert int(last.metrics.homotopy_class[0]) == code
    assert not any(bool(s.metrics.collided) for s in states)
    prev = env.reset(jax.random.key(0), params).env_state.grip
    for k, s in enumerate(states, start=1):  # the reward recomputed from the gripper positions
        g = np.asarray(s.env_state.grip)
        success = (1.5 - g[0] <= 0.01) and side * (g[1] - 0.745) >= 0
        expected = -(1.5 - g[0]) + side * (g[1] - 0.745) * 0.97 ** (k - 1) + 10.0 * success
        assert float(s.reward) == pytest.approx(expected, abs=1e-5)
        np.testing.assert_allclose(s.obs[5:8], g - np.asarray(prev), atol=1e-6)  # displacement over the step
        prev = g
    assert float(sum(s.reward for s in states)) > 9.0


def test_the_wall_blocks_the_gripper_and_costs_alpha_times_ten_per_contact_step(env, step):
    full = env.make_params(homotopy="R")
    half = full.replace(barrier_alpha=jnp.asarray(0.5, jnp.float32))
    relaxed = full.replace(barrier_mask=jnp.zeros((1,), bool))
    rewards = {}
    for name, p in (("full", full), ("half", half), ("relaxed", relaxed)):
        s = env.reset(jax.random.key(0), p)
        hits, rs = [], []
        for _ in range(8):  # straight at the wall
            s = step(s, jnp.asarray([1.0, 0.0, 0.0]), p)
            hits.append(bool(s.metrics.collided))
            rs.append(float(s.reward))
            g = np.asarray(s.env_state.grip)
            assert np.hypot(g[0] - fetch.WALL_X, g[1] - fetch.WALL_Y) >= fetch.WALL_RADIUS + env.tool_radius - 2e-3
        rewards[name] = (np.asarray(hits), np.asarray(rs))
    hits = rewards["full"][0]
    assert hits.any() and not rewards["relaxed"][0].any()
    np.testing.assert_array_equal(hits, rewards["half"][0])
    diff_full = rewards["relaxed"][1] - rewards["full"][1]
    np.testing.assert_allclose(diff_full, 10.0 * hits, atol=1e-4)
    np.testing.assert_allclose(rewards["relaxed"][1] - rewards["half"][1], 5.0 * hits, atol=1e-4)
    unblocked = envs.make("fetch", wall_blocks=False)
    s = unblocked.reset(jax.random.key(0), full)
    for _ in range(6):
        s = unblocked.step(s, jnp.asarray([1.0, 0.0, 0.0]), full)
    assert float(s.env_state.grip[0]) > fetch.WALL_X  # straight through
    assert int(s.metrics.homotopy_class[0]) == THROUGH


def test_barrier_geometry_and_scale(env):
    p = env.default_params()
    seg = lambda a, b: jnp.concatenate([jnp.zeros(3), jnp.asarray([a, b] * 7).reshape(-1)])  # noqa: E731
    near = seg([1.4, 0.745 - 0.17, 0.3], [1.4, 0.745 - 0.17, 0.5])  # 0.17 from the axis: > 0.12 + 0.04 … 0.06
    far = seg([1.4, 0.745 - 0.3, 0.3], [1.4, 0.745 - 0.3, 0.5])
    # every segment sits at the same place; the widest link (0.06) touches at 0.17 ≤ 0.18, the gripper's would not
    assert bool(env.barrier_hits(near, p)[0]) and not bool(env.barrier_hits(far, p)[0])
    thin = p.replace(barrier_scale=jnp.asarray(0.5, jnp.float32))
    assert not bool(env.barrier_hits(near, thin)[0])
    with pytest.raises(ValueError, match="barrier_scale"):
        env.make_params(barrier_scale=0.0)
    with pytest.raises(ValueError, match="homotopy"):
        env.make_params(homotopy="Up")


def test_class_oracle_reads_the_first_crossing_of_the_walls_x(env):
    p = env.default_params()
    pad = jnp.zeros((4, env.feature_size - 3))

    def traj(points, valid=(True,) * 4):
        return Trajectory(feature=jnp.concatenate([jnp.asarray(points, jnp.float32), pad], 1),
                          valid=jnp.asarray(valid))

    stay = [[1.2, 0.7, 0.5]] * 4
    assert int(env.homotopy_class(traj(stay), p)[0]) == NOT_REACHED
    left_then_right = [[1.2, 0.9, 0.5], [1.41, 0.9, 0.3], [1.45, 0.5, 0.3], [1.5, 0.5, 0.2]]
    assert int(env.homotopy_class(traj(left_then_right), p)[0]) == LEFT
    right = [[1.2, 0.6, 0.5], [1.3, 0.55, 0.3], [1.42, 0.5, 0.3], [1.5, 0.5, 0.2]]
    assert int(env.homotopy_class(traj(right), p)[0]) == RIGHT
    through = [[1.2, 0.75, 0.5], [1.41, 0.76, 0.3], [1.5, 0.8, 0.3], [1.5, 0.8, 0.2]]
    assert int(env.homotopy_class(traj(through), p)[0]) == THROUGH
    assert int(env.homotopy_class(traj(right, (True, True, False, False)), p)[0]) == NOT_REACHED


def test_masked_blocking_lets_only_the_relaxed_task_through():
    env = envs.make("fetch", wall_blocks="masked")
    full = env.make_params(homotopy="R")
    relaxed = full.replace(barrier_mask=jnp.zeros((1,), bool))
    ends = {}
    for name, p in (("full", full), ("relaxed", relaxed)):
        s = env.reset(jax.random.key(0), p)
        for _ in range(6):
            s = env.step(s, jnp.asarray([1.0, 0.0, 0.0]), p)
        ends[name] = float(s.env_state.grip[0])
    assert ends["relaxed"] > fetch.WALL_X > ends["full"]
    with pytest.raises(ValueError, match="wall_blocks"):
        envs.make("fetch", wall_blocks="sometimes")


def test_time_obs_appends_the_elapsed_fraction_and_changes_nothing_else():
    timed, plain = envs.make("fetch", time_obs=True), envs.make("fetch")
    p = timed.make_params(homotopy="L")
    st, sp = timed.reset(jax.random.key(0), p), plain.reset(jax.random.key(0), p)
    assert timed.obs_size == st.obs.shape[0] == 17 and plain.obs_size == 16
    assert float(st.obs[16]) == 0.0
    step_t, step_p = jax.jit(timed.step), jax.jit(plain.step)
    for k in range(1, timed.max_steps + 1):
        a = jnp.asarray([0.3, 1.0, -0.5])
        st, sp = step_t(st, a, p), step_p(sp, a, p)
        assert float(st.obs[16]) == pytest.approx(k / timed.max_steps)
        np.testing.assert_array_equal(st.obs[:16], sp.obs)
        assert float(st.reward) == float(sp.reward) and bool(st.truncated) == bool(sp.truncated)
    assert bool(st.truncated)  # the limit: the last observation reads 1
    assert "time_obs=False" in repr(plain) and "time_obs=True" in repr(timed)  # static options: in its identity
    assert plain != timed
    with pytest.raises(ValueError, match="time_obs"):
        envs.make("fetch", time_obs="yes")
