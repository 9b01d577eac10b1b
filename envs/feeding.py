"""Assistive Feeding, homotopy classes Up / Down (SPEC §7), on the contact-free PR2 arm of :mod:`envs.arm`.

The reference (Assistive Gym's ``FeedingPR2Homotopy*``, PyBullet) has a PR2 bring a spoon to a seated person's mouth;
the spoon's roll on arrival is the homotopy class and a band of rolls around φ₀ = 1.3733787, widening as the
spoon nears the mouth, is the barrier. Here the scene is kinematic and written in the robot's frame:

* **Arm**: the PR2 right arm (:data:`envs.arm.PR2_RIGHT_ARM`) holding a spoon rigidly: the spoon's tip 0.1 m
  along the tool's x axis, its frame the tool's rolled by φ₀, so the start's roll is φ₀ (no side preferred).
* **Action** ``Box(−1, 1)^7``: joint deltas, ``q' = clip(q + joint_step·a)`` (``joint_step`` 0.05 rad). The
  reference moved a position-control target by up to 0.5 rad per step with gain 0.0005 and force 1, which the
  simulated arm followed only partly; a kinematic arm follows exactly, so the step is smaller (documented choice).
* **Head**: a centre at (0.95, −0.2, 0.95) (Up; the reference's human base z 0.92) or 6 cm lower (Down, z 0.86),
  tilted +15° (Up) / −15° (Down) about y; the mouth 9 cm in front of it and 6 cm down, in the head's frame.
* **Reset**: the tool solves 3 damped-least-squares steps towards the nominal start plus U(±0.05)³ (the reference's
  IK-target noise; the bowl's noise is dropped: the bowl is in no term).
* **Reward** (d = ‖mouth − spoon‖, φ the spoon's Euler roll, ``atan2(R₂₁, R₂₂)`` as PyBullet's):
  ``−d − 0.01‖a‖² − 0.25‖v_spoon‖ + 100·𝟙[d < 0.03, first time] + H + B`` with
  ``H = k·clip(s·(φ − φ₀)/0.8, −1, 0)`` (s = +1 Up, −1 Down; ``homotopy_gain`` k), overridden by −50 when
  φ ∉ (−0.197, 2.943) and by ``−50·clip(max(0.603 − φ, φ − 2.143)/0.3, 0, 1)`` when φ ∉ (0.603, 2.143) (spilling);
  ``B = −50·α`` when ``|φ − φ₀| < 0.1·scale·(0.4 − d)/0.4`` before the mouth is reached. **Dropped**: the
  reference's contact-force terms (robot and spoon force on the person: no contacts here). **One reward for every
  method**: the reference trained its baselines on ``…Down`` (k = 3) but ended Ours on ``…DownAdjust`` (k = 1), so
  their returns were not comparable (SPEC §7.3); here every method's target is k = 3 (``homotopy_gain``, traced).
* **Episode**: 200 steps; terminated one step after the spoon first reaches d < 0.03 (the reference's counter).
* **Observation** (25, the reference's layout): spoon − torso (3), spoon quaternion (4, w x y z), spoon − mouth
  (3), the 7 joint angles, head − torso (3), head quaternion (4), spoon force on the person (1, zero: no contacts).
* **Feature** ``f[6]``: (d, φ, spoon x, y, z, reached) — plots draw ``feature[:, :2]``, the roll against the
  distance, with the band; the barrier test reads (d, φ, reached).
* **Class oracle**: the side of φ₀ the roll is on when the spoon first comes within 0.1 m of the mouth: ``RIGHT``
  (Up, φ above the band), ``LEFT`` (Down, below), ``THROUGH`` inside it; ``NOT_REACHED`` before.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.arm import PR2_RIGHT_ARM, KinematicArm, _rotation
from envs.core import (LEFT, NOT_REACHED, RIGHT, THROUGH, NamedTargetEnv, State, StepMetrics, Trajectory,
                       float_dtype)

CLASS_NAMES = {NOT_REACHED: "none", LEFT: "Down", RIGHT: "Up", THROUGH: "through"}
HOMOTOPY_TARGETS = {"Up": 1.0, "Down": -1.0, "up": 1.0, "down": -1.0}
PHI0 = 1.3733787
SPOON = 0.1  # tip offset along the tool's x axis
TORSO = (-0.05, 0.0, 0.94)
HEAD = {1.0: ((0.95, -0.2, 0.95), np.deg2rad(15.0)), -1.0: ((0.95, -0.2, 0.89), np.deg2rad(-15.0))}
MOUTH_OFFSET = (-0.09, 0.0, -0.06)  # in the head's frame (the person faces −x)
START_NOISE = 0.05
NEAR = 0.1  # the class oracle's distance
REACHED = 0.03
BAND_RANGE = 0.4  # the band is empty for d ≥ 0.4


@struct.dataclass
class FeedingParams:
    """Traced task parameters.

    barrier_alpha: f[] α of the band cost. barrier_mask: bool[1] the band. barrier_scale: f[] the band's
    half-width as a fraction of 0.1 rad. band_penalty: f[] M (50). homotopy: f[] +1 Up, −1 Down (also the head
    pose). homotopy_gain: f[] k (3, the reference's target env).
    """

    barrier_alpha: jax.Array
    barrier_mask: jax.Array
    barrier_scale: jax.Array
    band_penalty: jax.Array
    homotopy: jax.Array
    homotopy_gain: jax.Array


@struct.dataclass
class FeedingState:
    """q: f[7]. spoon: f[3] tip position. feature: f[6] the last step's (d, φ, spoon, reached before it). t: i32[].
    reached: bool[] (d < 0.03 happened). done_next: bool[] (terminate at the next step). cls: i32[1] the class so
    far."""

    q: jax.Array
    spoon: jax.Array
    feature: jax.Array
    t: jax.Array
    reached: jax.Array
    done_next: jax.Array
    cls: jax.Array


def _quaternion(r: jax.Array) -> jax.Array:
    """``f[4]`` (w, x, y, z) of a rotation matrix ``f[3, 3]`` (the largest-pivot branch, selected)."""
    t = jnp.trace(r)
    cands = jnp.stack([
        jnp.stack([1 + t, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]),
        jnp.stack([r[2, 1] - r[1, 2], 1 + r[0, 0] - r[1, 1] - r[2, 2], r[0, 1] + r[1, 0], r[0, 2] + r[2, 0]]),
        jnp.stack([r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1 - r[0, 0] + r[1, 1] - r[2, 2], r[1, 2] + r[2, 1]]),
        jnp.stack([r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], 1 - r[0, 0] - r[1, 1] + r[2, 2]]),
    ])
    pivots = jnp.stack([t, r[0, 0], r[1, 1], r[2, 2]])
    q = cands[jnp.argmax(pivots)]
    q = q / jnp.linalg.norm(q)
    return q * jnp.where(q[0] < 0, -1.0, 1.0)


class Feeding(NamedTargetEnv):
    """Static configuration; ``default_params()`` is the Down task (the Up → Down target) with the full band."""

    obs_size = 25
    action_size = 7
    action_low, action_high = -1.0, 1.0
    n_cells = 1
    n_barriers = 1
    feature_size = 6
    class_names = CLASS_NAMES
    homotopy_targets = HOMOTOPY_TARGETS
    static_fields = ("max_steps", "joint_step")

    def __init__(self, max_steps: int = 200, joint_step: float = 0.05):
        if int(max_steps) < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        if not float(joint_step) > 0:
            raise ValueError(f"joint_step must be > 0, got {joint_step}")
        self.max_steps, self.joint_step = int(max_steps), float(joint_step)
        self.arm = KinematicArm(PR2_RIGHT_ARM, ik_iters=3)
        self._spoon_rot = np.asarray(_rotation(jnp.asarray([1.0, 0.0, 0.0]), jnp.asarray(PHI0)), np.float32)
        self._start_tool = self.arm.native_ee(self.arm.q0)

    # ---- params ------------------------------------------------------------------------------------------
    def default_params(self) -> FeedingParams:
        a = lambda x: jnp.asarray(x, float_dtype())  # noqa: E731
        return FeedingParams(barrier_alpha=a(1.0), barrier_mask=jnp.ones((1,), bool), barrier_scale=a(1.0),
                             band_penalty=a(50.0), homotopy=a(-1.0), homotopy_gain=a(3.0))

    # ---- scene ---------------------------------------------------------------------------------------------
    @staticmethod
    def head(homotopy: jax.Array, dtype=jnp.float32) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(head centre f[3], head rotation f[3, 3], mouth f[3]) of the Up (+1) or Down (−1) person."""
        up = homotopy > 0
        centre = jnp.where(up, jnp.asarray(HEAD[1.0][0], dtype), jnp.asarray(HEAD[-1.0][0], dtype))
        tilt = jnp.where(up, HEAD[1.0][1], HEAD[-1.0][1]).astype(dtype)
        rot = _rotation(jnp.asarray([0.0, 1.0, 0.0], dtype), tilt)
        return centre, rot, centre + rot @ jnp.asarray(MOUTH_OFFSET, dtype)

    def spoon(self, q: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(tip position f[3], spoon frame f[3, 3]) at joint angles ``q``."""
        pose = self.arm.pose(q)
        return pose.ee + SPOON * pose.ee_mat[:, 0], pose.ee_mat @ jnp.asarray(self._spoon_rot, q.dtype)

    @staticmethod
    def roll(frame: jax.Array) -> jax.Array:
        """The Euler roll ``atan2(R₂₁, R₂₂)`` of a frame (PyBullet's ``getEulerFromQuaternion``)."""
        return jnp.arctan2(frame[2, 1], frame[2, 2])

    def band(self, d: jax.Array, params: FeedingParams) -> jax.Array:
        """The band's half-width at distance ``d``: ``0.1·scale·(0.4 − d)/0.4`` (≤ 0 for d ≥ 0.4: empty)."""
        return 0.1 * params.barrier_scale * (BAND_RANGE - d) / BAND_RANGE

    def feature(self, state: State) -> jax.Array:
        """``f[6]``: (d, φ, spoon x, y, z, reached before the step) of the last step."""
        return state.env_state.feature

    @staticmethod
    def _feature(d, phi, spoon, reached) -> jax.Array:
        return jnp.concatenate([jnp.stack([d, phi]), spoon, reached.astype(d.dtype)[None]])

    def barrier_hits(self, feature: jax.Array, params: FeedingParams) -> jax.Array:
        """``bool[1]``: the roll lies in the band at that distance, before the mouth was reached."""
        d, phi, reached = feature[0], feature[1], feature[5] > 0.5
        return ((jnp.abs(phi - PHI0) < self.band(d, params)) & ~reached)[None]

    def _side(self, d, phi, params) -> jax.Array:
        w = jnp.maximum(self.band(d, params), 0.0)
        return jnp.select([phi >= PHI0 + w, phi <= PHI0 - w], [RIGHT, LEFT], THROUGH).astype(jnp.int32)

    def homotopy_class(self, traj: Trajectory, params: FeedingParams, mask=None) -> jax.Array:
        """``i32[1]``: the side of the band at the first valid step within 0.1 m of the mouth."""
        del mask
        near = traj.valid & (traj.feature[:, 0] < NEAR)
        i = jnp.argmax(near)
        side = self._side(traj.feature[i, 0], traj.feature[i, 1], params)
        return jnp.where(jnp.any(near), side, NOT_REACHED).astype(jnp.int32)[None]

    # ---- reward terms ----------------------------------------------------------------------------------------
    @staticmethod
    def homotopy_term(phi: jax.Array, params: FeedingParams) -> jax.Array:
        """H of SPEC §7.1: the side term ``k·clip(s·(φ − φ₀)/0.8, −1, 0)`` with its spilling overrides."""
        h = params.homotopy_gain * jnp.clip(params.homotopy * (phi - PHI0) / 0.8, -1.0, 0.0)
        spill = -50.0 * jnp.clip(jnp.maximum(0.603 - phi, phi - 2.143) / 0.3, 0.0, 1.0)
        h = jnp.where((phi < 0.603) | (phi > 2.143), spill, h)
        return jnp.where((phi < -0.197) | (phi > 2.943), -50.0, h)

    # ---- dynamics ------------------------------------------------------------------------------------------
    def observe(self, q, spoon, frame, homotopy) -> jax.Array:
        f = q.dtype
        torso = jnp.asarray(TORSO, f)
        centre, head_rot, mouth = self.head(homotopy, f)
        return jnp.concatenate([spoon - torso, _quaternion(frame), spoon - mouth, q, centre - torso,
                                _quaternion(head_rot), jnp.zeros((1,), f)])

    def reset(self, key: jax.Array, params: FeedingParams) -> State:
        f = float_dtype()
        noise_key, key = jax.random.split(key)
        target = jnp.asarray(self._start_tool, f) + jax.random.uniform(noise_key, (3,), f, -START_NOISE,
                                                                         START_NOISE)
        q, _ = self.arm.reach(jnp.asarray(self.arm.q0, f), target)
        spoon, frame = self.spoon(q)
        zero_b = jnp.zeros((), bool)
        _, _, mouth = self.head(params.homotopy, f)
        feature = self._feature(jnp.linalg.norm(mouth - spoon), self.roll(frame), spoon, zero_b)
        es = FeedingState(q=q, spoon=spoon, feature=feature, t=jnp.zeros((), jnp.int32), reached=zero_b,
                          done_next=zero_b,
                          cls=jnp.full((1,), NOT_REACHED, jnp.int32))
        obs = self.observe(q, spoon, frame, params.homotopy)
        return State(obs=obs, reward=jnp.zeros((), f), terminated=zero_b, truncated=zero_b, env_state=es, key=key,
                     metrics=StepMetrics(collided=zero_b, homotopy_class=es.cls), final_obs=obs)

    def step(self, state: State, action: jax.Array, params: FeedingParams) -> State:
        self.check_action(action)
        es: FeedingState = state.env_state
        f = state.obs.dtype
        a = jnp.clip(jnp.asarray(action, f), -1.0, 1.0)
        q = self.arm.clip(es.q + self.joint_step * a)
        spoon, frame = self.spoon(q)
        _, _, mouth = self.head(params.homotopy, f)
        d = jnp.linalg.norm(mouth - spoon)
        phi = self.roll(frame)
        feature = self._feature(d, phi, spoon, es.reached)
        hit = self.barrier_hits(feature, params)[0] & params.barrier_mask[0]
        arrive = (d < REACHED) & ~es.reached
        speed = jnp.linalg.norm(spoon - es.spoon) / 0.1  # env dt 0.1 s
        reward = (-d - 0.01 * jnp.sum(a ** 2) - 0.25 * speed + 100.0 * arrive + self.homotopy_term(phi, params)
                  - params.barrier_alpha * params.band_penalty * hit)
        t = es.t + 1
        near = (es.cls[0] == NOT_REACHED) & (d < NEAR)
        cls = jnp.where(near, self._side(d, phi, params)[None], es.cls)
        terminated = es.done_next
        truncated = (t >= self.max_steps) & ~terminated
        obs = self.observe(q, spoon, frame, params.homotopy)
        es = FeedingState(q=q, spoon=spoon, feature=feature, t=t, reached=es.reached | arrive,
                          done_next=es.done_next | arrive,
                          cls=cls)
        return State(obs=obs, reward=reward.astype(f), terminated=terminated, truncated=truncated, env_state=es,
                     key=state.key, metrics=StepMetrics(collided=hit, homotopy_class=cls), final_obs=obs)
