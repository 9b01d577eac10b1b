"""MuJoCo Ant with the hip-angle barrier, homotopy classes Down / Up (SPEC §6), on MJX.

The reference is gym's ``Ant`` (mujoco-py) with the paper's ``homotopy_ant.xml`` (gym's model with the hip ranges
widened from ±30° to ±40°) and its homotopy terms. Here the same model is stepped by MJX (:mod:`envs.mjx_base`):

* **Model**: gym's Ant (MIT, OpenAI gym) with hips ±40°: 8 hinge motors, gear 150, ctrl ±1 (MuJoCo clamps the
  control; the cost uses the action as given); timestep 0.01, 5 substeps (dt 0.05 s), 1000-step limit.
* **Observation** (``obs_size`` 111): ``qpos[2:]`` (13), ``qvel`` (14), ``clip(cfrc_ext, −1, 1)`` (14 bodies × 6).
  ``contact_forces`` picks where the last 84 come from:

  - ``"computed"`` (default, what gym's code means): MuJoCo's ``rne_postconstraint`` after the last substep;
  - ``"zeros"`` (the reference as it ran): with mujoco-py 2.0 (the reference pins 2.0.2.10) MuJoCo no longer calls
    ``mj_rnePostConstraint``, so ``cfrc_ext`` was all zeros — 84 zero inputs and no contact cost (openai/gym
    issues #1541, #1711). Cheaper: no extra pass;
  - ``"none"``: Brax's 27-dim observation (no contact dims, no contact cost).
* **Reward** (per step): ``(x' − x)/dt − 0.5‖a‖² − 0.5e-3‖clip(cfrc_ext)‖² + 1`` (gym's) plus the homotopy term:
  ``+1`` if ``h·q > 0`` else ``−1`` (``q`` the hip_1 angle, ``h = +1`` Up, ``−1`` Down); the barrier
  ``−1000·α`` when ``|q| < 0.2·scale`` after the first step (strict, the first step exempt, as the reference); and
  ``−2000`` on the terminal height exit (not weighted by α: the relaxed task keeps it, as the reference's).
* **Termination**: the state is non-finite or the torso height ``z ∉ [0.3, 1.0]`` (the reference's 0.3, not
  gym's 0.2).
* **Reset**: ``qpos0`` + U(−0.1, 0.1) per coordinate, ``qvel`` ~ N(0, 0.1²) (gym's); the root quaternion is
  renormalised (gym left it unnormalised; MuJoCo normalises it inside the step anyway).
* **Barrier** (feature space: the hip_1 angle ``q``, ``feature_size`` 1): one cell, the band ``|q| < 0.2·scale``.
  No physics is involved and touching it does not terminate. ``barrier_scale`` is the band curriculum's ratio,
  ``barrier_alpha`` the reward curriculum's.
* **Class oracle**: the side of zero the hip spends most steps on after the first step (``RIGHT`` = Up, q > 0;
  ``LEFT`` = Down, q < 0; ``class_names`` says so); ``NOT_REACHED`` before the second step.

Choices and where they differ from the reference (documented): **Euler** integration by default (MJX's RK4 is the
reference's and an option, ``integrator="rk4"``, at ~4× the cost); ``contacts="feet"`` (default) lets only the
four foot spheres touch the floor, as Brax's Ant (gym's model lets every capsule touch it: ``contacts="all"``);
Newton solver with ``iterations`` 1 and ``ls_iterations`` 4 and MuJoCo's implicit joint damping in Euler
(``eulerdamp``) **disabled**, as Brax's MJX Ant. Measured on this 2-core CPU (2 host devices, 2 × 256 envs, random
actions): 21.7 k physics env steps/s against 7.3 k with 4 / 8 and ``eulerdamp`` on (Brax's own MJX Ant in the same
run: 23.9 k). With ``eulerdamp`` on, 1 iteration is unstable from gym's ``qpos0`` (which holds the ankles outside
their 30–70° range): the joint limits do not converge and 3 of 4 reset states launched the ant above z = 1.1 under
zero action, in native MuJoCo as in MJX. With it off, 8 of 8 reset states stay below z = 0.88 and settle at
0.38–0.51 under zero action (the reference's RK4 with 100 iterations: 0.53–0.56). ``iterations`` /
``ls_iterations`` / ``eulerdamp`` are constructor options (the previous defaults were 4 / 8 / on).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from envs.core import LEFT, NOT_REACHED, RIGHT, THROUGH, State, StepMetrics, Trajectory, float_dtype
from envs.mjx_base import MJXEnv, PhysicsState

CLASS_NAMES = {NOT_REACHED: "none", LEFT: "Down", RIGHT: "Up", THROUGH: "through"}
HOMOTOPY_TARGETS = {"Up": 1.0, "Down": -1.0, "up": 1.0, "down": -1.0}
HIP = 7  # qpos index of hip_1 (front-left leg): obs[5] of the reference
LEGS = (("front_left", 1, 1, (30, 70), "-1 1 0"), ("front_right", -1, 1, (-70, -30), "1 1 0"),
        ("back", -1, -1, (-70, -30), "-1 1 0"), ("right_back", 1, -1, (30, 70), "1 1 0"))
MOTORS = ("hip_4", "ankle_4", "hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3")  # gym's actuator order


def ant_xml(hip_range: float = 40.0, contacts: str = "feet", eulerdamp: bool = False) -> str:
    """gym's Ant MJCF with hips ``±hip_range`` degrees. ``contacts``: ``"feet"`` (a sphere at each foot is the only
    geometry that touches the floor) or ``"all"`` (gym's: every body geom touches it). ``eulerdamp``: MuJoCo's
    implicit joint damping in the Euler integrator (off by default, as Brax's Ant)."""
    body_contype = 1 if contacts == "all" else 0
    legs = []
    for i, (name, sx, sy, ankle, axis) in enumerate(LEGS, start=1):
        ax, ay = 0.2 * sx, 0.2 * sy
        foot = (f'<geom name="foot_{i}" type="sphere" size="0.08" pos="{2 * ax} {2 * ay} 0" contype="1" '
                f'mass="0"/>' if contacts == "feet" else "")
        legs.append(f"""
      <body name="{name}_leg" pos="0 0 0">
        <geom name="aux_{i}_geom" fromto="0 0 0 {ax} {ay} 0" size="0.08" type="capsule"/>
        <body name="aux_{i}" pos="{ax} {ay} 0">
          <joint name="hip_{i}" axis="0 0 1" pos="0 0 0" range="{-hip_range} {hip_range}" type="hinge"/>
          <geom name="leg_{i}_geom" fromto="0 0 0 {ax} {ay} 0" size="0.08" type="capsule"/>
          <body name="ankle_{i}_body" pos="{ax} {ay} 0">
            <joint name="ankle_{i}" axis="{axis}" pos="0 0 0" range="{ankle[0]} {ankle[1]}" type="hinge"/>
            <geom name="ankle_{i}_geom" fromto="0 0 0 {2 * ax} {2 * ay} 0" size="0.08" type="capsule"/>
            {foot}
          </body>
        </body>
      </body>""")
    motors = "\n    ".join(f'<motor joint="{j}" ctrllimited="true" ctrlrange="-1 1" gear="150"/>' for j in MOTORS)
    return f"""
<mujoco model="homotopy_ant">
  <compiler angle="degree" coordinate="local" inertiafromgeom="true"/>
  <option timestep="0.01" integrator="Euler" iterations="1" ls_iterations="4">
    <flag eulerdamp="{'enable' if eulerdamp else 'disable'}"/>
  </option>
  <default>
    <joint armature="1" damping="1" limited="true"/>
    <geom contype="{body_contype}" conaffinity="0" condim="3" density="5.0" friction="1 0.5 0.5" margin="0.01"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" pos="0 0 0" size="40 40 40" contype="1" conaffinity="1" condim="3"/>
    <body name="torso" pos="0 0 0.75">
      <geom name="torso_geom" pos="0 0 0" size="0.25" type="sphere"/>
      <joint name="root" type="free" armature="0" damping="0" limited="false" margin="0.01" pos="0 0 0"/>
      {''.join(legs)}
    </body>
  </worldbody>
  <actuator>
    {motors}
  </actuator>
</mujoco>"""


@struct.dataclass
class AntParams:
    """Traced task parameters (SPEC §6.1).

    barrier_alpha: f[] α of the band penalty. barrier_mask: bool[1] the band. barrier_scale: f[] the band's
    half-width ratio (the band curriculum's 0.01, 0.1, 1). band: f[] full half-width (0.2 rad).
    band_penalty: f[] M (1000 per step). exit_penalty: f[] (2000 on the height exit). homotopy: f[] +1 Up, −1 Down.
    """

    barrier_alpha: jax.Array
    barrier_mask: jax.Array
    barrier_scale: jax.Array
    band: jax.Array
    band_penalty: jax.Array
    exit_penalty: jax.Array
    homotopy: jax.Array


@struct.dataclass
class AntState:
    """physics: qpos f[15] / qvel f[14]. t: i32[] steps. up: i32[] steps after the first with q > 0. down: i32[]
    with q < 0."""

    physics: PhysicsState
    t: jax.Array
    up: jax.Array
    down: jax.Array


def _class_of(up: jax.Array, down: jax.Array) -> jax.Array:
    return jnp.select([up > down, down > up], [RIGHT, LEFT], NOT_REACHED).astype(jnp.int32)


class Ant(MJXEnv):
    """Static configuration; ``default_params()`` is the Up task with the full band (α = 1)."""

    action_size = 8
    action_low, action_high = -1.0, 1.0
    n_cells = 1
    n_barriers = 1
    feature_size = 1
    class_names = CLASS_NAMES
    static_fields = ("max_steps", "contact_forces", "contacts", "integrator", "iterations", "ls_iterations",
                     "eulerdamp")
    homotopy_targets = HOMOTOPY_TARGETS
    CONTACT_FORCES = ("computed", "zeros", "none")
    INTEGRATORS = {"euler": mujoco.mjtIntegrator.mjINT_EULER, "rk4": mujoco.mjtIntegrator.mjINT_RK4}

    def __init__(self, max_steps: int = 1000, contact_forces: str = "computed", contacts: str = "feet",
                 integrator: str = "euler", iterations: int = 1, ls_iterations: int = 4, eulerdamp: bool = False):
        if int(max_steps) < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        if contact_forces not in self.CONTACT_FORCES:
            raise ValueError(f"contact_forces must be one of {self.CONTACT_FORCES}, got {contact_forces!r}")
        if contacts not in ("feet", "all"):
            raise ValueError(f"contacts must be 'feet' or 'all', got {contacts!r}")
        if integrator not in self.INTEGRATORS:
            raise ValueError(f"integrator must be one of {sorted(self.INTEGRATORS)}, got {integrator!r}")
        if int(iterations) < 1 or int(ls_iterations) < 1:
            raise ValueError(f"iterations and ls_iterations must be >= 1, got {iterations}, {ls_iterations}")
        self.max_steps, self.contact_forces, self.contacts = int(max_steps), contact_forces, contacts
        self.integrator = integrator
        self.iterations, self.ls_iterations, self.eulerdamp = int(iterations), int(ls_iterations), bool(eulerdamp)
        self._load(ant_xml(contacts=contacts, eulerdamp=self.eulerdamp), timestep=0.01, n_substeps=5,
                   iterations=self.iterations, ls_iterations=self.ls_iterations,
                   integrator=self.INTEGRATORS[integrator])
        nb = self.mj_model.nbody
        self.obs_size = 27 + (6 * nb if contact_forces != "none" else 0)
        self._qpos0 = np.asarray(self.mj_model.qpos0, np.float32)

    # ---- params ------------------------------------------------------------------------------------------
    def default_params(self) -> AntParams:
        a = lambda x: jnp.asarray(x, float_dtype())  # noqa: E731
        return AntParams(barrier_alpha=a(1.0), barrier_mask=jnp.ones((1,), bool), barrier_scale=a(1.0),
                         band=a(0.2), band_penalty=a(1000.0), exit_penalty=a(2000.0), homotopy=a(1.0))

    # ---- observation, features, barrier --------------------------------------------------------------------
    def observe(self, qpos: jax.Array, qvel: jax.Array, cfrc: jax.Array | None) -> jax.Array:
        """``f[obs_size]`` from ``qpos f[15]``, ``qvel f[14]`` and clipped contact forces ``f[NBODY, 6]``."""
        parts = [qpos[2:], qvel]
        if self.contact_forces != "none":
            parts.append(cfrc.reshape(-1))
        return jnp.concatenate(parts)

    def feature(self, state: State) -> jax.Array:
        """``f[1]``: the hip_1 angle ``q`` (rad)."""
        return state.env_state.physics.qpos[HIP:HIP + 1]

    def barrier_hits(self, feature: jax.Array, params: AntParams) -> jax.Array:
        """``bool[1]``: the hip angle lies strictly inside the band ``|q| < band·scale`` (the reference's test;
        its first-step exemption is the env's, not the geometry's)."""
        return (jnp.abs(feature[0]) < params.band * params.barrier_scale)[None]

    def trajectory_collides(self, traj: Trajectory, params: AntParams, mask=None) -> jax.Array:
        """``bool[]``: a valid step after the first (the first is exempt, as the reference) lies in the band."""
        mask = params.barrier_mask if mask is None else mask
        later = traj.valid & (jnp.arange(traj.valid.shape[0]) >= 1)
        return jnp.any(jax.vmap(lambda f: self.barrier_hits(f, params))(traj.feature)[:, 0] & mask[0] & later)

    def homotopy_class(self, traj: Trajectory, params: AntParams, mask=None) -> jax.Array:
        """``i32[1]``: ``RIGHT`` (Up) if the hip spent more valid steps after the first at q > 0 than at q < 0,
        ``LEFT`` (Down) if fewer, ``NOT_REACHED`` on a tie (e.g. a one-step episode)."""
        del params, mask
        q = traj.feature[:, 0]
        counted = traj.valid & (jnp.arange(q.shape[0]) >= 1)
        return _class_of(jnp.sum(counted & (q > 0)), jnp.sum(counted & (q < 0)))[None]

    @staticmethod
    def height_exit(z: jax.Array) -> jax.Array:
        """``bool[]``: the torso height left [0.3, 1.0] (the reference's bounds; gym's lower one is 0.2)."""
        return (z < 0.3) | (z > 1.0)

    def task_terms(self, q: jax.Array, t: jax.Array, exited: jax.Array, params: AntParams):
        """The paper's terms added to gym's reward at step ``t`` (1-based) with hip angle ``q``: ``(reward f[],
        in the active band bool[])`` — ±1 for the side, ``−α·M`` in the band after the first step, the exit
        penalty on a height exit."""
        hit = self.barrier_hits(q[None], params)[0] & params.barrier_mask[0] & (t > 1)
        reward = (jnp.where(params.homotopy * q > 0, 1.0, -1.0) - params.barrier_alpha * params.band_penalty * hit
                  - params.exit_penalty * exited)
        return reward, hit

    # ---- dynamics -----------------------------------------------------------------------------------------
    def reset(self, key: jax.Array, params: AntParams) -> State:
        f = float_dtype()
        kq, kv, key = jax.random.split(key, 3)
        nq, nv = self.mj_model.nq, self.mj_model.nv
        qpos = jnp.asarray(self._qpos0, f) + jax.random.uniform(kq, (nq,), f, -0.1, 0.1)
        qpos = qpos.at[3:7].set(qpos[3:7] / jnp.linalg.norm(qpos[3:7]))
        qvel = 0.1 * jax.random.normal(kv, (nv,), f)
        cfrc = jnp.zeros((self.mj_model.nbody, 6), f)
        zero_i = jnp.zeros((), jnp.int32)
        env_state = AntState(physics=PhysicsState(qpos=qpos, qvel=qvel), t=zero_i, up=zero_i, down=zero_i)
        obs = self.observe(qpos, qvel, cfrc)
        zero_b = jnp.zeros((), bool)
        return State(obs=obs, reward=jnp.zeros((), f), terminated=zero_b, truncated=zero_b, env_state=env_state,
                     key=key, metrics=StepMetrics(collided=zero_b, homotopy_class=jnp.full((1,), NOT_REACHED,
                                                                                           jnp.int32)),
                     final_obs=obs)

    def step(self, state: State, action: jax.Array, params: AntParams) -> State:
        self.check_action(action)
        es: AntState = state.env_state
        f = state.obs.dtype
        action = jnp.asarray(action, f)
        d = self.physics(es.physics, ctrl=jnp.clip(action, -1.0, 1.0))
        if self.contact_forces == "computed":
            cfrc = jnp.clip(mjx.rne_postconstraint(self.model, d)._impl.cfrc_ext, -1.0, 1.0).astype(f)
        else:
            cfrc = jnp.zeros((self.mj_model.nbody, 6), f)
        qpos, qvel = d.qpos.astype(f), d.qvel.astype(f)
        obs = self.observe(qpos, qvel, cfrc)

        forward = (qpos[0] - es.physics.qpos[0]) / self.control_dt  # the torso's x (root joint)
        reward = forward - 0.5 * jnp.sum(action ** 2) - 0.5e-3 * jnp.sum(cfrc ** 2) + 1.0
        finite = jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel))
        exited = self.height_exit(qpos[2])
        terminated = ~finite | exited
        t = es.t + 1
        q = qpos[HIP]
        homotopy, hit = self.task_terms(q, t, exited, params)
        reward = jnp.where(finite, reward + homotopy, 0.0)
        counted = t >= 2  # the oracle's steps: after the first
        up = es.up + (counted & (q > 0)).astype(jnp.int32)
        down = es.down + (counted & (q < 0)).astype(jnp.int32)
        truncated = (t >= self.max_steps) & ~terminated
        # a non-finite state is replaced by the last finite one so that nothing downstream sees NaN
        qpos = jnp.where(finite, qpos, es.physics.qpos)
        qvel = jnp.where(finite, qvel, es.physics.qvel)
        obs = jnp.where(finite, obs, state.obs)
        env_state = AntState(physics=PhysicsState(qpos=qpos, qvel=qvel), t=t, up=up, down=down)
        return State(obs=obs, reward=reward.astype(f), terminated=terminated, truncated=truncated,
                     env_state=env_state, key=state.key,
                     metrics=StepMetrics(collided=hit, homotopy_class=_class_of(up, down)[None]), final_obs=obs)
