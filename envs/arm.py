"""Contact-free kinematic arms on MJX: the shared module of the manipulation envs (Fetch Reach, Assistive Feeding).

MJX steps serial-chain arms with contacts or meshes far too slowly on a CPU (``docs/physics.md``), so these
arms have **no dynamics and no contacts**: a chain of hinge joints with capsule links, whose joint angles the env
sets directly. The chain is written as MJCF (:func:`arm_xml`, ``contype``/``conaffinity`` 0: the model for
viewers and for validation), and its forward kinematics is evaluated by :meth:`KinematicArm.pose`, a pure-JAX
product of the chain's fixed offsets and hinge rotations, checked against native MuJoCo's ``mj_kinematics`` on
random configurations (``tests/envs/test_arm.py``). Not MJX's ``mjx.kinematics``, which is orders of magnitude
slower on a CPU than the 7-joint product (the measurement: docs/results.md, "Measurements behind design
choices"). Barrier and success tests are geometric
(:func:`envs.geometry.segment_distance` between link segments and a barrier shape).

Control, both integrated kinematically (no forces, no lag):

* joint deltas: ``q' = clip(q + Δq)`` (:meth:`KinematicArm.clip`; the Feeding env);
* end-effector deltas: damped least squares towards a target point, ``Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ (x* − x)`` with the
  analytic hinge Jacobian ``J[:, j] = axis_j × (x − anchor_j)`` from one kinematics pass, ``ik_iters`` times
  (:meth:`KinematicArm.reach`; the Fetch env, whose reference moved a mocap body the gripper is welded to).

:class:`ArmSpec` describes a chain without rotations in the joint frames (the Fetch and PR2 arms are both
pan–lift–roll–flex–roll–flex–roll chains whose links lie along their parent's x axis at zero angles).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct


@dataclasses.dataclass(frozen=True)
class Joint:
    """A hinge joint. pos: its frame's offset from the parent joint's frame (the mount for the first); axis: the
    hinge axis in its own frame; range: (lo, hi) radians or None (unlimited); radius: the capsule radius of the
    link from this joint to the next one (or to the tool)."""

    name: str
    pos: tuple
    axis: tuple
    range: tuple | None
    radius: float


@dataclasses.dataclass(frozen=True)
class ArmSpec:
    """A serial arm. mount: world position of the first joint's parent frame. tool: the end-effector site's
    offset from the last joint's frame (the last joint's ``radius`` is that link's). q0: the initial joint
    angles. extra_tool_xml: MJCF placed in the tool body (e.g. a spoon's geoms and sites)."""

    name: str
    mount: tuple
    joints: tuple
    tool: tuple
    q0: tuple
    extra_tool_xml: str = ""

    @property
    def n_joints(self) -> int:
        return len(self.joints)


def _vec(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def arm_xml(spec: ArmSpec, world_xml: str = "") -> str:
    """MJCF of ``spec``: nested bodies with hinges, a sphere at each joint and capsule links (no contacts), a
    ``tool`` body with the site ``ee``; ``world_xml`` adds static worldbody geometry (visual only)."""
    opened, closed = [], []
    for i, j in enumerate(spec.joints):
        nxt = spec.joints[i + 1].pos if i + 1 < len(spec.joints) else spec.tool
        lim = f'limited="true" range="{_vec(j.range)}"' if j.range is not None else 'limited="false"'
        link = (f'<geom name="{j.name}_link" type="capsule" fromto="0 0 0 {_vec(nxt)}" size="{j.radius:g}"/>'
                if np.linalg.norm(nxt) > 0 else "")
        opened.append(f'<body name="{j.name}" pos="{_vec(j.pos)}"><joint name="{j.name}" type="hinge" '
                      f'axis="{_vec(j.axis)}" {lim}/><geom name="{j.name}_joint" type="sphere" '
                      f'size="{j.radius:g}"/>{link}')
        closed.append("</body>")
    tool = (f'<body name="tool" pos="{_vec(spec.tool)}"><site name="ee" pos="0 0 0" size="0.01"/>'
            f'{spec.extra_tool_xml}</body>')
    return f"""<mujoco model="{spec.name}">
  <compiler angle="radian"/>
  <default><geom contype="0" conaffinity="0" density="1000"/></default>
  <worldbody>{world_xml}
    <body name="mount" pos="{_vec(spec.mount)}">{''.join(opened)}{tool}{''.join(closed)}</body>
  </worldbody>
</mujoco>"""


@struct.dataclass
class ArmPose:
    """Forward kinematics of one configuration.

    anchors: f[J, 3] joint positions (world). axes: f[J, 3] hinge axes (world). ee: f[3] tool site position.
    ee_mat: f[3, 3] tool site orientation (columns = the site's axes in world). segments: f[S, 2, 3] the link
    capsules' end points (the arm's links for barrier tests)."""

    anchors: jax.Array
    axes: jax.Array
    ee: jax.Array
    ee_mat: jax.Array
    segments: jax.Array


class KinematicArm:
    """Static: an :class:`ArmSpec`, its MuJoCo model (``mj_model``) and the chain's constants. Pure methods of
    ``q: f[J]``."""

    def __init__(self, spec: ArmSpec, world_xml: str = "", ik_iters: int = 2, damping: float = 0.05):
        self.spec, self.ik_iters, self.damping = spec, int(ik_iters), float(damping)
        self.xml = arm_xml(spec, world_xml)
        self.mj_model = mujoco.MjModel.from_xml_string(self.xml)
        m = self.mj_model
        self.n_joints = spec.n_joints
        assert m.nq == self.n_joints, "the arm has hinges only"
        lo = np.where(m.jnt_limited.astype(bool), m.jnt_range[:, 0], -np.inf)
        hi = np.where(m.jnt_limited.astype(bool), m.jnt_range[:, 1], np.inf)
        self.q_low, self.q_high = lo.astype(np.float32), hi.astype(np.float32)
        self.q0 = np.asarray(spec.q0, np.float32)
        lengths = [np.linalg.norm(j.pos) for j in spec.joints[1:]] + [np.linalg.norm(spec.tool)]
        links = [i for i, n in enumerate(lengths) if n > 0]  # joint i -> joint i + 1 (or the tool), non-empty
        self._seg_from = np.asarray(links, np.int32)
        self.link_radii = np.asarray([spec.joints[i].radius for i in links], np.float32)  # f[S]
        self._ee_site = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ee"))

    @property
    def n_segments(self) -> int:
        return len(self._seg_from)

    def pose(self, q: jax.Array) -> ArmPose:
        """Forward kinematics (:class:`ArmPose`) at ``q: f[J]``: ``R_j = R_{j−1}·Rot(axis_j, q_j)``, ``p_j = p_{j−1}
        + R_{j−1}·pos_j`` from the mount (identity rotation), the tool at ``p_J + R_J·tool``."""
        f = q.dtype
        rot, pos = jnp.eye(3, dtype=f), jnp.asarray(self.spec.mount, f)
        anchors, axes = [], []
        for j, joint in enumerate(self.spec.joints):
            pos = pos + rot @ jnp.asarray(joint.pos, f)
            axis = rot @ jnp.asarray(joint.axis, f)
            rot = _rotation(axis, q[j]) @ rot
            anchors.append(pos)
            axes.append(axis)
        ee = pos + rot @ jnp.asarray(self.spec.tool, f)
        points = jnp.stack(anchors + [ee])  # [J + 1, 3]
        segments = jnp.stack([points[self._seg_from], points[self._seg_from + 1]], axis=1)
        return ArmPose(anchors=jnp.stack(anchors), axes=jnp.stack(axes), ee=ee, ee_mat=rot, segments=segments)

    def native_ee(self, q) -> np.ndarray:
        """The tool site position at ``q`` by native MuJoCo (host-side, no JAX call: for env construction)."""
        d = mujoco.MjData(self.mj_model)
        d.qpos[:] = q
        mujoco.mj_kinematics(self.mj_model, d)
        return np.asarray(d.site_xpos[self._ee_site], np.float32)

    def clip(self, q: jax.Array) -> jax.Array:
        """``q`` clipped to the joint ranges (unlimited joints pass)."""
        return jnp.clip(q, self.q_low, self.q_high)

    @staticmethod
    def jacobian(pose: ArmPose) -> jax.Array:
        """``f[3, J]``: d(tool position)/dq of hinge joints, ``axis_j × (ee − anchor_j)``."""
        return jnp.cross(pose.axes, pose.ee[None, :] - pose.anchors).T

    def reach(self, q: jax.Array, target: jax.Array) -> tuple[jax.Array, ArmPose]:
        """``ik_iters`` damped-least-squares steps of the tool site from ``q`` towards ``target: f[3]``, each
        clipped to the joint ranges. Returns the new ``q`` and its pose."""
        lam2 = self.damping ** 2

        def one(q, _):
            pose = self.pose(q)
            jac = self.jacobian(pose)
            err = target - pose.ee
            dq = jac.T @ jnp.linalg.solve(jac @ jac.T + lam2 * jnp.eye(3, dtype=q.dtype), err)
            return self.clip(q + dq), None

        q, _ = jax.lax.scan(one, q, None, length=self.ik_iters)
        return q, self.pose(q)


def _rotation(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """``f[3, 3]``: rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    x, y, z = axis[0], axis[1], axis[2]
    k = jnp.stack([jnp.stack([0 * x, -z, y]), jnp.stack([z, 0 * x, -x]), jnp.stack([-y, x, 0 * x])])
    return jnp.eye(3, dtype=axis.dtype) + jnp.sin(angle) * k + (1 - jnp.cos(angle)) * (k @ k)


# ---- the arms ------------------------------------------------------------------------------------------------

#: The Fetch arm as in gymnasium-robotics' ``fetch/robot.xml`` (the reference's model): the base slides at the
#: reference's (0.405, 0.48, 0) plus ``base_link`` (0.2869, 0.2641, 0), the torso lift at 0, then the seven arm
#: joints with the asset's offsets, axes and ranges, and the gripper site 0.1664 + 0.02 past the wrist roll. Link
#: radii approximate the meshes (the upper arm and forearm ≈ 6 cm, the wrist 5 cm, the gripper 4 cm).
#: q0: shoulder lift −1.128, elbow flex 1.9, wrist flex 0.955 (SPEC §5.1): the gripper at (1.172, 0.744, 0.559)
#: (the reference's dump: (1.172, 0.748, 0.559)).
FETCH_ARM = ArmSpec(
    name="fetch_arm",
    mount=(0.405 + 0.2869 - 0.0869, 0.48 + 0.2641, 0.3774),
    joints=(
        Joint("shoulder_pan", (0.1195, 0, 0.3486), (0, 0, 1), (-1.6056, 1.6056), 0.06),
        Joint("shoulder_lift", (0.117, 0, 0.06), (0, 1, 0), (-1.221, 1.518), 0.06),
        Joint("upperarm_roll", (0.219, 0, 0), (1, 0, 0), None, 0.06),
        Joint("elbow_flex", (0.133, 0, 0), (0, 1, 0), (-2.251, 2.251), 0.06),
        Joint("forearm_roll", (0.197, 0, 0), (1, 0, 0), None, 0.05),
        Joint("wrist_flex", (0.1245, 0, 0), (0, 1, 0), (-2.16, 2.16), 0.05),
        Joint("wrist_roll", (0.1385, 0, 0), (1, 0, 0), None, 0.04),
    ),
    tool=(0.1664 + 0.02, 0, 0),
    q0=(0.0, -1.128231087, 0.0, 1.9, 0.0, 0.955, 0.0),
)

#: The PR2 right arm (the reference's robot in Assistive Gym) with the PR2 URDF's offsets, axes and ranges: the
#: shoulder 0.188 m right of the torso lift link (torso at (−0.05, 0, 0.74 + 0.2 lift) from the base), the upper
#: arm 0.4 m, the forearm 0.321 m, the tool frame 0.18 m past the wrist roll. Zero-length offsets (the roll joints
#: sit at their parent's origin) make no link. q0: the upper arm down and forward, the forearm and the tool level,
#: panned right (the Feeding start: the tool at about (0.6, −0.5, 0.57)).
PR2_RIGHT_ARM = ArmSpec(
    name="pr2_right_arm",
    mount=(-0.05, 0.0, 0.94),
    joints=(
        Joint("r_shoulder_pan", (0.0, -0.188, 0.0), (0, 0, 1), (-2.285, 0.714), 0.07),
        Joint("r_shoulder_lift", (0.1, 0.0, 0.0), (0, 1, 0), (-0.524, 1.396), 0.07),
        Joint("r_upper_arm_roll", (0.0, 0.0, 0.0), (1, 0, 0), (-3.9, 0.8), 0.07),
        Joint("r_elbow_flex", (0.4, 0.0, 0.0), (0, 1, 0), (-2.321, 0.0), 0.06),
        Joint("r_forearm_roll", (0.0, 0.0, 0.0), (1, 0, 0), None, 0.06),
        Joint("r_wrist_flex", (0.321, 0.0, 0.0), (0, 1, 0), (-2.18, 0.0), 0.05),
        Joint("r_wrist_roll", (0.0, 0.0, 0.0), (1, 0, 0), None, 0.04),
    ),
    tool=(0.18, 0.0, 0.0),
    q0=(-0.5, 1.2, 0.0, -1.2, 0.0, -0.05, 0.0),
)
