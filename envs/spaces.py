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

from envs import validate


@dataclasses.dataclass(frozen=True)
class Box:
    """``f[size]`` actions in ``[low, high]`` (scalars broadcast to every component)."""

    low: float
    high: float
    size: int

    def __post_init__(self):
        validate.integer("Box.size", self.size, lo=1)
        for name in ("low", "high"):  # one bound for every component (the adapters map per-component bounds)
            validate.number(f"Box.{name}", getattr(self, name), finite=False)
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
        validate.integer("Discrete.n (the number of actions)", self.n, lo=2)

    @property
    def shape(self) -> tuple[int, ...]:
        return ()

    def sample(self, key: jax.Array, dtype=None) -> jax.Array:
        del dtype
        return jax.random.randint(key, (), 0, self.n, jnp.int32)

    def contains(self, action) -> jax.Array:
        a = jnp.asarray(action)
        return (a.shape == ()) & (a >= 0) & (a < self.n)
