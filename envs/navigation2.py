"""Navigation 2: four homotopy classes LL/LR/RL/RR around two central barriers (SPEC §3).

Same car, PID and tick as Navigation 1, with a 50 × 100 world, a 300-step limit and steering ``±0.1``. Buildings:

* the **lower** barrier B₁ centred (25, 30) and the **upper** barrier B₂ centred (25, 60), each 4 high and of
  traced width ``barrier_scale = (lower, upper)`` (9 = full; width 0 removes a barrier, as the reference's
  "added only if its width is > 0");
* two side walls x ∈ [0, 4] and x ∈ [46, 50], y ∈ [0, 60] — not part of the barrier set ``S_b``: they cost
  ``wall_penalty`` in every stage;
* the goal: a circle of radius 5 at (25, 100); ``d = max(0, ‖p − (25, 100)‖ − 5)``, normalised by 95.

The class is traced: ``homotopy = (lower side, upper side)`` with +1 = left, −1 = right (LL = (+1, +1); the
first letter is the side of the lower barrier). LL/RR and LR/RL use the reference's two different rewards
(SPEC §3.2, §3.3): scale-1 terms and flat +500 checkpoints for LL/RR, scale-5 terms, zone shaping and exponential
± checkpoints for LR/RL; both add the goal bonus (paid at most twice) and −100 000 per step with |Δθ| > 1.5.

Barrier penalty: ``α·M`` per step on an active cell of a central barrier plus ``wall_penalty`` on a wall.
Reference bugs as options (SPEC §3.4), all through traced params so they cost nothing: its reward-weight envs
charge walls 0 (``wall_penalty=0``) and drop the goal bonus for RLL/RRR (``goal_bonus=0``); its RL accumulates
a cost per overlapping building, which cannot differ here since the car never overlaps two buildings at once.
The clean defaults charge walls fully and keep the bonus.

Barrier cells: each barrier is split along x into ``cells_per_barrier`` cells; mask indices ``[0, G)`` are the
lower barrier's, ``[G, 2G)`` the upper's.

Float32 by default. Several reward terms are strict inequalities on x around 25, so an exactly straight policy
is sensitive to the sign of the rounding of ``cos(π/2)``: float64 reproduces the reference (SPEC §11) and
float32 differs for that policy (see tests/envs/test_navigation2.py).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs import geometry
from envs.core import NOT_REACHED, State, StepMetrics, Trajectory, float_dtype
from envs.navigation import CarState, Navigation1, NavState, PIDState, boxes_class, crossing_class

CLASSES = {"LL": (1.0, 1.0), "LR": (1.0, -1.0), "RL": (-1.0, 1.0), "RR": (-1.0, -1.0)}


@struct.dataclass
class Nav2Params:
    """Traced task parameters of Navigation 2.

    barrier_alpha: f[]           α of the reward-weight curriculum (central barriers only).
    barrier_mask: bool[2G]       active cells (lower barrier first).
    barrier_scale: f[2]          widths of the (lower, upper) barriers; 9 is full, 0 removes a barrier.
    homotopy: f[2]               (lower, upper) preferred sides, +1 left, −1 right (build with ``homotopy="LR"``).
    collision_penalty: f[]       M = 1000 per step on an active barrier cell.
    wall_penalty: f[]            cost per step on a wall (1000; the reference's reward-weight envs: 0).
    goal_bonus: f[]              paid when y > 95, at most twice (1000; the reference's RLL/RRR weight envs: 0).
    """

    barrier_alpha: jax.Array
    barrier_mask: jax.Array
    barrier_scale: jax.Array
    homotopy: jax.Array
    collision_penalty: jax.Array
    wall_penalty: jax.Array
    goal_bonus: jax.Array


@struct.dataclass
class Nav2State:
    """Navigation 1's car/PID/t plus the checkpoint flags and goal count of the reference."""

    car: CarState
    pid: PIDState
    t: jax.Array
    homotopy_class: jax.Array
    cp1: jax.Array
    cp2: jax.Array
    goal_count: jax.Array


class Navigation2(Navigation1):
    """Static configuration of Navigation 2; see the module docstring."""

    width = 50.0
    height = 100.0
    barrier_ys = (30.0, 60.0)  # lower, upper
    barrier_height = 4.0
    full_width = 9.0
    walls = ((0.0, 0.0, 4.0, 60.0), (46.0, 0.0, 50.0, 60.0))
    goal = (25.0, 100.0)
    goal_radius = 5.0
    max_dist = 95.0
    n_barriers = 2
    static_fields = ("max_steps", "action_high", "cells_per_barrier", "persist_pid")

    def __init__(self, max_steps: int = 300, steer_limit: float = 0.1, cells_per_barrier: int = 1,
                 persist_pid: bool = False):
        super().__init__(max_steps=max_steps, steer_limit=steer_limit, cells_per_side=1, persist_pid=persist_pid)
        if cells_per_barrier < 1:
            raise ValueError(f"cells_per_barrier must be >= 1, got {cells_per_barrier}")
        self.cells_per_barrier = int(cells_per_barrier)
        self.n_cells = 2 * self.cells_per_barrier

    # ---- params ------------------------------------------------------------------------------------------
    def default_params(self) -> Nav2Params:
        f = float_dtype()
        return Nav2Params(
            barrier_alpha=jnp.asarray(1.0, f), barrier_mask=jnp.ones((self.n_cells,), bool),
            barrier_scale=jnp.full((2,), self.full_width, f), homotopy=jnp.asarray(CLASSES["LL"], f),
            collision_penalty=jnp.asarray(1000.0, f), wall_penalty=jnp.asarray(1000.0, f),
            goal_bonus=jnp.asarray(1000.0, f))

    def _convert_param(self, name, value):
        if name == "homotopy" and isinstance(value, str):
            if value not in CLASSES:
                raise ValueError(f"homotopy target must be one of {sorted(CLASSES)}, got {value!r}")
            value = CLASSES[value]
        elif name == "homotopy" and not isinstance(value, jax.core.Tracer):
            if not np.all(np.isin(np.asarray(value), (1.0, -1.0))):
                raise ValueError(f"homotopy must be (±1, ±1) or one of {sorted(CLASSES)}, got {value!r}")
        host = self._host(name, value) if name == "barrier_scale" else None
        if host is not None and np.any(host < 0):
            raise ValueError(f"barrier widths must be >= 0, got {value!r}")
        return super(Navigation1, self)._convert_param(name, value)

    # ---- geometry ----------------------------------------------------------------------------------------
    def cell_boxes(self, params: Nav2Params) -> jax.Array:
        """``f[2G, 4]``: each barrier's cells split along x (lower barrier first)."""
        g = self.cells_per_barrier
        frac = jnp.arange(g + 1, dtype=params.barrier_scale.dtype) / g - 0.5
        rows = []
        for b, yc in enumerate(self.barrier_ys):
            edges = 25.0 + frac * params.barrier_scale[b]
            h = self.barrier_height / 2
            rows.append(jnp.stack([edges[:-1], jnp.full((g,), yc - h), edges[1:], jnp.full((g,), yc + h)], -1))
        return jnp.concatenate(rows)

    def cell_neighbors(self) -> np.ndarray:
        g = self.cells_per_barrier
        idx = np.arange(self.n_cells)
        same = (idx[:, None] // g) == (idx[None] // g)
        return same & (np.abs(idx[:, None] - idx[None]) == 1)

    def param_dtype(self, params: Nav2Params) -> jnp.dtype:
        return params.barrier_scale.dtype

    def active_cells(self, params: Nav2Params) -> jax.Array:
        """Cells penalised: masked on, and their barrier has a positive width."""
        present = jnp.repeat(params.barrier_scale > 0, self.cells_per_barrier)
        return params.barrier_mask & present

    # ---- dynamics ----------------------------------------------------------------------------------------
    def reset(self, key, params):
        state = super().reset(key, params)
        nav = state.env_state
        nav2 = Nav2State(car=nav.car, pid=nav.pid, t=nav.t, homotopy_class=jnp.full((2,), NOT_REACHED, jnp.int32),
                         cp1=jnp.zeros((), bool), cp2=jnp.zeros((), bool), goal_count=jnp.zeros((), jnp.int32))
        return state.replace(env_state=nav2, metrics=StepMetrics(collided=jnp.zeros((), bool),
                                                                 homotopy_class=nav2.homotopy_class))

    def step(self, state: State, action: jax.Array, params: Nav2Params) -> State:
        nav: Nav2State = state.env_state
        f = params.barrier_scale.dtype
        t, pid, car = self._drive(nav, action, f)

        corners = self.car_corners(car.pos, car.heading)
        hit_barrier = jnp.any(geometry.polygon_hits_boxes(corners, self.cell_boxes(params))
                              & self.active_cells(params))
        hit_wall = jnp.any(geometry.polygon_hits_boxes(corners, jnp.asarray(self.walls, f)))
        coll = -(params.barrier_alpha * params.collision_penalty * hit_barrier + params.wall_penalty * hit_wall)
        reward, cp1, cp2, goal_count = self._reward2(car, nav, coll, params)

        x, y = car.pos[0], car.pos[1]
        terminated = (y >= self.height) | (y <= 0.0) | (x <= 0.0) | (x >= self.width)
        truncated = (t >= self.max_steps) & ~terminated
        cls = self._update_classes(nav.homotopy_class, nav.car.pos, car.pos, params)
        nav = Nav2State(car=car, pid=pid, t=t, homotopy_class=cls, cp1=cp1, cp2=cp2, goal_count=goal_count)
        obs = self._obs(car)
        return State(obs=obs, reward=reward.astype(f), terminated=terminated, truncated=truncated, env_state=nav,
                     key=state.key, metrics=StepMetrics(collided=hit_barrier | hit_wall, homotopy_class=cls),
                     final_obs=obs)

    def _reward2(self, car: CarState, nav: Nav2State, coll, params: Nav2Params):
        """Both reference rewards, selected by the traced class (LL/RR vs LR/RL)."""
        x, y = car.pos[0], car.pos[1]
        dtheta = car.heading - math.pi / 2
        d = jnp.maximum(0.0, jnp.linalg.norm(car.pos - jnp.asarray(self.goal, x.dtype)) - self.goal_radius)
        progress, centred = 1.0 - d / self.max_dist, 1.0 - jnp.abs(25.0 - x) / 25.0
        goal_paid = (y > 95.0) & (nav.goal_count < 2)
        goal = params.goal_bonus * goal_paid
        spin = -100_000.0 * (jnp.abs(dtheta) > 1.5)
        in_band1 = (y > 26.0) & (y < 30.0)
        in_band2 = (y > 56.0) & (y < 60.0)
        s1, s2 = params.homotopy[0], params.homotopy[1]

        # ---- LL / RR (SPEC §3.2): +0.5 on the preferred side, flat +500 checkpoints (if/elif chain) ----
        side = jnp.where(s1 > 0, (x > 12.5) & (x < 25.0), (x > 25.0) & (x < 37.5))
        c1 = in_band1 & ~nav.cp1
        c2 = ~c1 & in_band2 & ~nav.cp2
        c3 = ~c1 & ~c2 & (y > 80.0)
        h_same = 0.5 * side + 500.0 * (c1 & side) + 500.0 * (c2 & side) + 5.0 * (c3 & (x > 20.0) & (x < 30.0))
        r_same = progress + coll + goal + h_same + centred + spin

        # ---- LR / RL (SPEC §3.3): zone shaping, exponential ± checkpoints, scale 5 ----
        zone = jnp.where(y < 30.0, jnp.where(s1 * dtheta < 0.5, 5.0 * s1 * dtheta, 0.0),
                         jnp.where(y < 60.0, jnp.where(-s1 * dtheta < 0.7, -5.0 * s1 * dtheta, 0.0),
                                   jnp.where(s1 * dtheta < 0.7, 5.0 * s1 * dtheta, 0.0)))
        norm = math.exp(4.5) - 1.0

        def checkpoint(s):
            u = s * (25.0 - x)  # depth into the correct side
            f = jnp.where((u > 0) & (u < 12.5), jnp.minimum(1.0, (jnp.exp(u) - 1.0) / norm),
                          jnp.where(u < 0, jnp.maximum(-1.0, (1.0 - jnp.exp(-u)) / norm), 0.0))
            return jnp.where(f > 0, 500.0 * f, 10_000.0 * f)

        k1 = in_band1 & ~nav.cp1
        k2 = ~k1 & in_band2 & ~nav.cp2
        h_cross = zone + jnp.where(k1, checkpoint(s1), 0.0) + jnp.where(k2, checkpoint(s2), 0.0)
        r_cross = 5.0 * progress + coll + goal + h_cross + 5.0 * centred + spin

        same_class = s1 == s2
        reward = jnp.where(same_class, r_same, r_cross)
        cp1 = nav.cp1 | jnp.where(same_class, c1 & side, k1)
        cp2 = nav.cp2 | jnp.where(same_class, c2 & side, k2)
        return reward, cp1, cp2, nav.goal_count + goal_paid.astype(jnp.int32)

    def _update_classes(self, cls, prev_pos, pos, params: Nav2Params) -> jax.Array:
        out = []
        for b, yc in enumerate(self.barrier_ys):
            half = params.barrier_scale[b] / 2
            crossed = (prev_pos[1] < yc) & (pos[1] >= yc)
            frac = (yc - prev_pos[1]) / jnp.where(crossed, pos[1] - prev_pos[1], 1.0)
            x_cross = prev_pos[0] + frac * (pos[0] - prev_pos[0])
            new = crossing_class(x_cross, 25.0 - half, 25.0 + half)
            out.append(jnp.where((cls[b] == NOT_REACHED) & crossed, new, cls[b]))
        return jnp.stack(out).astype(jnp.int32)

    # ---- oracles -----------------------------------------------------------------------------------------
    def trajectory_collides(self, traj: Trajectory, params: Nav2Params, mask=None) -> jax.Array:
        mask = params.barrier_mask if mask is None else mask
        boxes = self.cell_boxes(params)
        hits = jax.vmap(lambda p: geometry.polygon_hits_boxes(self.car_corners(p[:2], p[2]), boxes))(traj.pose)
        present = jnp.repeat(params.barrier_scale > 0, self.cells_per_barrier)
        return jnp.any(hits & (mask & present)[None, :] & traj.valid[:, None])

    def homotopy_class(self, traj: Trajectory, params: Nav2Params, mask=None) -> jax.Array:
        """``i32[2]``: class relative to the (masked) cells of the lower and the upper barrier."""
        mask = jnp.ones((self.n_cells,), bool) if mask is None else mask
        boxes, g = self.cell_boxes(params), self.cells_per_barrier
        start = jnp.asarray(self.start_pos, traj.pose.dtype)
        return jnp.stack([boxes_class(traj, start, boxes[b * g:(b + 1) * g], mask[b * g:(b + 1) * g])
                          for b in range(2)])


__all__ = ["CLASSES", "Nav2Params", "Nav2State", "Navigation2", "NavState"]
