"""Navigation 1: a car drives up a 50×50 world past one square barrier (SPEC §2, ``Continuous-v0``).

Faithful to the reference ``GridworldContinuousEnv``:

* world 50 × 50, ``dt = 0.1``, time limit 150 steps; start (25, 5), heading π/2, velocity (0, 5);
* observation ``[x, y, ẋ, ẏ, θ, ω, acc]`` (raw, not normalised); action: steering ``u ∈ [−0.04, 0.04]``
  acting as a curvature (``ω' = speed·u``);
* longitudinal control by the reference PID speed controller (gains 3, 1, 6; its derivative term is
  *multiplied* by dt, sic); trapezoidal car kinematics (friction 0.06, acceleration limits ±4);
* the barrier is an axis-aligned square of traced side ``barrier_size`` centred at (25, 25), tested against
  the 3 × 2 car with the reference's **segment test** (a car edge with an endpoint inside the barrier, or
  crossing one of its edges). Like the reference it misses a barrier lying wholly inside the car (size 1);
* reward ``(y/50)(1 − 0.9^t) + h·2·(θ − π/2)·0.9^t − α·M·𝟙[collide]`` with ``h = +1`` (left) or ``−1``
  (right), ``M = 1000``; collisions never terminate; leaving the world or reaching ``y ≥ 50`` terminates.

Barrier cells: the square is split into a static ``cells_per_side × cells_per_side`` grid (default 1 cell);
cell ``k = row·G + col`` covers column ``col`` (from −x) and row ``row`` (from −y). With every cell active the
segment test against the union equals the test against the whole square. Algorithm 2 halves this grid.

Fidelity options (static, on the env object):

* ``persist_pid`` (default False): the reference never resets its PID between episodes, so its integral and
  previous error carry over (SPEC §2.1). Set True to reproduce that; clean default is a fresh PID per episode.

Float32 by default; float64 when ``jax_enable_x64`` is on (needed for 1e-4 agreement with SPEC §11).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs import geometry
from envs.core import (
    LEFT,
    NOT_REACHED,
    RIGHT,
    THROUGH,
    Environment,
    State,
    StepMetrics,
    Trajectory,
    float_dtype,
    signed_target,
)

HOMOTOPY_TARGETS = {"left": 1.0, "right": -1.0}


@struct.dataclass
class NavParams:
    """Traced task parameters of Navigation 1 (every leaf may be vmapped).

    barrier_alpha: f[]            reward-weight curriculum factor α; the penalty is ``α·collision_penalty``.
    barrier_mask: bool[N_CELLS]   which barrier cells are penalised (all False = the relaxed task).
    barrier_size: f[]             side of the barrier square (1, 3, 4, 5, 7, ...); a barrier-scale curriculum.
    homotopy: f[]                 +1 rewards passing left, −1 right (build with ``homotopy="left"|"right"``).
    collision_penalty: f[]        M, paid per colliding step (1000 in the paper).
    """

    barrier_alpha: jax.Array
    barrier_mask: jax.Array
    barrier_size: jax.Array
    homotopy: jax.Array
    collision_penalty: jax.Array


@struct.dataclass
class CarState:
    """pos f[2], vel f[2], heading f[] (never wrapped), ang_vel f[], acc f[] (last longitudinal acc)."""

    pos: jax.Array
    vel: jax.Array
    heading: jax.Array
    ang_vel: jax.Array
    acc: jax.Array


@struct.dataclass
class PIDState:
    """The reference speed controller's memory: integral f[], previous error f[], target speed f[]."""

    integral: jax.Array
    prev_error: jax.Array
    target: jax.Array


@struct.dataclass
class NavState:
    """car, pid, t: i32[] (steps taken this episode), homotopy_class: i32[1] (class so far)."""

    car: CarState
    pid: PIDState
    t: jax.Array
    homotopy_class: jax.Array


class Navigation1(Environment):
    """Static configuration of Navigation 1; see the module docstring."""

    # reference constants (SPEC §2.1)
    width = 50.0
    height = 50.0
    dt = 0.1
    friction = 0.06
    max_acc = 4.0
    pid_gains = (3.0, 1.0, 6.0)
    car_size = (3.0, 2.0)  # along the heading, across it
    barrier_center = (25.0, 25.0)
    start_pos = (25.0, 5.0)
    start_speed = 5.0
    anneal = 0.9

    obs_size = 7
    action_size = 1
    n_barriers = 1
    static_fields = ("max_steps", "action_high", "cells_per_side", "persist_pid")

    def __init__(
        self,
        max_steps: int = 150,
        steer_limit: float = 0.04,
        cells_per_side: int = 1,
        persist_pid: bool = False,
    ):
        if cells_per_side < 1:
            raise ValueError(f"cells_per_side must be >= 1, got {cells_per_side}")
        self.max_steps = int(max_steps)
        self.action_low = -float(steer_limit)
        self.action_high = float(steer_limit)
        self.cells_per_side = int(cells_per_side)
        self.n_cells = self.cells_per_side**2
        self.persist_pid = bool(persist_pid)

    # ---- params ------------------------------------------------------------------------------------------
    def default_params(self) -> NavParams:
        f = float_dtype()
        return NavParams(
            barrier_alpha=jnp.asarray(1.0, f),
            barrier_mask=jnp.ones((self.n_cells,), bool),
            barrier_size=jnp.asarray(1.0, f),
            homotopy=jnp.asarray(HOMOTOPY_TARGETS["left"], f),
            collision_penalty=jnp.asarray(1000.0, f),
        )

    def _convert_param(self, name, value):
        if name == "homotopy":
            value = signed_target(value, HOMOTOPY_TARGETS)
        host = self._host(name, value) if name == "barrier_size" else None
        if host is not None and not np.all(host > 0):
            raise ValueError(
                f"barrier_size must be > 0, got {value!r}; the relaxed task is barrier_mask all False "
                "(a zero-size barrier collides at every step in the reference, SPEC §2.2)"
            )
        return super()._convert_param(name, value)

    # ---- geometry ----------------------------------------------------------------------------------------
    def cell_boxes(self, params: NavParams) -> jax.Array:
        """``f[N_CELLS, 4]`` boxes ``(x_lo, y_lo, x_hi, y_hi)`` of the barrier cells (row-major from −y)."""
        g = self.cells_per_side
        size = params.barrier_size
        edges = jnp.arange(g + 1, dtype=size.dtype) / g * size - size / 2
        lo, hi = edges[:-1], edges[1:]
        cx, cy = self.barrier_center
        rows, cols = jnp.meshgrid(jnp.arange(g), jnp.arange(g), indexing="ij")
        rows, cols = rows.reshape(-1), cols.reshape(-1)
        return jnp.stack([cx + lo[cols], cy + lo[rows], cx + hi[cols], cy + hi[rows]], axis=-1)

    def cell_centers(self, params: NavParams) -> jax.Array:
        """``f[N_CELLS, 2]`` centres of the barrier cells."""
        boxes = self.cell_boxes(params)
        return (boxes[:, :2] + boxes[:, 2:]) / 2

    def cell_neighbors(self) -> np.ndarray:
        """``bool[N_CELLS, N_CELLS]``: 4-connectivity of the cell grid."""
        g = self.cells_per_side
        rows, cols = np.divmod(np.arange(self.n_cells), g)
        return (np.abs(rows[:, None] - rows[None]) + np.abs(cols[:, None] - cols[None])) == 1

    def car_corners(self, pos: jax.Array, heading: jax.Array) -> jax.Array:
        """``f[4, 2]`` corners of the 3 × 2 car centred at ``pos`` with the given heading, in order."""
        half_l, half_w = self.car_size[0] / 2, self.car_size[1] / 2
        along = jnp.stack([jnp.cos(heading), jnp.sin(heading)])
        across = jnp.stack([-jnp.sin(heading), jnp.cos(heading)])
        signs = jnp.asarray([[1, 1], [1, -1], [-1, -1], [-1, 1]], pos.dtype)
        return pos + signs[:, :1] * half_l * along + signs[:, 1:] * half_w * across

    def cell_hits(self, pos: jax.Array, heading: jax.Array, params: NavParams) -> jax.Array:
        """``bool[N_CELLS]``: the reference segment test of the car against each barrier cell."""
        return geometry.polygon_hits_boxes(self.car_corners(pos, heading), self.cell_boxes(params))

    # ---- dynamics ----------------------------------------------------------------------------------------
    def param_dtype(self, params) -> jnp.dtype:
        """The float dtype the episode runs in (that of the params; float64 under ``jax_enable_x64``)."""
        return params.barrier_size.dtype

    def reset(self, key: jax.Array, params: NavParams) -> State:
        f = self.param_dtype(params)
        zero = jnp.zeros((), f)
        car = CarState(
            pos=jnp.asarray(self.start_pos, f),
            vel=jnp.asarray([0.0, self.start_speed], f),
            heading=jnp.asarray(math.pi / 2, f),
            ang_vel=zero,
            acc=zero,
        )
        pid = PIDState(integral=zero, prev_error=zero, target=car.vel[1])
        nav = NavState(car=car, pid=pid, t=jnp.zeros((), jnp.int32),
                       homotopy_class=jnp.full((1,), NOT_REACHED, jnp.int32))
        obs = self._obs(car)
        return State(
            obs=obs, reward=zero, terminated=jnp.zeros((), bool), truncated=jnp.zeros((), bool),
            env_state=nav, key=key,
            metrics=StepMetrics(collided=jnp.zeros((), bool), homotopy_class=nav.homotopy_class),
            final_obs=obs,
        )

    def step(self, state: State, action: jax.Array, params: NavParams) -> State:
        nav: NavState = state.env_state
        f = params.barrier_size.dtype
        t, pid, car = self._drive(nav, action, f)

        collided = jnp.any(self.cell_hits(car.pos, car.heading, params) & params.barrier_mask)
        reward = self._reward(car, t, collided, params)

        x, y = car.pos[0], car.pos[1]
        terminated = (y >= self.height) | (y <= 0.0) | (x <= 0.0) | (x >= self.width)
        truncated = (t >= self.max_steps) & ~terminated

        homotopy_class = self._update_class(nav.homotopy_class, nav.car.pos, car.pos, params)
        nav = NavState(car=car, pid=pid, t=t, homotopy_class=homotopy_class)
        obs = self._obs(car)
        return State(
            obs=obs, reward=reward.astype(f), terminated=terminated, truncated=truncated,
            env_state=nav, key=state.key,
            metrics=StepMetrics(collided=collided, homotopy_class=homotopy_class), final_obs=obs,
        )

    def _reward(self, car: CarState, t: jax.Array, collided: jax.Array, params: NavParams) -> jax.Array:
        """SPEC §2.3: progress annealed in, homotopy preference annealed out, penalty ``α·M`` per collision."""
        decay = self.anneal ** t.astype(car.pos.dtype)
        return (
            car.pos[1] / self.height * (1.0 - decay)
            + params.homotopy * 2.0 * (car.heading - math.pi / 2) * decay
            - params.barrier_alpha * params.collision_penalty * collided
        )

    def _drive(self, nav: NavState, action: jax.Array, dtype) -> tuple[jax.Array, PIDState, CarState]:
        """The reference step order up to the physics: ``t += 1``, PID from the pre-step ẏ, clipped steering,
        one car tick. Returns ``(t, pid, car)``."""
        self.check_action(action)
        steer = jnp.clip(jnp.asarray(action, dtype)[0], self.action_low, self.action_high)
        pid, acc_cmd = self._pid(nav.pid, nav.car.vel[1])
        return nav.t + 1, pid, self._tick(nav.car, steer, acc_cmd)

    def carry_over(self, previous: NavState, fresh: NavState) -> NavState:
        if not self.persist_pid:
            return fresh
        return fresh.replace(pid=previous.pid)

    def _obs(self, car: CarState) -> jax.Array:
        return jnp.concatenate([car.pos, car.vel, jnp.stack([car.heading, car.ang_vel, car.acc])])

    def _pid(self, pid: PIDState, speed_y: jax.Array) -> tuple[PIDState, jax.Array]:
        kp, ki, kd = self.pid_gains
        error = pid.target - speed_y
        integral = pid.integral + self.dt * error
        derivative = (error - pid.prev_error) * self.dt  # sic: the reference multiplies by dt
        acc_cmd = kp * error + ki * integral + kd * derivative
        return pid.replace(integral=integral, prev_error=error), acc_cmd

    def _tick(self, car: CarState, steer: jax.Array, acc_cmd: jax.Array) -> CarState:
        """The reference's trapezoidal (mid-point) car update (SPEC §2.1)."""
        dt = self.dt
        speed = jnp.linalg.norm(car.vel)
        acc_in = jnp.clip(acc_cmd, -self.max_acc, self.max_acc)
        ang_vel = speed * steer
        acc = acc_in - self.friction * speed
        heading = car.heading + (car.ang_vel + ang_vel) * dt / 2
        new_speed = jnp.maximum(0.0, speed + (car.acc + acc) * dt / 2)
        mid_heading = (car.heading + heading) / 2
        vel = (speed + new_speed) / 2 * jnp.stack([jnp.cos(mid_heading), jnp.sin(mid_heading)])
        pos = car.pos + (car.vel + vel) * dt / 2
        return CarState(pos=pos, vel=vel, heading=heading, ang_vel=ang_vel, acc=acc)

    def _update_class(self, cls: jax.Array, prev_pos, pos, params: NavParams) -> jax.Array:
        """Set the class the first time the car's centre crosses the barrier's horizontal mid-line."""
        cx, cy = self.barrier_center
        half = params.barrier_size / 2
        crossed = (prev_pos[1] < cy) & (pos[1] >= cy)
        frac = (cy - prev_pos[1]) / jnp.where(crossed, pos[1] - prev_pos[1], 1.0)
        x_cross = prev_pos[0] + frac * (pos[0] - prev_pos[0])
        new = crossing_class(x_cross, cx - half, cx + half)
        return jnp.where((cls == NOT_REACHED) & crossed, new, cls)

    # ---- oracles -----------------------------------------------------------------------------------------
    def pose(self, state: State) -> jax.Array:
        car = state.env_state.car
        return jnp.concatenate([car.pos, car.heading[None]])

    def trajectory_collides(self, traj: Trajectory, params: NavParams, mask=None) -> jax.Array:
        mask = params.barrier_mask if mask is None else mask
        hits = jax.vmap(lambda p: self.cell_hits(p[:2], p[2], params))(traj.pose)  # [T, N_CELLS]
        return jnp.any(hits & mask[None, :] & traj.valid[:, None])

    def homotopy_class(self, traj: Trajectory, params: NavParams, mask=None) -> jax.Array:
        """Side of the active cells' bounding box at the first crossing of the box's horizontal mid-line.

        The start pose (``start_pos``) is prepended so a trajectory that crosses on its first step counts."""
        mask = jnp.ones((self.n_cells,), bool) if mask is None else mask
        return boxes_class(traj, jnp.asarray(self.start_pos, traj.pose.dtype), self.cell_boxes(params), mask)[None]


def boxes_class(traj: Trajectory, start: jax.Array, boxes: jax.Array, mask: jax.Array) -> jax.Array:
    """``i32[]``: the homotopy class of ``traj`` relative to the bounding box of the ``mask``-ed ``boxes``
    (``f[N, 4]``): LEFT/RIGHT/THROUGH at the first crossing of the box's horizontal mid-line, NOT_REACHED if it
    never crosses (or the mask is empty)."""
    big = jnp.asarray(jnp.inf, boxes.dtype)
    x_lo = jnp.min(jnp.where(mask, boxes[:, 0], big))
    y_lo = jnp.min(jnp.where(mask, boxes[:, 1], big))
    x_hi = jnp.max(jnp.where(mask, boxes[:, 2], -big))
    y_hi = jnp.max(jnp.where(mask, boxes[:, 3], -big))
    y_mid = (y_lo + y_hi) / 2
    pos = jnp.concatenate([start[None], traj.pose[:, :2]])
    valid = jnp.concatenate([jnp.ones((1,), bool), traj.valid])
    prev, nxt = pos[:-1], pos[1:]
    crossed = valid[1:] & (prev[:, 1] < y_mid) & (nxt[:, 1] >= y_mid)
    frac = (y_mid - prev[:, 1]) / jnp.where(crossed, nxt[:, 1] - prev[:, 1], 1.0)
    x_cross = prev[:, 0] + frac * (nxt[:, 0] - prev[:, 0])
    cls = crossing_class(x_cross[jnp.argmax(crossed)], x_lo, x_hi)
    return jnp.where(jnp.any(crossed) & jnp.any(mask), cls, NOT_REACHED).astype(jnp.int32)


def crossing_class(x_cross: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """LEFT if the crossing is left of ``[lo, hi]``, RIGHT if right of it, THROUGH inside."""
    return jnp.where(x_cross < lo, LEFT, jnp.where(x_cross > hi, RIGHT, THROUGH)).astype(jnp.int32)
