"""Environment throughput: env steps per second for B vmapped envs inside one ``lax.scan``.

    python -m experiments.bench.env [--env nav1|nav2|lunar] [--envs 1 256 4096] [--steps 1000] [--devices N]

Each case compiles once (reported apart), then runs ``--repeats`` times; the batch axis is sharded over
``--devices`` forced CPU host devices (default: one per core). Actions are uniform random, envs auto-reset.
Prints a Markdown table and writes JSON."""

from __future__ import annotations

import argparse

from experiments.pipeline.hostdevices import use_host_devices


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="nav1", help="registered env name (envs.REGISTRY)")
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 256, 4096])
    ap.add_argument("--steps", type=int, default=1000, help="scan length per run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--devices", type=int, default=None, help="CPU host devices (default: cores)")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per case before aborting")
    ap.add_argument("--out", default=None, help="JSON path (default bench_results/bench_env[_<env>].json)")
    args = ap.parse_args(argv)
    args.out = args.out or f"bench_results/bench_env{'' if args.env == 'nav1' else '_' + args.env}.json"
    n_dev = use_host_devices(args.devices)

    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

    import envs
    from experiments.bench.lib import Timer, machine_info, print_table, watchdog, write_json

    env = envs.AutoReset(envs.make(args.env))
    params = env.make_params(barrier_size=3.0) if args.env == "nav1" else env.default_params()
    mesh = Mesh(jax.devices(), ("runs",))
    space = env.action_space

    def policy(obs, key):
        return jax.vmap(lambda k: space.sample(k, obs.dtype))(jax.random.split(key, obs.shape[0]))

    rows = []
    for n_envs in args.envs:
        shard = n_envs % n_dev == 0 and n_dev > 1
        sharding = NamedSharding(mesh, P("runs")) if shard else NamedSharding(mesh, P())

        def run(keys, n_steps=args.steps):
            states = envs.batch_reset(env, keys, params)
            final, traj = envs.rollout(env, policy, states, params, keys[0], n_steps)
            return final.obs.sum() + traj.reward.sum()  # reduce so nothing large leaves the program

        keys = jax.device_put(jax.random.split(jax.random.key(0), n_envs), sharding)
        with watchdog(args.timeout, f"bench_env n_envs={n_envs}"):
            with Timer() as tc:
                compiled = jax.jit(run).lower(keys).compile()
            jax.block_until_ready(compiled(keys))  # warm-up
            times = []
            for _ in range(args.repeats):
                with Timer() as tr:
                    jax.block_until_ready(compiled(keys))
                times.append(tr.seconds)
        best = min(times)
        rows.append({"n_envs": n_envs, "steps": args.steps, "devices": n_dev if shard else 1,
                     "compile_s": tc.seconds, "run_s": best,
                     "steps_per_s": n_envs * args.steps / best})
    table = print_table(rows, [("n_envs", "envs", "d"), ("devices", "devices", "d"), ("steps", "scan steps", "d"),
                               ("compile_s", "compile (s)", ".2f"), ("run_s", "run (s)", ".4f"),
                               ("steps_per_s", "env steps/s", ",.0f")])
    write_json(args.out, {"benchmark": "env", "env": repr(env.env), "rows": rows, "table": table,
                          "machine": machine_info(), "argv": vars(args)})


if __name__ == "__main__":
    main()
