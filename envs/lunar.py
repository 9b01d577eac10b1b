"""Lunar Lander with homotopy classes L / R and the obstacle barrier (SPEC §4), on MJX.

The reference is gym 0.17's Box2D ``LunarLander-v2`` plus the paper's homotopy and obstacle terms. Box2D has no
JAX port, so the lander is a planar MJCF model stepped by MJX (:mod:`envs.mjx_base`), written to match gym's
numbers where they matter:

* **Body**: the hull (slide x, slide z, hinge about −y so the angle is counter-clockwise as in Box2D) with gym's
  polygon mass (density 5: 4.82 kg), centroid and moment of inertia; two legs at gym's rest pose (the leg box held
  at its joint limit, 0.4 rad), each ending in a foot sphere that is the only geometry that collides (with the
  flat ground). The hull does not collide: touching the ground with it is a crash, which ends the episode — it is
  detected geometrically from gym's polygon. ``legs="spring"`` (default) hinges the legs at the hull origin with
  a stiff spring (400 N·m/rad, damping 8) at gym's rest angle: gym's legs are held at their limit by a 40 N·m
  motor that yields on a hard impact, so a fast touchdown folds them and the hull hits the ground; the spring does
  the same (a free fall from the start crashes; gym's heuristic pilot lands and comes to rest, 323 ± 10 return,
  32/32 episodes). ``legs="rigid"`` welds them to the hull: faster (2 solver iterations suffice), but a
  free fall then lands unharmed on the soft contact, which makes the task trivial — kept only as an option for
  physics benchmarks.
* **Engines**: gym's impulses (main 13, side 0.6, dispersion noise uniform ±1/30, the same application points),
  applied as forces and torques on the hull's centre of mass over the env step (``xfrc_applied``), so the
  impulse per step is gym's. 50 Hz: 2 Euler substeps of 0.01 s; Newton solver iterations / line-search steps
  2 / 4 with MuJoCo's implicit joint damping (``eulerdamp``) off: faster than 4 / 8 with ``eulerdamp`` on
  (``experiments.bench.lander_solver``; its numbers: docs/results.md, "Measurements behind design choices"; the
  setting every record before the switch was made with, still
  available as ``iterations=4, ls_iterations=8, eulerdamp=True``) with the same pilot landings at rest and
  free-fall crashes; 1 / 4 breaks the spring legs (no landing comes to rest).
* **Observation** (gym's 8 numbers): ``x_n = (x−10)/10``, ``y_n = (y − (H/4 + 0.6))/(H/2)``, ``ẋ·10/50``,
  ``ẏ·(H/2)/50``, angle, ``20·ω/50``, right-leg and left-leg ground contact (gym's ``legs[0]`` is the +x leg).
* **Reward**: the potential shaping ``Φ = −100‖(x_n, y_n)‖ − 100‖(ẋ_n, ẏ_n)‖ − 100|θ| + 10·(leg contacts)``,
  ``Φ_t − Φ_{t−1} − 0.3·main − 0.03·side``; replaced by −100 on a crash or ``|x_n| ≥ 1`` and by +100 at rest (all
  bodies slower than Box2D's sleep tolerances, 0.01 m/s and 2°/s, for 0.5 s without an engine firing); then the
  homotopy term ``−5·max(h·x_n, 0)`` (``h = +1`` for L, −1 for R) and the landing bonus +100 at rest on the pad
  (``8 < x < 12``); then the barriers.
* **Barriers** (SPEC §4.2), in the feature space ``(x_n, y_s)`` with ``y_s = (y − H/2)/(H/2)`` (screen
  coordinates, not the observation's ``y_n``): cell 0 the obstacle rectangle ``|x_n| ≤ 0.05·scale``,
  ``y_s ∈ [1/6, 1/3]`` costing ``α·100`` per step; cell 1 the walls ``|x_n| ≥ 0.9`` costing 1000 per step
  (not weighted by α, as the reference: only the relaxed task, mask all False, drops them). Neither is in the
  physics model and neither terminates.
* **Class oracle**: while the lander's centre is in the obstacle's y band, it is THROUGH if it is within the
  obstacle's x extent, else on the side of its last in-band step (LEFT = −x, RIGHT = +x); NOT_REACHED if it
  never entered the band.

Choices the reference leaves open (documented, not quirks to reproduce): **a 1000-step time limit** (the
reference's custom ids had none; its evaluation cut at 5 001 steps; gym's LunarLander-v2 uses 1000); **flat
ground** everywhere (gym's random terrain outside the pad never matters for a landing on the pad; it is not
modelled); the start is gym's: (10, H) at rest, shifted by one step of the random initial force (the reference's
calibration step then zeroes the velocity, so only that ≤ 0.08 m shift survives).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.core import LEFT, NOT_REACHED, RIGHT, THROUGH, State, StepMetrics, Trajectory, float_dtype
from envs.mjx_base import MJXEnv, PhysicsState, zeros_xfrc
from envs.spaces import Discrete

# ---- gym's constants ----------------------------------------------------------------------------------------
FPS, SCALE = 50, 30.0
W, H = 600 / SCALE, 400 / SCALE
HELIPAD_Y = H / 4
PAD_X = (W / 2 - 2.0, W / 2 + 2.0)  # chunk_x[4], chunk_x[6]
LEG_DOWN = 18 / SCALE
MAIN_POWER, SIDE_POWER = 13.0, 0.6
SIDE_AWAY, SIDE_HEIGHT = 12.0 / SCALE, 14.0 / SCALE
INITIAL_RANDOM = 1000.0
HULL = np.array([(-14, 17), (-17, 0), (-17, -10), (17, -10), (17, 0), (14, 17)], float) / SCALE
SLEEP_V, SLEEP_W, SLEEP_STEPS = 0.01, 2.0 * math.pi / 180, 25  # Box2D's sleep tolerances and 0.5 s
CLASS_NAMES = {NOT_REACHED: "none", LEFT: "L", RIGHT: "R", THROUGH: "through"}
HOMOTOPY_TARGETS = {"L": 1.0, "R": -1.0, "left": 1.0, "right": -1.0}


def _polygon_mass(vertices: np.ndarray, density: float) -> tuple[float, np.ndarray, float]:
    """Mass, centroid and moment of inertia about the centroid of a convex polygon (Box2D's formulas)."""
    area, c, inertia = 0.0, np.zeros(2), 0.0
    for i in range(len(vertices)):
        p, q = vertices[i], vertices[(i + 1) % len(vertices)]
        cross = p[0] * q[1] - p[1] * q[0]
        area += cross / 2
        c += cross / 6 * (p + q)
        inertia += cross / 12 * (p @ p + p @ q + q @ q)
    c /= area
    mass = density * area
    return mass, c, density * inertia - mass * (c @ c)


HULL_MASS, HULL_COM, HULL_INERTIA = _polygon_mass(HULL, 5.0)
LEG_MASS = 1.0 * (2 * 2 / SCALE) * (2 * 8 / SCALE)
# gym's leg at its joint limit (0.4 rad): the box centre and its foot, in the hull frame (x right, z up)
_LEG_ANGLE = 0.4
_LEG_CENTER = np.array([LEG_DOWN * math.sin(_LEG_ANGLE) + 20 / SCALE * math.cos(_LEG_ANGLE),
                        20 / SCALE * math.sin(_LEG_ANGLE) - LEG_DOWN * math.cos(_LEG_ANGLE)])
FOOT_RADIUS = 2 / SCALE
_FOOT = _LEG_CENTER + (8 / SCALE - FOOT_RADIUS) * np.array([math.sin(_LEG_ANGLE), -math.cos(_LEG_ANGLE)])


def lander_xml(leg_stiffness: float = 400.0, leg_damping: float = 8.0, friction: float = 0.15,
               eulerdamp: bool = True) -> str:
    """The planar lander's MJCF (world x right, z up; the ground plane at the pad's height)."""
    fx, fz = _FOOT
    cx, cz = _LEG_CENTER
    legs = []
    for name, s in (("right", 1.0), ("left", -1.0)):
        joint = (f'<joint name="leg_{name}" type="hinge" axis="0 -1 0" stiffness="{leg_stiffness}" '
                 f'damping="{leg_damping}" armature="0.1"/>' if leg_stiffness > 0 else "")
        legs.append(f"""
      <body name="leg_{name}">
        {joint}
        <inertial pos="{s * cx:.5f} 0 {cz:.5f}" mass="{LEG_MASS:.5f}" diaginertia="0.002 0.002 0.002"/>
        <geom name="foot_{name}" type="sphere" size="{FOOT_RADIUS:.5f}" pos="{s * fx:.5f} 0 {fz:.5f}"
              contype="1" conaffinity="1" mass="0"/>
      </body>""")
    return f"""
<mujoco model="lunar_lander">
  <option timestep="0.01" gravity="0 0 -10" integrator="Euler" iterations="2" ls_iterations="4">
    <flag warmstart="disable"{'' if eulerdamp else ' eulerdamp="disable"'}/>
  </option>
  <default><geom friction="{friction} 0.005 0.0001" solref="0.02 1" condim="3"/></default>
  <worldbody>
    <geom name="ground" type="plane" pos="{W / 2} 0 {HELIPAD_Y:.5f}" size="40 1 0.1" contype="1" conaffinity="1"/>
    <body name="hull" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="angle" type="hinge" axis="0 -1 0"/>
      <inertial pos="{HULL_COM[0]:.5f} 0 {HULL_COM[1]:.5f}" mass="{HULL_MASS:.5f}"
                diaginertia="{HULL_INERTIA:.5f} {HULL_INERTIA:.5f} {HULL_INERTIA:.5f}"/>
      <geom name="hull" type="box" size="0.56 0.1 0.45" pos="0 0 0.12" contype="0" conaffinity="0" mass="0"/>
      {''.join(legs)}
    </body>
  </worldbody>
</mujoco>"""


@struct.dataclass
class LanderParams:
    """Traced task parameters (SPEC §4.2).

    barrier_alpha: f[] α of the obstacle penalty. barrier_mask: bool[2] cell 0 the obstacle, cell 1 the walls.
    barrier_scale: f[] the obstacle's half-width factor (the size curriculum's 0.2, 0.4, 0.6, 1.0).
    half_width: f[] full half-width in x_n (0.05). band: f[2] the obstacle's y_s band (1/6, 1/3).
    obstacle_penalty: f[] M (100 per step). wall_penalty: f[] (1000 per step). wall_x: f[] (0.9).
    homotopy: f[] +1 = L, −1 = R. homotopy_weight: f[] (5). landing_bonus: f[] (100).
    """

    barrier_alpha: jax.Array
    barrier_mask: jax.Array
    barrier_scale: jax.Array
    half_width: jax.Array
    band: jax.Array
    obstacle_penalty: jax.Array
    wall_penalty: jax.Array
    wall_x: jax.Array
    homotopy: jax.Array
    homotopy_weight: jax.Array
    landing_bonus: jax.Array


@struct.dataclass
class LanderState:
    """physics: qpos/qvel (x, z, angle[, right leg, left leg]). shaping: f[] Φ of the last step. t: i32[] steps.
    still: i32[] consecutive steps below the sleep tolerances. cls: i32[] class so far. legs: f[2] contacts."""

    physics: PhysicsState
    shaping: jax.Array
    t: jax.Array
    still: jax.Array
    cls: jax.Array
    legs: jax.Array


class LunarLander(MJXEnv):
    """Static configuration; ``default_params()`` is the L-class obstacle task (α = 1, obstacle and walls)."""

    obs_size = 8
    action_size = 1  # one discrete action (see action_space)
    n_cells = 2
    n_barriers = 1
    feature_size = 2
    class_names = CLASS_NAMES
    action_low, action_high = 0.0, 3.0
    static_fields = ("max_steps", "legs", "iterations", "ls_iterations", "eulerdamp")
    homotopy_targets = HOMOTOPY_TARGETS
    #: legs -> (spring stiffness, Newton iterations, line-search steps, eulerdamp): the defaults
    LEGS = {"rigid": (0.0, 2, 4, True), "spring": (400.0, 2, 4, False)}

    def __init__(self, max_steps: int = 1000, legs: str = "spring", iterations: int | None = None,
                 ls_iterations: int | None = None, eulerdamp: bool | None = None):
        """``iterations`` / ``ls_iterations``: Newton solver iterations and line-search steps; ``eulerdamp``:
        MuJoCo's implicit joint damping in the Euler integrator; None takes the legs' default (:attr:`LEGS`).
        ``iterations=4, ls_iterations=8, eulerdamp=True`` is the slower solver the records made before the
        switch used (their name, ``LunarLander(max_steps=1000, legs='spring')``, is unchanged)."""
        if int(max_steps) < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        if legs not in self.LEGS:
            raise ValueError(f"legs must be one of {sorted(self.LEGS)}, got {legs!r}")
        for name, value in (("iterations", iterations), ("ls_iterations", ls_iterations)):
            if value is not None and int(value) < 1:
                raise ValueError(f"{name} must be >= 1 (or None for the legs' default), got {value}")
        stiffness, default_iterations, default_ls, default_damp = self.LEGS[legs]
        self.max_steps, self.legs = int(max_steps), legs
        self.iterations = default_iterations if iterations is None else int(iterations)
        self.ls_iterations = default_ls if ls_iterations is None else int(ls_iterations)
        self.eulerdamp = default_damp if eulerdamp is None else bool(eulerdamp)
        self._load(lander_xml(stiffness, eulerdamp=self.eulerdamp), timestep=1.0 / FPS / 2, n_substeps=2,
                   iterations=self.iterations, ls_iterations=self.ls_iterations)
        self._hull = self.body_id("hull")
        self._feet = (self.geom_id("foot_right"), self.geom_id("foot_left"))

    @property
    def action_space(self) -> Discrete:
        return Discrete(4)  # nop, left orientation engine, main engine, right orientation engine

    # ---- params ------------------------------------------------------------------------------------------
    def default_params(self) -> LanderParams:
        f = float_dtype()
        a = lambda x: jnp.asarray(x, f)  # noqa: E731
        return LanderParams(
            barrier_alpha=a(1.0), barrier_mask=jnp.ones((2,), bool), barrier_scale=a(1.0), half_width=a(0.05),
            band=a([1 / 6, 1 / 3]), obstacle_penalty=a(100.0), wall_penalty=a(1000.0), wall_x=a(0.9),
            homotopy=a(1.0), homotopy_weight=a(5.0), landing_bonus=a(100.0))

    # ---- observations and features ------------------------------------------------------------------------
    @staticmethod
    def observe(qpos: jax.Array, qvel: jax.Array, legs: jax.Array) -> jax.Array:
        """gym's 8-dim observation from positions ``(x, z, θ, …)``, velocities and leg contacts ``f[2]``."""
        return jnp.stack([
            (qpos[0] - W / 2) / (W / 2),
            (qpos[1] - (HELIPAD_Y + LEG_DOWN)) / (H / 2),
            qvel[0] * (W / 2) / FPS,
            qvel[1] * (H / 2) / FPS,
            qpos[2],
            20.0 * qvel[2] / FPS,
            legs[0],
            legs[1],
        ])

    @staticmethod
    def shaping(obs: jax.Array) -> jax.Array:
        return (-100 * jnp.sqrt(obs[0] ** 2 + obs[1] ** 2) - 100 * jnp.sqrt(obs[2] ** 2 + obs[3] ** 2)
                - 100 * jnp.abs(obs[4]) + 10 * obs[6] + 10 * obs[7])

    def feature(self, state: State) -> jax.Array:
        """``f[2]`` = ``(x_n, y_s)``, the barrier's screen-normalised coordinates."""
        return self.feature_of(state.env_state.physics.qpos)

    @staticmethod
    def feature_of(qpos: jax.Array) -> jax.Array:
        return jnp.stack([(qpos[0] - W / 2) / (W / 2), (qpos[1] - H / 2) / (H / 2)])

    @staticmethod
    def hull_min_height(qpos: jax.Array) -> jax.Array:
        """Lowest point of gym's hull polygon above the ground."""
        c, s = jnp.cos(qpos[2]), jnp.sin(qpos[2])
        hull = jnp.asarray(HULL, qpos.dtype)
        z = qpos[1] + s * hull[:, 0] + c * hull[:, 1]
        return jnp.min(z) - HELIPAD_Y

    # ---- barriers -----------------------------------------------------------------------------------------
    def barrier_hits(self, feature: jax.Array, params: LanderParams) -> jax.Array:
        """``bool[2]``: in the obstacle rectangle (inclusive, as the reference), in a wall."""
        x, y = feature[0], feature[1]
        hw = params.half_width * params.barrier_scale
        obstacle = (jnp.abs(x) <= hw) & (y >= params.band[0]) & (y <= params.band[1])
        walls = jnp.abs(x) >= params.wall_x
        return jnp.stack([obstacle, walls])

    def _class_step(self, cls: jax.Array, feature: jax.Array, params: LanderParams) -> jax.Array:
        x, y = feature[0], feature[1]
        in_band = (y >= params.band[0]) & (y <= params.band[1])
        through = jnp.abs(x) <= params.half_width * params.barrier_scale
        side = jnp.where(x < 0, LEFT, RIGHT)
        new = jnp.where(through | (cls == THROUGH), THROUGH, side)
        return jnp.where(in_band, new, cls).astype(jnp.int32)

    def homotopy_class(self, traj: Trajectory, params: LanderParams, mask=None) -> jax.Array:
        """``i32[1]``: the class of the obstacle the trajectory passed (see the module docstring); the obstacle's
        geometry comes from ``params`` whatever ``mask``."""
        del mask

        def body(cls, xs):
            feature, valid = xs
            return jnp.where(valid, self._class_step(cls, feature, params), cls), None

        cls, _ = jax.lax.scan(body, jnp.asarray(NOT_REACHED, jnp.int32), (traj.feature, traj.valid))
        return cls[None]

    # ---- dynamics -----------------------------------------------------------------------------------------
    def reset(self, key: jax.Array, params: LanderParams) -> State:
        f = float_dtype()
        force = jax.random.uniform(key, (2,), f, -INITIAL_RANDOM, INITIAL_RANDOM)
        mass = HULL_MASS + 2 * LEG_MASS
        dt = 1.0 / FPS
        shift = force / mass * dt * dt  # one step of the random force; the calibration step zeroes the velocity
        nq = self.mj_model.nq
        qpos = jnp.zeros((nq,), f).at[0].set(W / 2 + shift[0]).at[1].set(H + shift[1] - 10.0 * dt * dt)
        qvel = jnp.zeros((nq,), f)
        legs = jnp.zeros((2,), f)
        obs = self.observe(qpos, qvel, legs)
        feature = self.feature_of(qpos)
        env_state = LanderState(
            physics=PhysicsState(qpos=qpos, qvel=qvel), shaping=self.shaping(obs), t=jnp.zeros((), jnp.int32),
            still=jnp.zeros((), jnp.int32), cls=self._class_step(jnp.asarray(NOT_REACHED, jnp.int32), feature, params),
            legs=legs)
        zero_b = jnp.zeros((), bool)
        return State(obs=obs, reward=jnp.zeros((), f), terminated=zero_b, truncated=zero_b, env_state=env_state,
                     key=key, metrics=StepMetrics(collided=zero_b, homotopy_class=env_state.cls[None]),
                     final_obs=obs)

    def engine_impulse(self, qpos: jax.Array, action: jax.Array, dispersion: jax.Array):
        """gym's engine impulses: ``(impulse f[2], point f[2], main on, side on)`` in world (x, z)."""
        angle = qpos[2]
        tip = jnp.stack([jnp.sin(angle), jnp.cos(angle)])
        side = jnp.stack([-tip[1], tip[0]])
        pos = qpos[:2]
        main = action == 2
        side_on = (action == 1) | (action == 3)
        direction = (action - 2).astype(qpos.dtype)
        d0, d1 = dispersion[0], dispersion[1]
        # main engine
        mo = jnp.stack([tip[0] * (4 / SCALE + 2 * d0) + side[0] * d1, -tip[1] * (4 / SCALE + 2 * d0) - side[1] * d1])
        m_imp, m_pt = -mo * MAIN_POWER, pos + mo
        # orientation engines
        so = jnp.stack([tip[0] * d0 + side[0] * (3 * d1 + direction * SIDE_AWAY),
                        -tip[1] * d0 - side[1] * (3 * d1 + direction * SIDE_AWAY)])
        s_imp = -so * SIDE_POWER
        s_pt = pos + so + jnp.stack([-tip[0] * 17 / SCALE, tip[1] * SIDE_HEIGHT])
        impulse = jnp.where(main, m_imp, 0.0) + jnp.where(side_on, s_imp, 0.0)
        # torque about the hull's centre of mass: Σ (p − c) × J
        c, s = jnp.cos(angle), jnp.sin(angle)
        com = pos + jnp.stack([c * HULL_COM[0] - s * HULL_COM[1], s * HULL_COM[0] + c * HULL_COM[1]])
        cross = lambda r, j: r[0] * j[1] - r[1] * j[0]  # noqa: E731
        torque = jnp.where(main, cross(m_pt - com, m_imp), 0.0) + jnp.where(side_on, cross(s_pt - com, s_imp), 0.0)
        return impulse, torque, main, side_on

    def step(self, state: State, action: jax.Array, params: LanderParams) -> State:
        self.check_action(action)
        es: LanderState = state.env_state
        f = state.obs.dtype
        key, noise_key = jax.random.split(state.key)
        action = jnp.asarray(action, jnp.int32)
        dispersion = jax.random.uniform(noise_key, (2,), f, -1.0, 1.0) / SCALE
        impulse, torque, main, side_on = self.engine_impulse(es.physics.qpos, action, dispersion)
        # impulse over the env step -> constant force; MuJoCo's hinge about −y: torque_y = −(CCW torque)
        xfrc = zeros_xfrc(self, f).at[self._hull].set(
            jnp.stack([impulse[0], 0.0, impulse[1], 0.0, -torque, 0.0]) * FPS)
        d = self.physics(es.physics, xfrc_applied=xfrc)
        qpos, qvel = d.qpos.astype(f), d.qvel.astype(f)
        feet_z = d.geom_xpos[jnp.asarray(self._feet), 2] - FOOT_RADIUS - HELIPAD_Y
        legs = (feet_z < 0.01).astype(f)
        obs = self.observe(qpos, qvel, legs)

        # gym's reward
        shaping = self.shaping(obs)
        reward = shaping - es.shaping - 0.3 * main - 0.03 * side_on
        crashed = (self.hull_min_height(qpos) <= 0.0) | (jnp.abs(obs[0]) >= 1.0)
        slow = (jnp.max(jnp.abs(qvel[:2])) < SLEEP_V) & (jnp.max(jnp.abs(qvel[2:])) < SLEEP_W)
        still = jnp.where(slow & ~main & ~side_on, es.still + 1, 0)
        at_rest = still >= SLEEP_STEPS
        reward = jnp.where(crashed, -100.0, reward)
        reward = jnp.where(at_rest, 100.0, reward)
        # homotopy and landing terms
        x_n = obs[0]
        reward = reward - params.homotopy_weight * jnp.maximum(params.homotopy * x_n, 0.0)
        on_pad = (qpos[0] > PAD_X[0]) & (qpos[0] < PAD_X[1])
        reward = reward + jnp.where(at_rest & on_pad, params.landing_bonus, 0.0)
        # barriers
        feature = self.feature_of(qpos)
        hits = self.barrier_hits(feature, params) & params.barrier_mask
        reward = (reward - params.barrier_alpha * params.obstacle_penalty * hits[0]
                  - params.wall_penalty * hits[1])

        t = es.t + 1
        terminated = crashed | at_rest
        truncated = (t >= self.max_steps) & ~terminated
        cls = self._class_step(es.cls, feature, params)
        env_state = LanderState(physics=PhysicsState(qpos=qpos, qvel=qvel), shaping=shaping, t=t, still=still,
                                cls=cls, legs=legs)
        return State(obs=obs, reward=reward.astype(f), terminated=terminated, truncated=truncated,
                     env_state=env_state, key=key,
                     metrics=StepMetrics(collided=jnp.any(hits), homotopy_class=cls[None]), final_obs=obs)
