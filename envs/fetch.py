"""Fetch Reach around a wall, homotopy classes L / R (SPEC §5), on the contact-free arm of :mod:`envs.arm`.

The reference (``Fetch-v0``: gym's Fetch robot in mujoco-py, a mocap-welded gripper, 100 substeps of 0.002 s per
env step) reaches from a fixed start to the front face of one of two boxes, left (+y) or right (−y) of a vertical
wall capsule. Here the Fetch arm's seven joints (the asset's offsets, axes and ranges: :data:`envs.arm.FETCH_ARM`)
follow the commanded gripper target kinematically:

* **Action** ``Box(−1, 1)^3``: the gripper target moves by ``0.05·a`` (the reference's mocap delta); two damped
  least-squares steps (:meth:`envs.arm.KinematicArm.reach`) move the joints there. Not reproduced: the reference's
  ``a[3:7]`` added raw to the mocap quaternion (a QUIRK: its fixed-orientation line was commented out; here the
  gripper's orientation is free, position-only IK) and the blocked gripper ``a[7]`` (dropped).
* **Contacts are geometry.** The wall capsule (axis (1.4, 0.745, 0)–(1.4, 0.745, 2.0), radius ``0.12·scale``)
  is a physical geom in the reference: the gripper could press against it but not pass. ``wall_blocks=True``
  (default) keeps that: a target inside the wall (inflated by the gripper link's radius) is pushed radially out to
  its surface; ``"masked"`` blocks only where the wall's mask is on, so the relaxed task (mask off) lets the gripper
  through while every penalised task still blocks it. The boxes' front faces at x = 1.5 block the same way (the
  target's x is clipped to 1.5). The other links are not blocked (a swinging elbow may pass through the wall, and
  pays for it).
* **Barrier** (one cell): a link capsule within contact distance of the wall, ``dist(link, axis) ≤ r_link +
  0.12·scale`` (the reference's "any contact involving a geom named side*"). Its cost is ``−α·10`` per step (the
  reference hand-edited c ∈ {0, −1, −5, −10}: α 0, 0.1, 0.5, 1); touching does not terminate.
* **Reward** (SPEC §5.3; k = 1…12 the step, s = +1 L, −1 R): ``−(1.5 − g_x) + s·(g_y − 0.745)·0.97^(k−1) −
  α·10·𝟙[contact] + 10·𝟙[success]``, success ``1.5 − g_x ≤ 0.01 ∧ s·(g_y − 0.745) ≥ 0``; the episode terminates
  on success, truncates after 12 steps. No randomness (the reference restores one snapshot every reset).
* **Observation** (16, the reference's HER-flattened layout): gripper position (3), finger positions (2, zero:
  the gripper is blocked), gripper displacement over the last step (3; the reference's ``velp·dt``, dt = 0.2 s),
  finger velocities (2, zero), achieved goal = gripper position (3), desired goal (1.5, 0.4, 0.2) (3).
  ``time_obs=True`` appends the elapsed fraction ``t / max_steps`` (17): the reward's ``0.97^(k−1)`` and the
  12-step limit make time part of the task, so a critic that cannot see it mistakes the last steps for an
  endless stream (Pardo et al., "Time Limits in Reinforcement Learning", ICML 2018: a time limit that belongs
  to the task is observed and ends the episode; one that does not is bootstrapped). Off by default: the
  reference's layout; Table 4 turns it on and ends its episodes at the limit without a bootstrap.
* **Feature** (``f[3 + 6·S]``): the gripper position, then the S link segments' end points (what the barrier test
  reads); plots draw ``feature[:, :2]``, the gripper's top-down path.
* **Class oracle**: the side of the wall's axis (y = 0.745) where the gripper first reaches x ≥ 1.4: ``LEFT``
  (L, y > 0.745 + 0.12·scale), ``RIGHT`` (R, y < 0.745 − 0.12·scale), ``THROUGH`` in between; ``NOT_REACHED``
  before.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.arm import FETCH_ARM, KinematicArm
from envs.core import (LEFT, NOT_REACHED, RIGHT, THROUGH, NamedTargetEnv, State, StepMetrics, Trajectory,
                       float_dtype)
from envs.geometry import segment_distance

CLASS_NAMES = {NOT_REACHED: "none", LEFT: "L", RIGHT: "R", THROUGH: "through"}
HOMOTOPY_TARGETS = {"L": 1.0, "R": -1.0, "left": 1.0, "right": -1.0}
WALL_X, WALL_Y, WALL_Z = 1.4, 0.745, (0.0, 2.0)
WALL_RADIUS = 0.12
FACE_X = 1.5  # the boxes' front faces
GOAL = (1.5, 0.4, 0.2)  # the reference's fixed desired goal (box target0's centre minus 0.2 in x)
STEP = 0.05  # metres of gripper target per unit action per step
BOXES = ((1.5, 0.05, 1.9, 0.75), (1.5, 0.75, 1.9, 1.45))  # target0 (R), target1 (L) in the x–y plane


@struct.dataclass
class FetchParams:
    """Traced task parameters.

    barrier_alpha: f[] α of the wall cost. barrier_mask: bool[1] the wall. barrier_scale: f[] the wall radius
    as a fraction of 0.12. wall_penalty: f[] M (10 per step in contact). homotopy: f[] +1 L, −1 R.
    success_bonus: f[] (10)."""

    barrier_alpha: jax.Array
    barrier_mask: jax.Array
    barrier_scale: jax.Array
    wall_penalty: jax.Array
    homotopy: jax.Array
    success_bonus: jax.Array


@struct.dataclass
class FetchState:
    """q: f[7] joint angles. grip: f[3] gripper position. t: i32[] steps taken. cls: i32[1] class so far."""

    q: jax.Array
    grip: jax.Array
    t: jax.Array
    cls: jax.Array


class FetchReach(NamedTargetEnv):
    """Static configuration; ``default_params()`` is the R task (the L→R target) with the full wall cost."""

    action_size = 3
    action_low, action_high = -1.0, 1.0
    n_cells = 1
    n_barriers = 1
    class_names = CLASS_NAMES
    homotopy_targets = HOMOTOPY_TARGETS
    static_fields = ("max_steps", "wall_blocks", "ik_iters", "time_obs")

    WALL_BLOCKS = (True, False, "masked")

    def __init__(self, max_steps: int = 12, wall_blocks: bool | str = True, ik_iters: int = 2,
                 time_obs: bool = False):
        if wall_blocks not in self.WALL_BLOCKS:
            raise ValueError(f"wall_blocks must be one of {self.WALL_BLOCKS}, got {wall_blocks!r}")
        if int(max_steps) < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        if int(ik_iters) < 1:
            raise ValueError(f"ik_iters must be >= 1, got {ik_iters}")
        if not isinstance(time_obs, (bool, np.bool_)):
            raise ValueError(f"time_obs must be True or False, got {time_obs!r}")
        self.max_steps, self.wall_blocks, self.ik_iters = int(max_steps), wall_blocks, int(ik_iters)
        self.time_obs = bool(time_obs)
        self.obs_size = 16 + self.time_obs
        self.arm = KinematicArm(FETCH_ARM, ik_iters=self.ik_iters)
        self.feature_size = 3 + 6 * self.arm.n_segments
        self._grip0 = self.arm.native_ee(self.arm.q0)
        self.tool_radius = float(self.arm.link_radii[-1])

    # ---- params ------------------------------------------------------------------------------------------
    def default_params(self) -> FetchParams:
        a = lambda x: jnp.asarray(x, float_dtype())  # noqa: E731
        return FetchParams(barrier_alpha=a(1.0), barrier_mask=jnp.ones((1,), bool), barrier_scale=a(1.0),
                           wall_penalty=a(10.0), homotopy=a(-1.0), success_bonus=a(10.0))

    # ---- geometry ------------------------------------------------------------------------------------------
    def wall_radius(self, params: FetchParams) -> jax.Array:
        return WALL_RADIUS * params.barrier_scale

    def wall_distance(self, segments: jax.Array) -> jax.Array:
        """``f[S]``: each link segment's (``f[S, 2, 3]``) distance from the wall's axis."""
        dt = segments.dtype
        lo = jnp.asarray([WALL_X, WALL_Y, WALL_Z[0]], dt)
        hi = jnp.asarray([WALL_X, WALL_Y, WALL_Z[1]], dt)
        return segment_distance(segments[:, 0], segments[:, 1], lo, hi)

    def block(self, target: jax.Array, params: FetchParams) -> jax.Array:
        """The gripper target after the physical obstacles: x ≤ 1.5 (the boxes), and, with ``wall_blocks``, out
        of the wall capsule inflated by the gripper link's radius (pushed radially in the x–y plane)."""
        target = target.at[0].set(jnp.minimum(target[0], FACE_X))
        if self.wall_blocks is False:
            return target
        centre = jnp.asarray([WALL_X, WALL_Y], target.dtype)
        off = target[:2] - centre
        dist = jnp.sqrt(jnp.sum(off ** 2))
        reach = self.wall_radius(params) + self.tool_radius
        unit = jnp.where(dist > 1e-9, off / jnp.maximum(dist, 1e-9), jnp.asarray([-1.0, 0.0], target.dtype))
        inside = (dist < reach) & (target[2] <= WALL_Z[1])
        if self.wall_blocks == "masked":  # only where the wall is a barrier of the task: the relaxed task passes
            inside = inside & params.barrier_mask[0]
        return target.at[:2].set(jnp.where(inside, centre + reach * unit, target[:2]))

    def feature(self, state: State) -> jax.Array:
        """``f[3 + 6·S]``: gripper position, then the link segments' end points."""
        es: FetchState = state.env_state
        return jnp.concatenate([es.grip, self.arm.pose(es.q).segments.reshape(-1)])

    def barrier_hits(self, feature: jax.Array, params: FetchParams) -> jax.Array:
        """``bool[1]``: some link capsule touches the wall (``dist ≤ r_link + 0.12·scale``)."""
        segments = feature[3:].reshape(-1, 2, 3)
        gap = self.wall_distance(segments) - jnp.asarray(self.arm.link_radii, feature.dtype)
        return jnp.any(gap <= self.wall_radius(params))[None]

    def _side(self, y: jax.Array, params: FetchParams) -> jax.Array:
        r = self.wall_radius(params)
        return jnp.select([y > WALL_Y + r, y < WALL_Y - r], [LEFT, RIGHT], THROUGH).astype(jnp.int32)

    def homotopy_class(self, traj: Trajectory, params: FetchParams, mask=None) -> jax.Array:
        """``i32[1]``: the side where the gripper first reached x ≥ 1.4 (see the module docstring)."""
        del mask
        g = traj.feature[:, :3]
        crossed = traj.valid & (g[:, 0] >= WALL_X)
        first = jnp.argmax(crossed)
        return jnp.where(jnp.any(crossed), self._side(g[first, 1], params), NOT_REACHED).astype(jnp.int32)[None]

    # ---- dynamics ------------------------------------------------------------------------------------------
    def observe(self, grip: jax.Array, moved: jax.Array, t: jax.Array) -> jax.Array:
        """``f[obs_size]`` from the gripper position ``f[3]``, its last displacement ``f[3]`` and the step ``i32[]``."""
        z2 = jnp.zeros((2,), grip.dtype)
        parts = [grip, z2, moved, z2, grip, jnp.asarray(GOAL, grip.dtype)]
        if self.time_obs:
            parts.append((t / self.max_steps).astype(grip.dtype)[None])
        return jnp.concatenate(parts)

    def reset(self, key: jax.Array, params: FetchParams) -> State:
        del params
        f = float_dtype()
        grip = jnp.asarray(self._grip0, f)
        zero_b = jnp.zeros((), bool)
        es = FetchState(q=jnp.asarray(self.arm.q0, f), grip=grip, t=jnp.zeros((), jnp.int32),
                        cls=jnp.full((1,), NOT_REACHED, jnp.int32))
        obs = self.observe(grip, jnp.zeros((3,), f), es.t)
        return State(obs=obs, reward=jnp.zeros((), f), terminated=zero_b, truncated=zero_b, env_state=es, key=key,
                     metrics=StepMetrics(collided=zero_b, homotopy_class=es.cls), final_obs=obs)

    def step(self, state: State, action: jax.Array, params: FetchParams) -> State:
        self.check_action(action)
        es: FetchState = state.env_state
        f = state.obs.dtype
        a = jnp.clip(jnp.asarray(action, f), -1.0, 1.0)
        target = self.block(es.grip + STEP * a, params)
        q, pose = self.arm.reach(es.q, target)
        grip = pose.ee
        t = es.t + 1
        feature = jnp.concatenate([grip, pose.segments.reshape(-1)])
        hit = self.barrier_hits(feature, params)[0] & params.barrier_mask[0]
        side = params.homotopy * (grip[1] - WALL_Y)
        success = (FACE_X - grip[0] <= 0.01) & (side >= 0)
        reward = (-(FACE_X - grip[0]) + side * 0.97 ** (t - 1).astype(f)
                  - params.barrier_alpha * params.wall_penalty * hit + params.success_bonus * success)
        first_cross = (es.cls[0] == NOT_REACHED) & (grip[0] >= WALL_X)
        cls = jnp.where(first_cross, self._side(grip[1], params)[None], es.cls)
        truncated = (t >= self.max_steps) & ~success
        obs = self.observe(grip, grip - es.grip, t)
        return State(obs=obs, reward=reward.astype(f), terminated=success, truncated=truncated,
                     env_state=FetchState(q=q, grip=grip, t=t, cls=cls), key=state.key,
                     metrics=StepMetrics(collided=hit, homotopy_class=cls), final_obs=obs)
