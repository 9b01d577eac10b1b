"""Policy distributions, chosen statically from the env's action space and a policy name (in the spirit of Brax's
``parametric_action_distribution``). The network's policy head emits ``P = param_size`` numbers per state
(``pi: f[..., P]``) plus a state-independent ``log_std: f[A]`` for the Gaussians; the loss only ever sees
log-probabilities and entropies, so it does not know which distribution it trains.

Every distribution has the same five functions: ``sample`` (what PPO stores), ``log_prob`` of a stored action,
``entropy``, ``mode`` (the deterministic action, in the env's units) and ``to_env`` (a stored action to the env's
units), plus ``saturation`` (how far past the edge of the box the policy's centre sits, for source checks).

Policies for a ``Box`` (``BOX_POLICIES``; :func:`for_space`'s ``policy``):

* ``"gaussian"`` — :class:`Gaussian`, the reference (SB's PPO2, SPEC §1.1): a diagonal Gaussian in the env's
  units with an unbounded mean, the sample stored unclipped and clipped on the way to the env, the likelihood
  blind to the clip. Nothing keeps the mean inside the box: a source trained this way drifts far past the bound
  (the measured drifts: docs/results.md, "Measurements behind design choices") and then has no gradient toward
  the inside, so it cannot be fine-tuned into another class (DESIGN §3). ``--protocol reference`` uses it.
* ``"tanh"`` — :class:`TanhGaussian` (Brax's ``NormalTanhDistribution``): ``u ~ N(μ, σ)`` in a latent space,
  action ``c + h·tanh(u)`` (``c``, ``h`` the box's centre and half-width). PPO stores ``u``; the log-det-Jacobian
  ``Σ log(h(1 − tanh² u))`` is in ``log_prob`` (it cancels in the PPO ratio, which is why storing ``u`` is exact)
  and, at the mode, in the entropy, so the entropy bonus pulls ``μ`` back from deep saturation.
* ``"bounded"`` — :class:`BoundedGaussian`: the mean ``tanh(head)`` inside the normalised box ``[−1, 1]``, the
  sample ``z ~ N(tanh(head), σ)`` stored unclipped and ``c + h·clip(z, −1, 1)`` sent to the env. The mean
  cannot leave the box, so at least half of the samples of a pinned dimension still fall inside it.
* ``"capg"`` — :class:`ClippedGaussian`, the clipped-action policy gradient (Fujita & Maeda, 2018): an unbounded
  mean in normalised units, the *clipped* action stored, and its likelihood the Gaussian's tail mass at a bound
  (``log Φ``) and the density inside.

The three bounded ones work in the box's normalised units, so ``log_std = 0`` explores half the box on every env
(the reference's σ = 1 is 25× Navigation 1's steering bound of 0.04).

The default (``DEFAULT_BOX_POLICY``) is ``"capg"``, picked by ``python -m experiments.probes.policy_compare`` (3 seeds
per cell, one source each; ``experiments/results/policy_compare.md``): on Navigation 1 size 7 it is the only bounded
policy that learns the task as well as the reference (from-scratch threshold 53.2 against the Gaussian's 55.2 and
the paper's 53.7; tanh 48.5, bounded 23.9) and its source stays steerable (centre 1.1 σ past the bound against
4.3 σ): Ours 3/3 at 16.7 ± 3.8 k steps against tanh 2/3, Gaussian 1/3; on Navigation 2 LL→RL Ours 2/3 against
tanh 0/3 (where even PPO from scratch solved none). Where a task's optimum is a full-lock action and nothing keeps
σ up (Fetch, ``ent_coef = 0``), every parameterisation drives its source to the bound (capg 4–11 σ past, tanh
3.5 σ past its latent edge): the ``ours-head`` method re-initialises the policy head for such sources.

* :class:`Categorical` — logits over ``n`` actions; ``mode`` is the argmax (SPEC §1.1, Lunar Lander).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from jax.scipy.special import log_ndtr

from envs.spaces import Box, Discrete

LOG_2PI = math.log(2 * math.pi)
#: a dimension counts as pinned when its deterministic action is within this fraction of the half-width of a bound
PIN_MARGIN = 0.02


def _normal_log_prob(x: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Elementwise ``log N(x; mean, exp(log_std))``."""
    z = (x - mean) * jnp.exp(-log_std)
    return -0.5 * z**2 - log_std - 0.5 * LOG_2PI


def _normal_entropy(pi: jax.Array, log_std: jax.Array) -> jax.Array:
    """``Σ (log σ + ½ ln 2πe)``, broadcast to ``f[...]``."""
    return jnp.broadcast_to(jnp.sum(log_std + 0.5 * (LOG_2PI + 1.0)), pi.shape[:-1])


def _log1m_tanh2(u: jax.Array) -> jax.Array:
    """``log(1 − tanh² u)`` without cancellation (Brax's form): ``2 (log 2 − u − softplus(−2u))``."""
    return 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u))


@dataclasses.dataclass(frozen=True)
class Saturation:
    """How a policy sits against its box, per action dimension (``f[..., A]``).

    pinned: the deterministic action is within ``PIN_MARGIN`` of the half-width of a bound. excess: how many σ
    the distribution's centre lies past the edge of the box in its own latent space (≤ 0: inside)."""

    pinned: jax.Array
    excess: jax.Array


@dataclasses.dataclass(frozen=True)
class Gaussian:
    """The reference: diagonal Gaussian over ``f[size]`` in the env's units, mean ``pi`` unbounded, a
    state-independent ``log_std: f[size]``; samples stored unclipped, clipped by :meth:`to_env`."""

    size: int
    low: float
    high: float
    uses_log_std = True
    name = "gaussian"

    @property
    def param_size(self) -> int:
        return self.size

    def sample(self, key: jax.Array, pi: jax.Array, log_std: jax.Array) -> jax.Array:
        """``f[..., A]``, unclipped."""
        return pi + jnp.exp(log_std) * jax.random.normal(key, pi.shape, pi.dtype)

    def log_prob(self, pi: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
        """``f[...]``."""
        return jnp.sum(_normal_log_prob(action, pi, log_std), axis=-1)

    def entropy(self, pi: jax.Array, log_std: jax.Array) -> jax.Array:
        return _normal_entropy(pi, log_std)

    def mode(self, pi: jax.Array) -> jax.Array:
        """The clipped mean, ``f[..., A]``."""
        return self.to_env(pi)

    def to_env(self, action: jax.Array) -> jax.Array:
        return jnp.clip(action, self.low, self.high)

    def log_unit(self) -> float:
        """log of one policy unit in env units (0: the Gaussian works in the env's units)."""
        return 0.0

    def saturation(self, pi: jax.Array, log_std: jax.Array) -> Saturation:
        centre, half = (self.high + self.low) / 2, (self.high - self.low) / 2
        past = jnp.abs(pi - centre) - half
        return Saturation(pinned=past > -PIN_MARGIN * half, excess=past * jnp.exp(-log_std))


@dataclasses.dataclass(frozen=True)
class _BoxNormalised:
    """Shared by the bounded policies: the box ``[low, high]`` mapped to ``[−1, 1]``."""

    size: int
    low: float
    high: float
    uses_log_std = True

    def __post_init__(self):
        if not (math.isfinite(self.low) and math.isfinite(self.high)):
            raise ValueError(f"{type(self).__name__} needs a finite box, got [{self.low}, {self.high}]; use the "
                             f"unbounded 'gaussian' policy for an unbounded action space")

    @property
    def param_size(self) -> int:
        return self.size

    @property
    def _centre(self) -> float:
        return (self.high + self.low) / 2

    @property
    def _half(self) -> float:
        return (self.high - self.low) / 2

    def log_unit(self) -> float:
        """log of one policy unit (the box's half-width) in env units."""
        return math.log(self._half)

    def _scale(self, unit: jax.Array) -> jax.Array:
        """``[−1, 1]`` to the env's units."""
        return self._centre + self._half * unit


@dataclasses.dataclass(frozen=True)
class TanhGaussian(_BoxNormalised):
    """Tanh-squashed diagonal Gaussian (Brax): latent ``u ~ N(pi, σ)``, action ``c + h·tanh(u)``; ``u`` is stored."""

    name = "tanh"

    def sample(self, key: jax.Array, pi: jax.Array, log_std: jax.Array) -> jax.Array:
        """The latent ``u: f[..., A]``."""
        return pi + jnp.exp(log_std) * jax.random.normal(key, pi.shape, pi.dtype)

    def log_prob(self, pi: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
        """Density of the squashed action at the stored latent ``u``: the Gaussian's minus the log-det-Jacobian."""
        log_det = _log1m_tanh2(action) + math.log(self._half)
        return jnp.sum(_normal_log_prob(action, pi, log_std) - log_det, axis=-1)

    def entropy(self, pi: jax.Array, log_std: jax.Array) -> jax.Array:
        """The latent Gaussian's entropy plus the log-det-Jacobian at the mode (Brax takes it at a sample; at the
        mode it needs no key and, under the entropy bonus, pulls ``pi`` out of deep saturation)."""
        return _normal_entropy(pi, log_std) + jnp.sum(_log1m_tanh2(pi) + math.log(self._half), axis=-1)

    def mode(self, pi: jax.Array) -> jax.Array:
        return self._scale(jnp.tanh(pi))

    def to_env(self, action: jax.Array) -> jax.Array:
        return self._scale(jnp.tanh(action))

    def saturation(self, pi: jax.Array, log_std: jax.Array) -> Saturation:
        edge = math.atanh(1.0 - PIN_MARGIN)  # the latent value whose action is PIN_MARGIN inside the bound
        past = jnp.abs(pi) - edge
        return Saturation(pinned=past > 0, excess=past * jnp.exp(-log_std))


@dataclasses.dataclass(frozen=True)
class BoundedGaussian(_BoxNormalised):
    """Bounded mean: ``z ~ N(tanh(pi), σ)`` in normalised units, stored unclipped; ``c + h·clip(z, −1, 1)`` to
    the env."""

    name = "bounded"

    def sample(self, key: jax.Array, pi: jax.Array, log_std: jax.Array) -> jax.Array:
        return jnp.tanh(pi) + jnp.exp(log_std) * jax.random.normal(key, pi.shape, pi.dtype)

    def log_prob(self, pi: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
        return jnp.sum(_normal_log_prob(action, jnp.tanh(pi), log_std), axis=-1)

    def entropy(self, pi: jax.Array, log_std: jax.Array) -> jax.Array:
        return _normal_entropy(pi, log_std)

    def mode(self, pi: jax.Array) -> jax.Array:
        return self._scale(jnp.tanh(pi))

    def to_env(self, action: jax.Array) -> jax.Array:
        return self._scale(jnp.clip(action, -1.0, 1.0))

    def saturation(self, pi: jax.Array, log_std: jax.Array) -> Saturation:
        past = jnp.abs(jnp.tanh(pi)) - 1.0
        return Saturation(pinned=past > -PIN_MARGIN, excess=past * jnp.exp(-log_std))


@dataclasses.dataclass(frozen=True)
class ClippedGaussian(_BoxNormalised):
    """Clipped-action likelihood (Fujita & Maeda 2018): ``z ~ N(pi, σ)`` in normalised units, ``clip(z, −1, 1)``
    stored; its likelihood is ``log Φ((−1 − pi)/σ)`` at −1, ``log Φ((pi − 1)/σ)`` at 1, the density
    inside."""

    name = "capg"

    def sample(self, key: jax.Array, pi: jax.Array, log_std: jax.Array) -> jax.Array:
        """The clipped normalised action ``f[..., A]`` in ``[−1, 1]``."""
        return jnp.clip(pi + jnp.exp(log_std) * jax.random.normal(key, pi.shape, pi.dtype), -1.0, 1.0)

    def log_prob(self, pi: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
        inv_std = jnp.exp(-log_std)
        at_low, at_high = action <= -1.0, action >= 1.0
        tail = log_ndtr(jnp.where(at_low, (-1.0 - pi), (pi - 1.0)) * inv_std)
        return jnp.sum(jnp.where(at_low | at_high, tail, _normal_log_prob(action, pi, log_std)), axis=-1)

    def entropy(self, pi: jax.Array, log_std: jax.Array) -> jax.Array:
        """The unclipped Gaussian's (as in Fujita & Maeda's implementation)."""
        return _normal_entropy(pi, log_std)

    def mode(self, pi: jax.Array) -> jax.Array:
        return self.to_env(pi)

    def to_env(self, action: jax.Array) -> jax.Array:
        return self._scale(jnp.clip(action, -1.0, 1.0))

    def saturation(self, pi: jax.Array, log_std: jax.Array) -> Saturation:
        past = jnp.abs(pi) - 1.0
        return Saturation(pinned=past > -PIN_MARGIN, excess=past * jnp.exp(-log_std))


@dataclasses.dataclass(frozen=True)
class Categorical:
    """Categorical over ``n`` actions with logits ``pi: f[..., n]``; actions ``i32[...]``."""

    n: int
    uses_log_std = False
    name = "categorical"

    @property
    def param_size(self) -> int:
        return self.n

    def sample(self, key: jax.Array, pi: jax.Array, log_std: jax.Array | None = None) -> jax.Array:
        return jax.random.categorical(key, pi, axis=-1).astype(jnp.int32)

    def log_prob(self, pi: jax.Array, log_std: jax.Array | None, action: jax.Array) -> jax.Array:
        logp = jax.nn.log_softmax(pi, axis=-1)
        return jnp.take_along_axis(logp, action[..., None].astype(jnp.int32), axis=-1)[..., 0]

    def entropy(self, pi: jax.Array, log_std: jax.Array | None = None) -> jax.Array:
        logp = jax.nn.log_softmax(pi, axis=-1)
        return -jnp.sum(jnp.exp(logp) * logp, axis=-1)

    def mode(self, pi: jax.Array) -> jax.Array:
        return jnp.argmax(pi, axis=-1).astype(jnp.int32)

    def to_env(self, action: jax.Array) -> jax.Array:
        return action


BoxDistribution = Gaussian | TanhGaussian | BoundedGaussian | ClippedGaussian
Distribution = BoxDistribution | Categorical

#: the ``Box`` policies by name (``PPOConfig.policy``)
BOX_POLICIES = {"gaussian": Gaussian, "tanh": TanhGaussian, "bounded": BoundedGaussian, "capg": ClippedGaussian}
#: the default ``Box`` policy (chosen by the comparison in the README's "Steerable policies")
DEFAULT_BOX_POLICY = "capg"


def for_space(space: Box | Discrete, policy: str = DEFAULT_BOX_POLICY) -> Distribution:
    """The policy distribution of an action space (static); ``policy`` names a ``Box`` policy (ignored for a
    ``Discrete`` space)."""
    if policy not in BOX_POLICIES:
        raise ValueError(f"unknown policy {policy!r}; the Box policies are {sorted(BOX_POLICIES)}")
    if isinstance(space, Box):
        return BOX_POLICIES[policy](int(space.size), float(space.low), float(space.high))
    if isinstance(space, Discrete):
        return Categorical(int(space.n))
    raise TypeError(f"no policy distribution for action space {space!r}")


def is_continuous(dist: Distribution) -> bool:
    return not isinstance(dist, Categorical)
