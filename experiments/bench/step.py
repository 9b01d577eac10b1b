"""The PPO optimisation phase alone: our trainer's against a PureJaxRL-style one on the same batches.

    python -m experiments.bench.step [--runs 1 32] [--repeats 5] [--out bench_results/bench_step.json]

One update's optimisation (10 epochs × 16 minibatches of 64, the peers' setting of ``bench_ppo --config peers``)
on rollouts of Navigation 1, vmapped over ``--runs`` runs on one host device, compile excluded, best of
``--repeats``. Rows: ``Trainer.optimise`` (our loss with every term, Adam with traced coefficients, the non-finite
flag) and the peers' minibatch step written as in ``../shared/peers/purejax_ppo.py`` (a flax module with two
towers, ``optax.clip_by_global_norm`` + ``optax.adam``, policy and unclipped value loss only) on the same batches.
Prints a Markdown table and writes JSON."""

from __future__ import annotations

import argparse

from experiments.pipeline.hostdevices import use_host_devices


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, nargs="+", default=[1, 32])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("--out", default="bench_results/bench_step.json")
    args = ap.parse_args(argv)
    use_host_devices(1)

    import flax.linen as nn
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax

    import eieo_jax as ej
    import envs
    from eieo_jax import losses
    from experiments.bench.ppo import PEERS_HP, PEERS_OPTIONS, PEERS_STEPS
    from experiments.bench.lib import compile_and_time, machine_info, print_table, watchdog, write_json

    env = envs.Navigation1()
    cfg = ej.PPOConfig(total_steps=PEERS_STEPS, with_bss=False, **PEERS_OPTIONS)
    trainer = ej.make_train(env, cfg)
    target = env.make_params(barrier_size=1.0, homotopy="left")
    n_obs, n_act = env.obs_size, trainer.network.action_size

    class PeerActorCritic(nn.Module):  # purejax_ppo.py's network
        @nn.compact
        def __call__(self, x):
            dense = lambda n, g: nn.Dense(n, kernel_init=nn.initializers.orthogonal(g))  # noqa: E731
            a = nn.tanh(dense(64, np.sqrt(2))(nn.tanh(dense(64, np.sqrt(2))(x))))
            c = nn.tanh(dense(64, np.sqrt(2))(nn.tanh(dense(64, np.sqrt(2))(x))))
            log_std = self.param("log_std", nn.initializers.zeros, (n_act,))
            return dense(n_act, 0.01)(a), log_std, dense(1, 1.0)(c)[..., 0]

    peer_net = PeerActorCritic()
    peer_tx = optax.chain(optax.clip_by_global_norm(0.5), optax.adam(3e-4, eps=1e-5))

    def peer_optimise(key, batch: losses.PPOBatch):
        params = peer_net.init(key, jnp.zeros((n_obs,)))
        opt = peer_tx.init(params)

        def loss(params, mb):
            mean, log_std, v = peer_net.apply(params, mb.obs)
            lp = jnp.sum(-0.5 * ((mb.action - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), -1)
            adv = (mb.advantage - mb.advantage.mean()) / (mb.advantage.std() + 1e-8)
            ratio = jnp.exp(lp - mb.log_prob)
            pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 0.8, 1.2) * adv).mean()
            return pg + 0.5 * ((mb.ret - v) ** 2).mean()

        def epoch(carry, k):
            perm = jax.random.permutation(k, cfg.batch_size)
            mbs = jax.tree.map(lambda x: x[perm].reshape((cfg.n_minibatches, -1) + x.shape[1:]), batch)

            def step(carry, mb):
                params, opt = carry
                updates, opt = peer_tx.update(jax.grad(loss)(params, mb), opt, params)
                return (optax.apply_updates(params, updates), opt), None

            return jax.lax.scan(step, carry, mbs)[0], None

        params, _ = jax.lax.scan(epoch, (params, opt), jax.random.split(key, cfg.n_epochs))[0]
        return jax.tree.leaves(params)[0].sum()

    def ours(state, batch, run):
        params, *_ = trainer.optimise(state.params, state.opt_state, batch, run.hp, run.anchor_params,
                                      state.learner.key)
        return jax.tree.leaves(params)[0].sum()

    def batch_of(state, run):
        _, traj = trainer.collect(state.params, state.learner.env, run.target, state.learner.key)
        flat = losses.PPOBatch(obs=traj.obs, action=traj.action, log_prob=traj.log_prob, value=traj.value,
                               advantage=traj.reward, ret=traj.reward + traj.value)
        return jax.tree.map(lambda x: x.reshape((cfg.batch_size,) + x.shape[2:]), flat)

    rows = []
    for n_runs in args.runs:
        keys = jax.random.split(jax.random.key(0), n_runs)
        runs = ej.stack_runs([ej.make_run(trainer, k, "random", target, 60.0, base_hp=PEERS_HP) for k in keys])
        states, _ = jax.jit(jax.vmap(trainer.init))(keys, runs)
        batches = jax.jit(jax.vmap(batch_of))(states, runs)
        for name, fn, inputs in [("eieo-jax Trainer.optimise", ours, (states, batches, runs)),
                                 ("PureJaxRL-style minibatch step", peer_optimise, (keys, batches))]:
            with watchdog(args.timeout, f"bench_step {name} runs={n_runs}"):
                compile_s, best = compile_and_time(jax.jit(jax.vmap(fn)), *inputs, repeats=args.repeats)
            rows.append({"impl": name, "runs": n_runs, "compile_s": compile_s, "ms_per_update": best * 1e3,
                         "us_per_minibatch": best * 1e6 / (cfg.n_epochs * cfg.n_minibatches)})
            print(f"{name}, {n_runs} runs: {best * 1e3:.1f} ms per update", flush=True)
    table = print_table(rows, [("impl", "optimisation", "s"), ("runs", "runs", "d"),
                               ("compile_s", "compile (s)", ".1f"), ("ms_per_update", "ms / update", ".1f"),
                               ("us_per_minibatch", "µs / minibatch", ".0f")])
    write_json(args.out, {"benchmark": "step", "config": repr(cfg), "rows": rows, "table": table,
                          "machine": machine_info(), "argv": vars(args)})


if __name__ == "__main__":
    main()
