"""Assistive Feeding (:mod:`envs.feeding`, SPEC §7): the homotopy term and its spilling overrides, the band's
geometry, the reward on a scripted approach to the mouth, the termination one step after arrival, the class oracle
and the observation's quaternions. One jitted step program is shared (the contract test covers the rollout)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs import feeding
from envs.core import LEFT, NOT_REACHED, RIGHT, THROUGH, Trajectory


@pytest.fixture(scope="module")
def env():
    return envs.make("feeding")


@pytest.fixture(scope="module")
def step(env):
    return jax.jit(env.step)


@pytest.mark.parametrize("phi, up, down", [
    (feeding.PHI0, 0.0, 0.0), (feeding.PHI0 + 0.4, 0.0, -1.5), (feeding.PHI0 - 0.4, -1.5, 0.0),
    (feeding.PHI0 + 1.0, -50.0 * (feeding.PHI0 + 1.0 - 2.143) / 0.3, -50.0 * (feeding.PHI0 + 1.0 - 2.143) / 0.3),
    (0.5, -50.0 * 0.103 / 0.3, -50.0 * 0.103 / 0.3), (3.0, -50.0, -50.0), (-0.3, -50.0, -50.0)])
def test_homotopy_term_and_spilling_overrides(env, phi, up, down):
    for cls, want in (("Up", up), ("Down", down)):
        got = float(env.homotopy_term(jnp.asarray(phi, jnp.float32), env.make_params(homotopy=cls)))
        assert got == pytest.approx(want, abs=1e-4)  # k = 3: 3·clip(∓0.4/0.8, −1, 0) = −1.5


def test_band_widens_towards_the_mouth_and_vanishes_after_arrival(env):
    p = env.default_params()
    hit = lambda d, dphi, reached=0.0: bool(env.barrier_hits(  # noqa: E731
        jnp.asarray([d, feeding.PHI0 + dphi, 0, 0, 0, reached], jnp.float32), p)[0])
    assert hit(0.05, 0.08) and not hit(0.05, 0.095)  # half-width 0.1·0.35/0.4 = 0.0875
    assert hit(0.3, 0.02) and not hit(0.3, 0.03)  # 0.025
    assert not hit(0.45, 0.0)  # empty beyond 0.4
    assert not hit(0.05, 0.0, reached=1.0)
    wide = p.replace(barrier_scale=jnp.asarray(2.0, jnp.float32))
    assert bool(env.barrier_hits(jnp.asarray([0.05, feeding.PHI0 + 0.095, 0, 0, 0, 0], jnp.float32), wide)[0])


def _feed(env, step, params, side, steps=40):
    """A scripted policy: the wrist roll to φ₀ ± 0.3 first, then damped least squares of the spoon towards the
    mouth with the roll held."""
    s = env.reset(jax.random.key(1), params)
    _, _, mouth = env.head(params.homotopy)
    jac = jax.jit(jax.jacfwd(lambda q: env.spoon(q)[0]))
    out = []
    for _ in range(steps):
        q = s.env_state.q
        j = jac(q)
        dq = j.T @ jnp.linalg.solve(j @ j.T + 0.01 * jnp.eye(3), mouth - s.env_state.spoon) / env.joint_step
        roll_error = feeding.PHI0 + 0.3 * side - s.env_state.feature[1]
        dq = jnp.where(jnp.abs(roll_error) > 0.05, 0.0, dq).at[6].add(roll_error / env.joint_step)
        s = step(s, jnp.clip(dq, -1, 1), params)
        out.append(s)
        if bool(s.done):
            break
    return out


@pytest.mark.parametrize("cls, side, code", [("Down", -1, LEFT), ("Up", 1, RIGHT)])
def test_a_scripted_approach_feeds_with_the_reward_of_spec_7_1(env, step, cls, side, code):
    params = env.make_params(homotopy=cls)
    states = _feed(env, step, params, side)
    arrived = [i for i, s in enumerate(states) if float(s.env_state.feature[0]) < feeding.REACHED]
    assert arrived, "the scripted spoon reaches the mouth"
    first = arrived[0]
    assert bool(states[-1].terminated) and len(states) == first + 2  # one step after arrival
    assert int(states[-1].metrics.homotopy_class[0]) == code
    assert not any(bool(s.metrics.collided) for s in states)
    prev = env.reset(jax.random.key(1), params).env_state.spoon
    _, _, mouth = env.head(params.homotopy)
    for i, s in enumerate(states[:first + 1]):
        es = s.env_state
        d = float(np.linalg.norm(np.asarray(mouth) - np.asarray(es.spoon)))
        assert float(es.feature[0]) == pytest.approx(d, abs=1e-5)
        np.testing.assert_allclose(s.obs[7:10], np.asarray(es.spoon) - np.asarray(mouth), atol=1e-5)
        h = float(env.homotopy_term(es.feature[1], params))
        assert h == 0.0  # the roll stays on the class side
        speed = np.linalg.norm(np.asarray(es.spoon) - np.asarray(prev)) / 0.1
        a = np.clip(np.asarray((es.q - (states[i - 1].env_state.q if i else
                                        env.reset(jax.random.key(1), params).env_state.q)) / env.joint_step), -1, 1)
        expected = -d - 0.01 * np.sum(a ** 2) - 0.25 * speed + 100.0 * (i == first)
        assert float(s.reward) == pytest.approx(expected, abs=1e-3)
        prev = es.spoon
    assert float(sum(s.reward for s in states)) > 80.0


def test_reset_noise_class_oracle_and_quaternions(env):
    p = env.default_params()
    starts = np.stack([np.asarray(env.reset(jax.random.key(k), p).env_state.spoon) for k in range(6)])
    assert np.ptp(starts, axis=0).max() > 0.01 and np.ptp(starts, axis=0).max() < 0.15  # U(±0.05) on the tool
    s = env.reset(jax.random.key(0), p)
    frame = np.asarray(env.spoon(s.env_state.q)[1], np.float64)
    want = np.zeros(4)
    mujoco.mju_mat2Quat(want, frame.reshape(-1))
    want *= np.sign(want[0])
    np.testing.assert_allclose(s.obs[3:7], want, atol=1e-5)

    def traj(rows, valid=None):
        f = jnp.asarray([[d, phi, 0, 0, 0, 0] for d, phi in rows], jnp.float32)
        return Trajectory(feature=f, valid=jnp.ones(len(rows), bool) if valid is None else jnp.asarray(valid))

    far = [(0.5, feeding.PHI0)] * 3
    assert int(env.homotopy_class(traj(far), p)[0]) == NOT_REACHED
    up = [(0.5, feeding.PHI0), (0.09, feeding.PHI0 + 0.2), (0.02, feeding.PHI0 - 0.3)]
    assert int(env.homotopy_class(traj(up), p)[0]) == RIGHT  # the first step within 0.1 decides
    down = [(0.5, feeding.PHI0), (0.08, feeding.PHI0 - 0.2), (0.02, feeding.PHI0)]
    assert int(env.homotopy_class(traj(down), p)[0]) == LEFT
    through = [(0.5, feeding.PHI0), (0.08, feeding.PHI0 + 0.01), (0.02, feeding.PHI0)]
    assert int(env.homotopy_class(traj(through), p)[0]) == THROUGH
    assert int(env.homotopy_class(traj(up, [True, False, False]), p)[0]) == NOT_REACHED
