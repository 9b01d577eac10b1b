"""MJX Ant throughput beside Brax's own MJX Ant, in one process (so the ratio holds on any machine).

    python -m experiments.bench.ant [--envs 256] [--steps 100] [--devices N] [--out PATH]

Rows: ``envs.Ant`` with auto-reset (what the trainer steps: physics, contact forces, the observation, the
paper's reward terms), the same model's bare physics (``n_substeps`` MJX steps per env step, no env logic), and
Brax 0.14's ``ant`` env on its ``mjx`` backend (Newton 1 / 4, ``eulerdamp`` off, as ours; no auto-reset). Uniform
random actions, ``--envs`` per device with the batch sharded over ``--devices`` forced host devices; compile
excluded. Prints a Markdown table and writes JSON. Brax is optional: without it its row is skipped."""

from __future__ import annotations

import argparse

from experiments.pipeline.hostdevices import use_host_devices


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=256, help="envs per device")
    ap.add_argument("--steps", type=int, default=100, help="env steps per timed run")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--devices", type=int, default=None, help="CPU host devices (default: cores)")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per case before aborting")
    ap.add_argument("--out", default="bench_results/bench_ant.json")
    args = ap.parse_args(argv)
    n_dev = use_host_devices(args.devices)

    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

    import envs
    from envs.ant import Ant
    from experiments.bench.lib import compile_and_time, machine_info, print_table, watchdog, write_json

    mesh = Mesh(jax.devices(), ("runs",))
    sharding = NamedSharding(mesh, P("runs"))
    b, t = args.envs, args.steps
    ant = Ant()
    params = ant.default_params()

    def ours(key):
        env = envs.AutoReset(ant)
        states = envs.batch_reset(env, jax.random.split(key, b), params)
        step = jax.vmap(env.step, in_axes=(0, 0, None))

        def body(s, k):
            return step(s, jax.random.uniform(k, (b, ant.action_size), minval=-1.0, maxval=1.0), params), None

        final, _ = jax.lax.scan(body, states, jax.random.split(key, t))
        return final.reward.sum()

    def physics(key):
        s = envs.batch_reset(ant, jax.random.split(key, b), params).env_state.physics

        def body(ps, k):
            a = jax.random.uniform(k, (b, ant.action_size), minval=-1.0, maxval=1.0)
            d = jax.vmap(lambda p, u: ant.physics(p, ctrl=u))(ps, a)
            return ps.replace(qpos=d.qpos, qvel=d.qvel), None

        final, _ = jax.lax.scan(body, s, jax.random.split(key, t))
        return final.qpos.sum()

    cases = [("envs.Ant (auto-reset, reward, contact forces)", ours), ("envs.Ant bare physics", physics)]
    try:
        from brax import envs as brax_envs

        brax_ant = brax_envs.get_environment("ant", backend="mjx")

        def brax(key):
            s = jax.vmap(brax_ant.reset)(jax.random.split(key, b))

            def body(s, k):
                return jax.vmap(brax_ant.step)(s, jax.random.uniform(k, (b, 8), minval=-1.0, maxval=1.0)), None

            final, _ = jax.lax.scan(body, s, jax.random.split(key, t))
            return final.reward.sum()

        cases.append(("Brax 0.14 ant, mjx backend (no auto-reset)", brax))
    except ImportError:
        print("brax not installed: its row is skipped", flush=True)

    keys = jax.device_put(jax.random.split(jax.random.key(0), n_dev), sharding)
    rows = []
    for name, fn in cases:
        run = jax.jit(jax.vmap(fn), in_shardings=sharding, out_shardings=sharding)
        with watchdog(args.timeout, f"bench_ant {name}"):
            compile_s, best = compile_and_time(run, keys, repeats=args.repeats)
        rows.append({"case": name, "envs": b * n_dev, "devices": n_dev, "compile_s": compile_s,
                     "steps_per_s": b * n_dev * t / best})
        print(f"{name}: {rows[-1]['steps_per_s']:,.0f} env steps/s", flush=True)
    table = print_table(rows, [("case", "case", "s"), ("envs", "envs", "d"), ("devices", "devices", "d"),
                               ("compile_s", "compile (s)", ".1f"), ("steps_per_s", "env steps/s", ",.0f")])
    write_json(args.out, {"benchmark": "ant", "env": repr(ant), "rows": rows, "table": table,
                          "machine": machine_info(), "argv": vars(args)})


if __name__ == "__main__":
    main()
