"""Action spaces (static, hashable), in the spirit of gymnax's ``spaces``: an env declares one, the trainer picks
the matching policy distribution from it (:func:`eieo_jax.distributions.for_space`).

* :class:`Box` — continuous actions ``f[shape]`` in ``[low, high]`` (the policy's samples are clipped on the way
  out to the env; the unclipped sample is what PPO stores);
* :class:`Discrete` — one integer action in ``{0, …, n − 1}``, ``i32[]``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class Box:
    """``f[size]`` actions in ``[low, high]`` (scalars broadcast to every component)."""

    low: float
    high: float
    size: int

    def __post_init__(self):
        if int(self.size) < 1:
            raise ValueError(f"Box.size must be >= 1, got {self.size!r}")
        if not float(self.low) < float(self.high):
            raise ValueError(f"Box needs low < high, got [{self.low}, {self.high}]")

    @property
    def shape(self) -> tuple[int, ...]:
        return (int(self.size),)

    def sample(self, key: jax.Array, dtype=jnp.float32) -> jax.Array:
        return jax.random.uniform(key, self.shape, dtype, self.low, self.high)

    def contains(self, action) -> jax.Array:
        a = jnp.asarray(action)
        return (a.shape == self.shape) & jnp.all((a >= self.low) & (a <= self.high))


@dataclasses.dataclass(frozen=True)
class Discrete:
    """One of ``n`` actions, ``i32[]``."""

    n: int

    def __post_init__(self):
        if int(self.n) < 2:
            raise ValueError(f"Discrete.n must be >= 2, got {self.n!r}")

    @property
    def shape(self) -> tuple[int, ...]:
        return ()

    def sample(self, key: jax.Array, dtype=None) -> jax.Array:
        del dtype
        return jax.random.randint(key, (), 0, self.n, jnp.int32)

    def contains(self, action) -> jax.Array:
        a = jnp.asarray(action)
        return (a.shape == ()) & (a >= 0) & (a < self.n)
