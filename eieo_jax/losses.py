"""Pure loss functions: GAE, the PPO2 loss of the reference, and the baselines' extra terms.

Every baseline is an *extra term* of the one PPO loss with a traced coefficient (DESIGN §4): L²-SP, BSS and the
entropy bonus. A coefficient of 0 turns a term off without changing the program. The PPO terms take
log-probabilities, so the loss does not know the policy distribution (:mod:`eieo_jax.distributions`).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from jax.scipy.linalg import eigh_tridiagonal, lu_factor, lu_solve

from eieo_jax.networks import OBS_NORM, trainable

# ---- advantages -------------------------------------------------------------------------------------------

def gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    dones: jax.Array,
    gamma: jax.Array,
    lam: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation, time-major.

    rewards, values, dones: ``f[T, ...]`` — reward of step t, V(s_t), and 1 where the episode ended at step t.
    next_values: ``f[T, ...]`` — the value to bootstrap from after step t, already zero where the reference does
        not bootstrap (terminal, and by default also time-limit ends); ``V(s_{t+1})`` otherwise.
    Returns ``(advantages, returns)``, both ``f[T, ...]``, with ``returns = advantages + values``.
    """
    deltas = rewards + gamma * next_values - values
    continues = 1.0 - dones

    def backward(carry, x):
        delta, cont = x
        adv = delta + gamma * lam * cont * carry
        return adv, adv

    _, adv = jax.lax.scan(backward, jnp.zeros_like(deltas[0]), (deltas, continues), reverse=True)
    return adv, adv + values


# ---- PPO --------------------------------------------------------------------------------------------------

@struct.dataclass
class PPOBatch:
    """One minibatch of stored transitions, ``[N, ...]``.

    obs f[N, OBS]; action f[N, A] (unclipped Gaussian sample) or i32[N] (categorical); log_prob f[N] (under the
    behaviour policy);
    value f[N] (V_old); advantage f[N] (GAE); ret f[N] (GAE return = advantage + V_old).
    """

    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    advantage: jax.Array
    ret: jax.Array


@struct.dataclass
class LossTerms:
    """Scalars reported per update (means over minibatches)."""

    total: jax.Array
    policy: jax.Array
    value: jax.Array
    entropy: jax.Array
    l2sp: jax.Array
    bss: jax.Array
    approx_kl: jax.Array
    clip_frac: jax.Array


def ppo_terms(
    log_prob: jax.Array,
    value: jax.Array,
    batch: PPOBatch,
    clip_eps: jax.Array,
    vf_clip: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The reference PPO2 terms (SPEC §1.1) for one minibatch.

    ``log_prob: f[N]`` — log π_θ(a|s) of the stored actions under the current parameters; ``value: f[N]``.
    Advantages are normalised **per minibatch** (mean/std, +1e-8); the value loss is clipped around V_old by
    ``vf_clip`` and halved. Returns ``(policy_loss, value_loss, approx_kl, clip_frac)``."""
    adv = (batch.advantage - batch.advantage.mean()) / (batch.advantage.std() + 1e-8)
    ratio = jnp.exp(log_prob - batch.log_prob)
    policy_loss = jnp.mean(jnp.maximum(-adv * ratio, -adv * jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)))
    v_clipped = batch.value + jnp.clip(value - batch.value, -vf_clip, vf_clip)
    value_loss = 0.5 * jnp.mean(jnp.maximum((value - batch.ret) ** 2, (v_clipped - batch.ret) ** 2))
    approx_kl = 0.5 * jnp.mean((log_prob - batch.log_prob) ** 2)
    clip_frac = jnp.mean((jnp.abs(ratio - 1.0) > clip_eps).astype(value.dtype))
    return policy_loss, value_loss, approx_kl, clip_frac


# ---- baselines as loss terms ------------------------------------------------------------------------------

def l2sp_penalty(params: Any, anchor: Any, alpha: jax.Array, beta: jax.Array) -> jax.Array:
    """L²-SP as the reference Nav1 code (SPEC §8.1): ``α·Σ_v mean((θ_v − θ⁰_v)²) + β·Σ_v mean(θ_v²)``.

    The sums run over every parameter tensor (both towers, both heads and ``log_std``); "mean" is the
    per-tensor mean, as TF's ``mean_squared_error``. ``anchor`` (θ⁰) must have the structure of ``params``.
    Observation statistics (:func:`eieo_jax.networks.trainable`) are not parameters and are left out."""
    params, anchor = trainable(params), trainable(anchor)
    dist = sum(jnp.mean((p - a) ** 2) for p, a in zip(jax.tree.leaves(params), jax.tree.leaves(anchor)))
    decay = sum(jnp.mean(p**2) for p in jax.tree.leaves(params))
    return alpha * dist + beta * decay


def l2sp_grad(params: Any, anchor: Any, alpha: jax.Array, beta: jax.Array) -> Any:
    """The gradient of :func:`l2sp_penalty` in closed form: ``(2/n_v)·(α·(θ_v − θ⁰_v) + β·θ_v)`` for each
    parameter tensor ``v`` of ``n_v`` entries, zeros for the observation statistics; the structure of ``params``.

    The trainer adds it to the PPO loss's gradient instead of differentiating the penalty: the per-tensor sums of
    squares of the forward value then stay out of every minibatch step (two reductions per tensor, about a tenth
    of a 1-run step on CPU)."""
    grads = jax.tree.map(lambda p, a: (2.0 / p.size) * (alpha * (p - a) + beta * p), trainable(params),
                         trainable(anchor))
    if isinstance(params, dict) and OBS_NORM in params:
        grads = {**grads, OBS_NORM: jax.tree.map(jnp.zeros_like, params[OBS_NORM])}
    return grads


def smallest_singular_values_sq(features: jax.Array, k: int = 1) -> jax.Array:
    """The squares of the ``k`` smallest of the ``min(N, H)`` singular values of ``features: f[N, H]``
    (``f[k]``, ascending).

    Both paths compute ``σ² = uᵀ G u = ‖M u‖²`` for the smaller Gram matrix ``G = Mᵀ M`` (``M = Fᵀ`` or ``F``)
    with the eigenvector ``u`` held constant: by the envelope theorem that has exactly the gradient of ``σ²``
    and stays finite for repeated singular values. They differ in how ``u`` is found:

    * ``k = 1`` (BSS as the paper and the reference use it): ``λ_min`` of ``G / tr G`` by Householder
      tridiagonalisation and bisection (:func:`jax.scipy.linalg.eigh_tridiagonal`), then three steps of inverse
      iteration with ``G − (λ_min − ε)·I`` (one LU), from a fixed start vector. With the shift that close to
      ``λ_min`` each step shrinks the other eigen-components by ``ε / gap``, so ``σ²`` agrees with a float64 SVD
      as closely as a full float32 ``eigh`` does (and better for rank-deficient features); on CPU it is about
      2.5× cheaper than ``eigh`` for a 32×32 or 64×64 Gram matrix (``eigh`` was most of a BSS step). Should
      the solve not be finite (an exactly singular shifted matrix), ``u`` is the start vector: ``σ²`` is then
      over-estimated, never non-finite.
    * ``k > 1``: a full ``eigh`` of ``G``."""
    wide = features.shape[0] <= features.shape[1]  # static
    mat = features.T if wide else features  # σ² are the eigenvalues of matᵀ mat
    if k == 1:
        u = _smallest_eigenvector(jax.lax.stop_gradient(mat.T @ mat))[:, None]
    else:
        _, vecs = jnp.linalg.eigh(mat.T @ mat)  # ascending eigenvalues
        u = jax.lax.stop_gradient(vecs[:, :k])
    return jnp.sum((mat @ u) ** 2, axis=0)


def _smallest_eigenvector(gram: jax.Array, steps: int = 3) -> jax.Array:
    """A unit eigenvector ``f[n]`` of the smallest eigenvalue of the symmetric PSD ``gram: f[n, n]`` (no
    gradient), by shifted inverse iteration (see :func:`smallest_singular_values_sq`)."""
    n = gram.shape[-1]
    eps = jnp.finfo(gram.dtype).eps
    g = gram / (jnp.trace(gram) + jnp.finfo(gram.dtype).tiny)  # eigenvalues in [0, 1]
    _, diag, off, _ = jax.lax.linalg.tridiagonal(g)
    lam = eigh_tridiagonal(diag, off, eigvals_only=True, select="i", select_range=(0, 0))[0]
    lu = lu_factor(g - (lam - eps) * jnp.eye(n, dtype=g.dtype))
    start = jnp.cos(2.0 * jnp.arange(n, dtype=g.dtype) + 0.5)
    start = start / jnp.linalg.norm(start)
    x = start
    for _ in range(steps):  # static: a few solves against one factorisation
        x = lu_solve(lu, x)
        x = x / jnp.linalg.norm(x)
    return jnp.where(jnp.all(jnp.isfinite(x)), x, start)


def bss_penalty(features: tuple[jax.Array, ...], eta: jax.Array, k: int = 1) -> jax.Array:
    """Batch Spectral Shrinkage (SPEC §8.2): ``η·Σ_F Σ_{i ≤ k} σ_i(F)²`` over the smallest singular values of
    each feature matrix ``F: f[N, H]`` (the last hidden layers of the policy and value towers).

    The reference's BSS also adds ``5e-4·Σ mean(θ²)``: pass ``l2sp_beta = 5e-4`` for that part. If the
    eigendecomposition misbehaves (non-finite features), the trainer marks the run failed instead of crashing."""
    return eta * sum(jnp.sum(smallest_singular_values_sq(f, k)) for f in features)
