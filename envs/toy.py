"""The running example of the paper's Figure 2 (SPEC §9, ``GridworldToyEnv`` at history commit 6d0f8a3).

Navigation 1's world, car and PID, with: time limit 90, observation ``(x, y)`` only, steering ``±0.07``, a 7 × 7
barrier (or none) and the reward ``(y/50)(1 − 0.99^t) + h·2·(θ − π/2) − M·𝟙[collide]`` with ``M = 100`` and the
homotopy term **not** annealed. The barrier, α and the homotopy target are traced exactly as in Navigation 1.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from envs.navigation import CarState, Navigation1, NavParams


class ToyNavigation(Navigation1):
    """Static configuration of the toy env; ``default_params()`` is the 7 × 7 barrier, left target, M = 100."""

    obs_size = 2
    progress_anneal = 0.99
    static_fields = ("max_steps", "action_high", "cells_per_side")

    def __init__(self, max_steps: int = 90, steer_limit: float = 0.07, cells_per_side: int = 1):
        super().__init__(max_steps=max_steps, steer_limit=steer_limit, cells_per_side=cells_per_side)

    def default_params(self) -> NavParams:
        params = super().default_params()
        f = params.barrier_size.dtype
        return params.replace(barrier_size=jnp.asarray(7.0, f), collision_penalty=jnp.asarray(100.0, f))

    def _obs(self, car: CarState) -> jax.Array:
        return car.pos

    def _reward(self, car: CarState, t: jax.Array, collided: jax.Array, params: NavParams) -> jax.Array:
        decay = self.progress_anneal ** t.astype(car.pos.dtype)
        return (car.pos[1] / self.height * (1.0 - decay)
                + params.homotopy * 2.0 * (car.heading - math.pi / 2)
                - params.barrier_alpha * params.collision_penalty * collided)
