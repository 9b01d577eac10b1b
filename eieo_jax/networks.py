"""Actor-critic networks: the reference MLP policy and the architecture baselines (deeper, dropout, PNN).

Every variant has the same interface, so one ``train`` signature serves them all::

    net = make_network(NetworkConfig(...), distribution)   # or an int: a Gaussian over that many actions
    params = net.init(key, obs_size)                       # a pytree of arrays
    out = net.apply(params, obs, key=key, train=True)      # -> NetOutput

The policy head emits the distribution's parameters (:mod:`eieo_jax.distributions`: a Gaussian mean with a
state-independent ``log_std``, or categorical logits). With ``normalize_obs`` (``make_network``'s argument, set by
``PPOConfig.normalize_obs``: a trainer-level option, not part of a method's architecture) the params also carry
running observation statistics under ``"obs_norm"`` (mean, var, count; updated by the trainer from each rollout,
never by the optimiser, excluded from the L²-SP and BSS terms, saved and restored with the policy).

The reference "MlpPolicy" (SPEC §1.1): separate policy and value towers, each ``Linear–tanh`` ×2 with 64 units,
orthogonal weights (gain √2, biases 0), policy head gain 0.01, value head gain 1, a state-independent
``log_std`` initialised to 0. The reference also builds an unused ``q`` head; we omit it (it only adds two
constant tensors to the L²-SP sums and never affects the policy).

``NetworkConfig`` is **static** (it changes shapes and code); two configs that are equal share a compiled
program.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from eieo_jax import validate
from eieo_jax.distributions import Distribution, Gaussian


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Static network architecture.

    hidden: widths of each tower's hidden layers ((64, 64) reference; (64, 64, 64, 64) the "deeper" baseline).
    kind: "mlp" or "pnn" (progressive network: a frozen source column plus a new column with laterals).
    dropout: drop probability on the hidden layers while training (0.5 for the dropout baseline); off at
        evaluation. Applied in the rollouts and in the loss (the network is in training mode for both).
    dropout_on_input: the reference quirk (SPEC §2.7): dropout on the raw observation instead of the hidden
        layers.
    dropout_at_eval: the reference quirk: dropout also active in deterministic evaluation.
    pnn_lateral: "inside" — ``h_i = tanh(W h_{i−1} + b + h_i^old)`` (the Nav1 reference, default) — or
        "after" — ``h_i = tanh(W h_{i−1} + b) + h_i^old`` (the Ant/Feeding reference).
    pnn_freeze_source: True (default, the standard PNN and the Ant/Feeding reference) stops gradients into the
        source column; False trains it too, as the Nav1 reference did by accident (SPEC §8.3).

    The observation normaliser is not an architecture field: it is ``PPOConfig.normalize_obs``, passed to
    :func:`make_network`, so every method of a program shares it.
    """

    hidden: tuple[int, ...] = (64, 64)
    kind: Literal["mlp", "pnn"] = "mlp"
    dropout: float = 0.0
    dropout_on_input: bool = False
    dropout_at_eval: bool = False
    pnn_lateral: Literal["inside", "after"] = "inside"
    pnn_freeze_source: bool = True

    def __post_init__(self):
        if self.kind not in ("mlp", "pnn"):
            raise ValueError(f"NetworkConfig.kind must be 'mlp' or 'pnn', got {self.kind!r}")
        if not isinstance(self.hidden, (tuple, list)) or not self.hidden:
            raise TypeError(f"NetworkConfig.hidden must be a tuple of layer widths, e.g. (64, 64), got "
                            f"{self.hidden!r}")
        for h in self.hidden:
            validate.integer(f"NetworkConfig.hidden width (in {self.hidden!r})", h, lo=1)
        validate.number("NetworkConfig.dropout", self.dropout, 0.0, 1.0, hi_open=True)
        for name in ("dropout_on_input", "dropout_at_eval", "pnn_freeze_source"):
            validate.boolean(f"NetworkConfig.{name}", getattr(self, name))
        if self.pnn_lateral not in ("inside", "after"):
            raise ValueError(f"NetworkConfig.pnn_lateral must be 'inside' or 'after', got {self.pnn_lateral!r}")
        if self.kind == "pnn" and self.dropout > 0:
            raise ValueError("dropout is not supported together with kind='pnn'")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))


@struct.dataclass
class NetOutput:
    """pi: f[..., P] the distribution's parameters (Gaussian mean or categorical logits); log_std: f[A] (the
    Gaussian's; ``f[0]`` for a categorical); value: f[...]; features: (pi f[..., H], vf f[..., H]) the last hidden
    layer of each tower (post-activation), used by BSS."""

    pi: jax.Array
    log_std: jax.Array
    value: jax.Array
    features: tuple[jax.Array, jax.Array]

    @property
    def mean(self) -> jax.Array:
        """The Gaussian mean (alias of ``pi``)."""
        return self.pi


def _dense(features: int, gain: float, name: str | None = None) -> nn.Dense:
    return nn.Dense(features, kernel_init=nn.initializers.orthogonal(gain), bias_init=nn.initializers.zeros,
                    name=name)


class Tower(nn.Module):
    """``Linear–tanh`` stack; optional dropout on the hidden layers; optional PNN laterals.

    ``laterals``: the old column's activations, one ``f[..., H_i]`` per layer, or None."""

    hidden: Sequence[int]
    dropout: float = 0.0
    lateral: str = "inside"

    @nn.compact
    def __call__(self, x, laterals=None, deterministic: bool = True):
        activations = []
        for i, width in enumerate(self.hidden):
            pre = _dense(width, math.sqrt(2.0), name=f"fc{i}")(x)
            if laterals is not None and self.lateral == "inside":
                x = jnp.tanh(pre + laterals[i])
            elif laterals is not None:
                x = jnp.tanh(pre) + laterals[i]
            else:
                x = jnp.tanh(pre)
            if self.dropout > 0:
                x = nn.Dropout(self.dropout)(x, deterministic=deterministic)
            activations.append(x)
        return activations


class ActorCritic(nn.Module):
    """The reference MLP policy (and the deeper/dropout variants)."""

    action_size: int
    config: NetworkConfig
    log_std: bool = True

    @nn.compact
    def __call__(self, obs, train: bool = False):
        cfg = self.config
        drop_hidden = 0.0 if cfg.dropout_on_input else cfg.dropout
        deterministic = not (train or cfg.dropout_at_eval)
        if cfg.dropout_on_input and cfg.dropout > 0:
            obs = nn.Dropout(cfg.dropout)(obs, deterministic=deterministic)
        pi = Tower(cfg.hidden, drop_hidden, name="pi")(obs, deterministic=deterministic)[-1]
        vf = Tower(cfg.hidden, drop_hidden, name="vf")(obs, deterministic=deterministic)[-1]
        return _heads(self, pi, vf)


class PNNActorCritic(nn.Module):
    """Two-column progressive network (SPEC §8.3): ``source`` column (hidden layers of the source policy, heads
    dropped) feeding lateral connections into a fresh ``new`` column with fresh heads."""

    action_size: int
    config: NetworkConfig
    log_std: bool = True

    @nn.compact
    def __call__(self, obs, train: bool = False):
        cfg = self.config
        out = []
        for tower in ("pi", "vf"):
            old = Tower(cfg.hidden, name=f"source_{tower}")(obs)
            if cfg.pnn_freeze_source:
                old = [jax.lax.stop_gradient(h) for h in old]
            out.append(Tower(cfg.hidden, lateral=cfg.pnn_lateral, name=tower)(obs, laterals=old)[-1])
        return _heads(self, *out)


def _heads(module: nn.Module, pi, vf) -> NetOutput:
    head = _dense(module.action_size, 0.01, name="pi_head")(pi)
    value = _dense(1, 1.0, name="vf_head")(vf)[..., 0]
    log_std = (module.param("log_std", nn.initializers.zeros, (module.action_size,)) if module.log_std
               else jnp.zeros((0,), head.dtype))
    return NetOutput(pi=head, log_std=log_std, value=value, features=(pi, vf))


# ---- observation normaliser ----------------------------------------------------------------------------------

OBS_NORM = "obs_norm"


def init_obs_norm(obs_size: int) -> dict:
    """Fresh running statistics: mean 0, var 1, count 0 (``f[OBS]``, ``f[OBS]``, ``f[]``)."""
    return {"mean": jnp.zeros((obs_size,), jnp.float32), "var": jnp.ones((obs_size,), jnp.float32),
            "count": jnp.zeros((), jnp.float32)}


def update_obs_norm(stats: dict, obs: jax.Array) -> dict:
    """Merge a batch ``obs: f[..., OBS]`` into the running statistics (Chan et al.'s parallel update)."""
    x = obs.reshape((-1, obs.shape[-1])).astype(jnp.float32)
    n = jnp.asarray(x.shape[0], jnp.float32)
    mean_b, var_b = jnp.mean(x, 0), jnp.var(x, 0)
    total = stats["count"] + n
    delta = mean_b - stats["mean"]
    mean = stats["mean"] + delta * n / total
    m2 = stats["var"] * stats["count"] + var_b * n + delta**2 * stats["count"] * n / total
    return {"mean": mean, "var": m2 / total, "count": total}


def normalize(stats: dict, obs: jax.Array, clip: float = 10.0) -> jax.Array:
    """``clip((obs − mean) / sqrt(var + 1e-8), ±clip)`` with the statistics held constant for gradients."""
    stats = jax.lax.stop_gradient(stats)
    z = (obs - stats["mean"].astype(obs.dtype)) / jnp.sqrt(stats["var"].astype(obs.dtype) + 1e-8)
    return jnp.clip(z, -clip, clip)


# ---- reward normaliser ---------------------------------------------------------------------------------------


@struct.dataclass
class RewardNorm:
    """baselines' ``VecNormalize`` return statistics: ret f[N] each env's running discounted return; stats the
    running mean/var/count (``f[1]``, ``f[1]``, ``f[]``) of those returns."""

    ret: jax.Array
    stats: dict

    @classmethod
    def fresh(cls, n_envs: int) -> "RewardNorm":
        stats = init_obs_norm(1)
        return cls(ret=jnp.zeros((n_envs,), jnp.float32), stats={**stats, "count": jnp.asarray(1e-4, jnp.float32)})


def normalize_rewards(norm: RewardNorm, reward: jax.Array, done: jax.Array, gamma: jax.Array,
                      clip: float = 10.0) -> tuple[jax.Array, RewardNorm]:
    """Rewards ``f[T, N]`` (``done`` bool[T, N]) over the running std of the discounted return, step by step as
    ``VecNormalize.step_wait``: ``ret ← γ·ret + r``, merge ``ret`` into the statistics, ``r / sqrt(var + 1e-8)``
    clipped to ±clip, then ``ret ← 0`` where the episode ended. Returns the scaled rewards and the new state."""

    def step(carry, x):
        ret, stats = carry
        r, d = x
        ret = ret * gamma + r.astype(jnp.float32)
        stats = update_obs_norm(stats, ret[:, None])
        scaled = jnp.clip(r / jnp.sqrt(stats["var"][0] + 1e-8).astype(r.dtype), -clip, clip)
        return (jnp.where(d, 0.0, ret), stats), scaled

    (ret, stats), scaled = jax.lax.scan(step, (norm.ret, norm.stats), (reward, done))
    return scaled, RewardNorm(ret=ret, stats=stats)


def trainable(params: Any) -> Any:
    """``params`` without the observation statistics (what L²-SP, weight decay and BSS see)."""
    return {k: v for k, v in params.items() if k != OBS_NORM} if isinstance(params, dict) else params


@dataclasses.dataclass(frozen=True)
class Network:
    """A network factory bound to a static config and policy distribution: ``init`` and ``apply`` on plain param
    pytrees. ``normalize_obs``: a running mean/variance observation normaliser in front (Brax-style; off in the
    reference's PPO2 runs), from ``PPOConfig.normalize_obs``."""

    config: NetworkConfig
    distribution: Distribution
    init_log_std: float = 0.0  # the state-independent log-std's initial value (0: the reference's)
    normalize_obs: bool = False

    @property
    def action_size(self) -> int:
        """Outputs of the policy head (the distribution's parameter count)."""
        return self.distribution.param_size

    @property
    def module(self) -> nn.Module:
        cls = PNNActorCritic if self.config.kind == "pnn" else ActorCritic
        return cls(self.action_size, self.config, log_std=self.distribution.uses_log_std)

    @property
    def uses_rng(self) -> bool:
        return self.config.dropout > 0

    def init(self, key: jax.Array, obs_size: int) -> Any:
        """Fresh parameters (reference initialisation), plus fresh observation statistics when normalising."""
        params = self.module.init({"params": key}, jnp.zeros((1, obs_size)))["params"]
        if self.init_log_std and "log_std" in params:
            params = {**params, "log_std": jnp.full_like(params["log_std"], self.init_log_std)}
        if self.normalize_obs:
            params = {**params, OBS_NORM: init_obs_norm(obs_size)}
        return params

    def apply(self, params: Any, obs: jax.Array, key: jax.Array | None = None, train: bool = False) -> NetOutput:
        """``obs: f[..., OBS]``. ``key`` is needed only when dropout is active (train or dropout_at_eval)."""
        rngs = {"dropout": key} if (self.uses_rng and key is not None) else None
        if self.normalize_obs:
            obs = normalize(params[OBS_NORM], obs)
        return self.module.apply({"params": trainable(params)}, obs, train=train, rngs=rngs)

    def observe(self, params: Any, obs: jax.Array) -> Any:
        """``params`` with the observation statistics updated by ``obs: f[..., OBS]`` (identity when off)."""
        if not self.normalize_obs:
            return params
        return {**params, OBS_NORM: update_obs_norm(params[OBS_NORM], obs)}


def make_network(config: NetworkConfig, distribution: Distribution | int, init_log_std: float = 0.0,
                 normalize_obs: bool = False) -> Network:
    """``distribution``: a :mod:`eieo_jax.distributions` object, or an int for an unbounded Gaussian;
    ``init_log_std``: the log-std's initial value in the distribution's own units; ``normalize_obs``: the running
    observation normaliser (``PPOConfig.normalize_obs``)."""
    validate.boolean("make_network's normalize_obs", normalize_obs)
    if isinstance(distribution, int):
        distribution = Gaussian(distribution, -float("inf"), float("inf"))
    return Network(config, distribution, float(init_log_std), bool(normalize_obs))


def pnn_from_source(pnn_params: Any, source_params: Any) -> Any:
    """Copy the source MLP's hidden layers into the PNN's ``source_*`` columns (heads are dropped).

    ``pnn_params``: freshly initialised PNN params; ``source_params``: MLP params with the same ``hidden``."""
    out = dict(pnn_params)
    if OBS_NORM in source_params and OBS_NORM in out:
        out[OBS_NORM] = source_params[OBS_NORM]
    for tower in ("pi", "vf"):
        src, dst = source_params[tower], pnn_params[f"source_{tower}"]
        if jax.tree.structure(src) != jax.tree.structure(dst) or any(
            a.shape != b.shape for a, b in zip(jax.tree.leaves(src), jax.tree.leaves(dst))
        ):
            raise ValueError(f"source tower {tower!r} does not match the PNN column (different hidden sizes?)")
        out[f"source_{tower}"] = src
    return out
