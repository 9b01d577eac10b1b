"""The paper's Figure 2: the REINFORCE loss landscape of the toy task without and with a barrier, and the
fine-tuning paths from a right-turning policy (SPEC §9).

    python -m experiments.tables.landscape [--out results/landscape] [--step 0.1] [--samples 10] [--epochs 20000]

* Env: :class:`envs.ToyNavigation` (observation (x, y), steering ±0.07, 90 steps, M = 100, left target), without
  a barrier (B0L) and with the 7 × 7 barrier (B7L).
* Policy: linear without bias, ``μ = w·õ`` with ``õ = ((o − 25)/25)·0.07``, Gaussian with fixed σ = 0.01; actions
  sampled, then clipped to ±0.07; the *clipped* action is the one scored by ``log π`` (as the reference).
* Loss: REINFORCE without baseline, ``L(w) = −mean_t[log π(a_t|s_t)·R(τ)]`` over a batch of whole episodes
  collected until more than ``steps_per_epoch`` steps (1000 for the surface, 100 for the paths).
* Surface: ``w ∈ [−1, 1.2]²`` on a 0.1 grid (23 × 23), the mean of 10 sampled batch losses per point, all grid
  points and samples vmapped in one jit. Paths: Adam (lr 1e-3) from w = (−0.75, 0.75) for 20 000 epochs, w logged
  every 100 epochs, B0R→B0L and B7R→B7L side by side in one program.

Writes ``landscape.png`` (3-D surfaces and contours with the paths) and ``landscape.npz``; prints a summary.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs import ToyNavigation

SIGMA = 0.01
OBS_SCALE = 0.07
W0 = (-0.75, 0.75)


def policy_mean(w: jax.Array, obs: jax.Array) -> jax.Array:
    """``w: f[2]``, ``obs: f[..., 2]`` -> steering mean ``f[...]``."""
    return jnp.sum(w * (obs - 25.0) / 25.0 * OBS_SCALE, axis=-1)


def log_prob(w, obs, action):
    mu = policy_mean(w, obs)
    return -0.5 * ((action - mu) / SIGMA) ** 2 - jnp.log(SIGMA) - 0.5 * jnp.log(2 * jnp.pi)


def max_episodes(steps_per_epoch: int) -> int:
    """Episodes to simulate so a batch of "> steps_per_epoch steps" always fits (episodes last ≥ 20 steps)."""
    return steps_per_epoch // 20 + 2


def sample_batch(env: ToyNavigation, w, params, key, steps_per_epoch: int):
    """Roll out ``max_episodes`` episodes (fixed shapes) and mark those the reference would have collected.

    Returns (obs f[E, T, 2], clipped actions f[E, T], step mask f[E, T], returns f[E])."""
    n_ep = max_episodes(steps_per_epoch)
    low, high = env.action_low, env.action_high

    def episode(key):
        state = env.reset(key, params)

        def body(carry, k):
            state, done = carry
            mu = policy_mean(w, state.obs)
            action = jnp.clip(mu + SIGMA * jax.random.normal(k, ()), low, high)
            nxt = env.step(state, action[None], params)
            live = ~done
            return (nxt, done | nxt.done), (state.obs, action, live, jnp.where(live, nxt.reward, 0.0))

        _, (obs, act, live, rew) = jax.lax.scan(body, (state, jnp.zeros((), bool)),
                                                jax.random.split(key, env.max_steps))
        return obs, act, live, rew.sum()

    obs, act, live, ret = jax.vmap(episode)(jax.random.split(key, n_ep))
    lengths = live.sum(axis=1)
    before = jnp.cumsum(lengths) - lengths  # steps collected before each episode starts
    included = before <= steps_per_epoch  # "until more than steps_per_epoch steps have been collected"
    mask = live & included[:, None]
    return jax.lax.stop_gradient(obs), jax.lax.stop_gradient(act), mask.astype(jnp.float32), ret


def batch_loss(w, batch) -> jax.Array:
    """REINFORCE without baseline: ``−mean over collected steps of log π(a|s)·R(τ)``."""
    obs, act, mask, ret = batch
    return -jnp.sum(log_prob(w, obs, act) * ret[:, None] * mask) / jnp.sum(mask)


def surface(env, params, ws: jax.Array, key, samples: int = 10, steps_per_epoch: int = 1000) -> jax.Array:
    """Mean of ``samples`` sampled batch losses at each ``w`` of ``ws: f[G, 2]`` -> ``f[G]`` (one jit)."""

    def at(w, k):
        keys = jax.random.split(k, samples)
        return jnp.mean(jax.vmap(lambda kk: batch_loss(w, sample_batch(env, w, params, kk, steps_per_epoch)))(keys))

    n = ws.shape[0]
    per = max(d for d in range(1, min(n, 64) + 1) if n % d == 0)  # lax.map over chunks bounds memory
    keys = jax.random.split(key, n).reshape(n // per, per)
    return jax.lax.map(lambda x: jax.vmap(at)(*x), (ws.reshape(n // per, per, 2), keys)).reshape(-1)


def finetune_path(env, params, key, epochs: int = 20000, log_every: int = 100, steps_per_epoch: int = 100,
                  lr: float = 1e-3):
    """Adam on the REINFORCE loss from ``W0``; returns ``w`` every ``log_every`` epochs,
    ``f[epochs//log_every+1, 2]``."""
    opt = optax.adam(lr)
    w = jnp.asarray(W0, jnp.float32)

    def epoch(carry, k):
        w, s = carry
        batch = sample_batch(env, w, params, k, steps_per_epoch)
        g = jax.grad(batch_loss)(w, batch)
        u, s = opt.update(g, s, w)
        return (w + u, s), None

    def block(carry, k):
        carry, _ = jax.lax.scan(epoch, carry, jax.random.split(k, log_every))
        return carry, carry[0]

    _, ws = jax.lax.scan(block, (w, opt.init(w)), jax.random.split(key, epochs // log_every))
    return jnp.concatenate([w[None], ws])


def compute(step: float = 0.1, samples: int = 10, epochs: int = 20000, seed: int = 0, log=print) -> dict:
    env = ToyNavigation()
    barrier = env.default_params()  # 7 x 7, left
    tasks = {"B0L": barrier.replace(barrier_mask=jnp.zeros_like(barrier.barrier_mask)), "B7L": barrier}
    axis = np.round(np.arange(-1.0, 1.2 + step / 2, step), 6)
    wx, wy = np.meshgrid(axis, axis, indexing="xy")
    ws = jnp.asarray(np.stack([wx.ravel(), wy.ravel()], -1), jnp.float32)
    key = jax.random.key(seed)
    stacked = jax.tree.map(lambda a, b: jnp.stack([a, b]), tasks["B0L"], tasks["B7L"])
    t0 = time.perf_counter()
    surf = jax.jit(jax.vmap(lambda p: surface(env, p, ws, key, samples)))(stacked)
    surf = np.asarray(jax.block_until_ready(surf)).reshape(2, len(axis), len(axis))
    t_surface = time.perf_counter() - t0
    log(f"surface: {len(axis)}x{len(axis)} grid x {samples} samples x 2 tasks in {t_surface:.1f}s")
    t0 = time.perf_counter()
    paths = jax.jit(jax.vmap(lambda p: finetune_path(env, p, jax.random.fold_in(key, 1), epochs)))(stacked)
    paths = np.asarray(jax.block_until_ready(paths))
    t_paths = time.perf_counter() - t0
    log(f"paths: {epochs} epochs x 2 tasks in {t_paths:.1f}s; ends B0L {paths[0, -1].round(2)}, "
        f"B7L {paths[1, -1].round(2)}")
    return {"axis": axis, "surface": surf, "paths": paths, "tasks": list(tasks), "t_surface": t_surface,
            "t_paths": t_paths}


def plot(result: dict, path: Path, n_points: int = 13) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axis, surf, paths = result["axis"], result["surface"], result["paths"]
    wx, wy = np.meshgrid(axis, axis, indexing="xy")
    fig = plt.figure(figsize=(11, 9))
    titles = {"B0L": "no barrier (B0R → B0L)", "B7L": "7×7 barrier (B7R → B7L)"}
    for i, name in enumerate(result["tasks"]):
        z = surf[i]
        idx = np.linspace(0, len(paths[i]) - 1, n_points).round().astype(int)
        pts = paths[i][idx]
        pts = pts[(pts[:, 1] <= 1.0)] if name == "B7L" else pts  # the reference drops points with w_y > 1
        ax = fig.add_subplot(2, 2, i + 1, projection="3d")
        ax.plot_surface(wx, wy, z, cmap="viridis", linewidth=0, antialiased=True, alpha=0.9)
        ax.set_title(f"loss surface, {titles[name]}")
        ax.set_xlabel("$w_x$")
        ax.set_ylabel("$w_y$")
        ax2 = fig.add_subplot(2, 2, i + 3)
        cs = ax2.contourf(wx, wy, z, levels=30, cmap="viridis")
        fig.colorbar(cs, ax=ax2)
        ax2.plot(pts[:, 0], pts[:, 1], "o-", color="tab:red", ms=3, lw=1.2, label="fine-tuning path")
        ax2.plot(*W0, "*", color="white", ms=12, mec="k", label="start (right-turning)")
        ax2.set_title(f"contours, {titles[name]}")
        ax2.set_xlabel("$w_x$")
        ax2.set_ylabel("$w_y$")
        ax2.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="results/landscape")
    ap.add_argument("--step", type=float, default=0.1, help="grid spacing of w (0.1: the paper's 23 x 23)")
    ap.add_argument("--samples", type=int, default=10, help="sampled batch losses averaged per grid point")
    ap.add_argument("--epochs", type=int, default=20000, help="fine-tuning epochs per path")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    result = compute(args.step, args.samples, args.epochs, args.seed, log)
    np.savez(out / "landscape.npz", **{k: v for k, v in result.items() if isinstance(v, np.ndarray)})
    fig = plot(result, out / "landscape.png")
    summary = {"figure": str(fig), "path_end_B0L": result["paths"][0, -1].tolist(),
               "path_end_B7L": result["paths"][1, -1].tolist(),
               "reference_ends": {"B0L": [-0.91, -0.72], "B7L": [0.98, 1.93]},
               "seconds": {"surface": result["t_surface"], "paths": result["t_paths"]}, "argv": vars(args)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
