"""The contact-free kinematic arm (:mod:`envs.arm`): the pure-JAX forward kinematics agrees with native MuJoCo's
``mj_kinematics`` of the same MJCF on random configurations, the damped-least-squares reach converges, and the 3-D
segment distance agrees with a brute-force search."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.arm import FETCH_ARM, KinematicArm
from envs.geometry import segment_distance


@pytest.fixture(scope="module")
def arm():
    return KinematicArm(FETCH_ARM)


def test_forward_kinematics_matches_native_mujoco(arm):
    m = arm.mj_model
    d = mujoco.MjData(m)
    pose = jax.jit(jax.vmap(arm.pose))
    rng = np.random.default_rng(0)
    qs = rng.uniform(-2.5, 2.5, (32, arm.n_joints)).astype(np.float32)
    got = jax.device_get(pose(jnp.asarray(qs)))
    for i, q in enumerate(qs):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(got.ee[i], d.site_xpos[0], atol=2e-5)
        np.testing.assert_allclose(got.ee_mat[i], d.site_xmat[0].reshape(3, 3), atol=2e-5)
        np.testing.assert_allclose(got.anchors[i], d.xanchor, atol=2e-5)
        np.testing.assert_allclose(got.axes[i], d.xaxis, atol=2e-5)
        # every link segment is the MJCF capsule of the same name (fromto = the joint → the next joint)
        for s, (a, b) in enumerate(got.segments[i]):
            g = m.geom(f"{FETCH_ARM.joints[int(arm._seg_from[s])].name}_link").id
            axis = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
            np.testing.assert_allclose(sorted([tuple(d.geom_xpos[g] - axis), tuple(d.geom_xpos[g] + axis)]),
                                       sorted([tuple(a), tuple(b)]), atol=2e-5)


def test_the_fetch_start_is_the_references_gripper_position(arm):
    ee = np.asarray(jax.jit(arm.pose)(jnp.asarray(arm.q0)).ee)
    # the reference's dump: (1.172, 0.748, 0.559); the asset's offsets give y 0.744 (torso and head at 0)
    np.testing.assert_allclose(ee, [1.172, 0.748, 0.559], atol=5e-3)


def test_reach_converges_and_respects_joint_limits(arm):
    reach = jax.jit(arm.reach)
    q0 = jnp.asarray(arm.q0)
    start = arm.pose(q0).ee
    for delta in ([0.05, -0.05, -0.05], [-0.03, 0.05, 0.02], [0.05, 0.05, 0.05]):
        target = start + jnp.asarray(delta)
        q, pose = reach(q0, target)
        assert float(jnp.max(jnp.abs(pose.ee - target))) < 1e-3
    far = start + jnp.asarray([5.0, 0.0, 0.0])  # out of reach: the joints stay within their ranges
    q = q0
    for _ in range(20):
        q, _ = reach(q, far)
    assert np.all(np.asarray(q) >= arm.q_low - 1e-6) and np.all(np.asarray(q) <= arm.q_high + 1e-6)


def test_segment_distance_matches_a_brute_force_search():
    rng = np.random.default_rng(1)
    s = np.linspace(0.0, 1.0, 401)
    pts = rng.normal(size=(60, 4, 3))
    pts[::10, 1] = pts[::10, 0]  # a point segment
    pts[::7, 3] = pts[::7, 2] + (pts[::7, 1] - pts[::7, 0])  # parallel segments
    got = np.asarray(jax.jit(segment_distance)(*[jnp.asarray(pts[:, i]) for i in range(4)]))
    for (p1, q1, p2, q2), g in zip(pts, got):
        a, b = p1 + s[:, None] * (q1 - p1), p2 + s[:, None] * (q2 - p2)
        brute = np.min(np.linalg.norm(a[:, None] - b[None], axis=-1))
        assert brute - 1e-2 <= g <= brute + 1e-5
