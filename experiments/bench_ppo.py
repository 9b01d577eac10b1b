"""Training throughput of the jitted, vmapped PPO (Random method): Navigation 1 (size-1 left target) or a table's
learner on its target task (``--env lunar|ant|fetch|feeding``: the settings of Tables 3, 5 and 4, e.g. the lander's 2-episode
evaluation every 20 updates).

    python -m experiments.bench_ppo [--env nav1|lunar|ant|fetch|feeding] [--runs 1 8 32 128] [--steps 256000] [--devices N]
                                    [--bss] [--profile]

For each number of vmapped runs: compile time (apart), wall time of the whole budget, env steps/s of training
(PPO updates and the per-update evaluation included; evaluation steps not counted as throughput), and peak
memory (XLA's temp allocation for the program and the process's peak RSS). The run axis is sharded over
``--devices`` forced CPU host devices (default: one per core). ``--bss`` compiles the BSS term in (the mixed
program of Fine-tune/L²-SP/BSS/entropy); ``--profile`` times rollout, optimisation and evaluation of one update
apart. Prints a Markdown table and writes JSON. Each case runs under a watchdog (``--timeout``)."""

from __future__ import annotations

import argparse
import resource

from experiments.hostdevices import use_host_devices

#: env -> (table module whose learner settings to use, success threshold, target class)
TABLE_ENVS = {"lunar": ("table3", 250.0, "L"), "ant": ("table5", 1200.0, "Up"), "fetch": ("table4", 10.0, "R"),
              "feeding": ("table5_feeding", 80.0, "Down")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", choices=["nav1", *TABLE_ENVS], default="nav1")
    ap.add_argument("--runs", type=int, nargs="+", default=[1, 8, 32, 128])
    ap.add_argument("--steps", type=int, default=256_000, help="env-step budget per run")
    ap.add_argument("--devices", type=int, default=None, help="CPU host devices (default: cores)")
    ap.add_argument("--bss", action="store_true", help="compile the BSS term into the program")
    ap.add_argument("--stages", type=int, default=1,
                    help="curriculum table rows K (K > 1 adds the per-update stage evaluation, as the sweep's mlp group)")
    ap.add_argument("--profile", action="store_true", help="also time rollout / optimise / eval of one update")
    ap.add_argument("--profile-runs", type=int, default=32)
    ap.add_argument("--timeout", type=float, default=1200.0, help="seconds per case before aborting")
    ap.add_argument("--out", default=None, help="JSON path (default bench_results/bench_ppo[_<env>].json)")
    args = ap.parse_args(argv)
    args.out = args.out or f"bench_results/bench_ppo{'' if args.env == 'nav1' else '_' + args.env}.json"
    n_dev = use_host_devices(args.devices)

    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

    import eieo_jax as ej
    import envs
    from experiments.benchlib import Timer, machine_info, print_table, watchdog, write_json

    hp, options = {}, {}
    if args.env in TABLE_ENVS:  # the table's learner on its target task
        import importlib

        module, threshold, homotopy = TABLE_ENVS[args.env]
        table = importlib.import_module(f"experiments.{module}").TABLE
        env, options, hp = envs.make(args.env), table.ppo_options, table.hp
        target = env.make_params(homotopy=homotopy)
    else:
        env, threshold = envs.Navigation1(), 60.0
        target = env.make_params(barrier_size=1.0, homotopy="left")
    config = ej.PPOConfig(total_steps=args.steps, with_bss=args.bss, n_stages=args.stages, **options)
    trainer = ej.make_train(env, config)
    mesh = Mesh(jax.devices(), ("runs",))

    def batch(n_runs):
        keys = jax.random.split(jax.random.key(0), n_runs)
        runs = ej.stack_runs([ej.make_run(trainer, k, "random", target, threshold, base_hp=hp) for k in keys])
        spec = P("runs") if n_runs % n_dev == 0 else P()
        return jax.device_put((keys, runs), NamedSharding(mesh, spec)), (n_dev if spec == P("runs") else 1)

    def summarise(out):  # keep what leaves the program small
        return out.history.target.ret, out.final.solved_at

    train = jax.jit(lambda k, r: summarise(jax.vmap(trainer.train)(k, r)))
    rows = []
    for n_runs in args.runs:
        (keys, runs), used = batch(n_runs)
        with watchdog(args.timeout, f"bench_ppo runs={n_runs}"):
            with Timer() as tc:
                compiled = train.lower(keys, runs).compile()
            with Timer() as tr:
                ret, solved_at = jax.block_until_ready(compiled(keys, runs))
        mem = compiled.memory_analysis()
        total = n_runs * config.n_updates * config.batch_size
        rows.append({
            "runs": n_runs, "devices": used, "steps_per_run": config.n_updates * config.batch_size,
            "compile_s": tc.seconds, "run_s": tr.seconds, "steps_per_s": total / tr.seconds,
            "temp_mib": getattr(mem, "temp_size_in_bytes", 0) / 2**20,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "solved": int((solved_at >= 0).sum()),
        })
        print(f"runs={n_runs}: {rows[-1]['steps_per_s']:,.0f} env steps/s, compile {tc.seconds:.1f}s, "
              f"run {tr.seconds:.1f}s, solved {rows[-1]['solved']}/{n_runs}", flush=True)
    table = print_table(rows, [
        ("runs", "runs", "d"), ("devices", "devices", "d"), ("steps_per_run", "steps/run", ",d"),
        ("compile_s", "compile (s)", ".1f"), ("run_s", "run (s)", ".1f"), ("steps_per_s", "env steps/s", ",.0f"),
        ("temp_mib", "XLA temp (MiB)", ".1f"), ("peak_rss_mib", "peak RSS (MiB)", ".0f"),
        ("solved", f"runs ≥ {threshold:g}", "d")])
    payload = {"benchmark": "ppo", "env": repr(env), "config": repr(config), "rows": rows, "table": table,
               "machine": machine_info(), "argv": vars(args)}
    if args.profile:
        with watchdog(args.timeout, "bench_ppo profile"):
            payload["profile"] = profile(trainer, target, args.profile_runs, mesh, n_dev, threshold)
    write_json(args.out, payload)


def profile(trainer, target, n_runs, mesh, n_dev, threshold=60.0, n_iter=50) -> dict:
    """Per-update wall time of the rollout, the optimisation and the evaluation, each in its own program
    (state carried through the loop so XLA cannot hoist anything)."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec as P

    import eieo_jax as ej
    from eieo_jax import losses
    from experiments.benchlib import Timer, print_table

    keys = jax.random.split(jax.random.key(0), n_runs)
    runs = ej.stack_runs([ej.make_run(trainer, k, "random", target, threshold) for k in keys])
    keys, runs = jax.device_put((keys, runs), NamedSharding(mesh, P("runs") if n_runs % n_dev == 0 else P()))
    states, _ = jax.jit(jax.vmap(trainer.init))(keys, runs)
    cfg = trainer.config

    def collect(state, run):
        def body(s, _):
            key, k = jax.random.split(s.key)
            env, traj = trainer._collect(s.params, s.env, run.target, k)
            return s.replace(env=env, key=key), traj.reward.sum()
        return jax.lax.scan(body, state, None, length=n_iter)[1]

    def optimise(state, run):
        env, traj = trainer._collect(state.params, state.env, run.target, state.key)
        flat = losses.PPOBatch(obs=traj.obs, action=traj.action, log_prob=traj.log_prob, value=traj.value,
                               advantage=traj.reward, ret=traj.reward + traj.value)
        flat = jax.tree.map(lambda x: x.reshape((cfg.batch_size,) + x.shape[2:]), flat)

        def body(c, k):
            params, opt = c
            params, opt, terms, _ = trainer._optimise(params, opt, flat, run, k)
            return (params, opt), terms.total
        return jax.lax.scan(body, (state.params, state.opt_state), jax.random.split(state.key, n_iter))[1]

    def evaluate(state, run):
        def body(params, k):
            summary = trainer.evaluate(params, run.target, k)
            # perturb the params by the result so every iteration's evaluation is distinct work
            return jax.tree.map(lambda p: p + 1e-9 * summary.ret, params), summary.ret
        return jax.lax.scan(body, state.params, jax.random.split(state.key, n_iter))[1]

    rows = []
    env = trainer.env
    for name, fn in [(f"rollout ({cfg.n_steps} steps)", collect),
                     (f"optimise ({cfg.n_epochs} epochs x {cfg.n_minibatches} minibatches)", optimise),
                     (f"evaluate ({cfg.eval_episodes} episode(s), {env.max_steps} steps; every {cfg.eval_every} "
                      "update(s))", evaluate)]:
        compiled = jax.jit(jax.vmap(fn)).lower(states, runs).compile()
        jax.block_until_ready(compiled(states, runs))
        with Timer() as t:
            jax.block_until_ready(compiled(states, runs))
        rows.append({"part": name, "ms_per_update": t.seconds / n_iter * 1e3})
    rows[-1]["ms_per_update"] /= cfg.eval_every  # per update: one evaluation every eval_every updates
    total = sum(r["ms_per_update"] for r in rows)
    for r in rows:
        r["share"] = r["ms_per_update"] / total
    print(f"profile, {n_runs} vmapped runs:")
    print_table(rows, [("part", "part", "s"), ("ms_per_update", "ms / update", ".2f"), ("share", "share", ".0%")])
    return {"runs": n_runs, "rows": rows}


if __name__ == "__main__":
    main()
