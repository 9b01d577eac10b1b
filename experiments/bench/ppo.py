"""Training throughput of the jitted, vmapped PPO (Random method): Navigation 1 (size-1 left target) or a table's
learner on its target task (``--env lunar|ant|fetch|feeding``: the settings of Tables 3, 5 and 4, e.g. the lander's
2-episode evaluation every 20 updates).

    python -m experiments.bench.ppo [--env nav1|lunar|ant|fetch|feeding] [--runs 1 8 32 128] [--steps 256000]
                                    [--devices N] [--bss] [--profile] [--config table|peers]

``--config peers`` is the side-by-side setting of ``../shared/peers/`` (SB3's PPO defaults with 128 steps per env:
8 envs, 10 epochs of 16 minibatches of 64, lr 3e-4, no entropy bonus, unclipped value loss, time-out
bootstrapping, 262,144 env steps per run) on Navigation 1 (7 observations, 1 action; the peers' car task has 5
and 1), with one deterministic evaluation every 16 updates (the peers evaluate only at the end).

For each number of vmapped runs: compile time (apart), wall time of the whole budget, env steps/s of training
(PPO updates and the per-update evaluation included; evaluation steps not counted as throughput), and peak
memory (XLA's temp allocation for the program and the process's peak RSS). The run axis is sharded over
``--devices`` forced CPU host devices (default: one per core); one run is ``train`` unvmapped, on one device.
``--bss`` compiles the BSS term in (the mixed program of Fine-tune/L²-SP/BSS/entropy); ``--profile`` times
rollout, optimisation and evaluation of one update apart, each compiled as its own program (its compile time
beside it says where the whole program's compile goes). Prints a Markdown table and writes JSON. Each case runs
under a watchdog (``--timeout``)."""

from __future__ import annotations

import argparse
import dataclasses
import resource

from experiments.pipeline.hostdevices import use_host_devices

#: the peers' PPO (``../shared/peers/README.md``): PPOConfig options and hyperparameters
PEERS_OPTIONS = dict(n_envs=8, n_steps=128, n_minibatches=16, n_epochs=10, bootstrap_truncation=True, eval_every=16)
PEERS_HP = dict(learning_rate=3e-4, ent_coef=0.0, vf_clip=1e9)  # vf_clip 1e9: SB3's clip_range_vf=None
PEERS_STEPS = 262_144

#: env -> (table module whose learner settings to use, success threshold, target class)
TABLE_ENVS = {"lunar": ("table3", 250.0, "L"), "ant": ("table5", 1200.0, "Up"), "fetch": ("table4", 10.0, "R"),
              "feeding": ("table5_feeding", 80.0, "Down")}


def _parse_args(argv):
    """The command line, checked, with the defaults that depend on it filled in."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", choices=["nav1", *TABLE_ENVS], default="nav1")
    ap.add_argument("--runs", type=int, nargs="+", default=[1, 8, 32, 128])
    ap.add_argument("--steps", type=int, default=None, help="env-step budget per run (256,000; peers: 262,144)")
    ap.add_argument("--config", choices=["table", "peers"], default="table",
                    help="the table's PPO settings (default) or the peers' (nav1 only)")
    ap.add_argument("--devices", type=int, default=None, help="CPU host devices (default: cores)")
    ap.add_argument("--bss", action="store_true", help="compile the BSS term into the program")
    ap.add_argument("--stages", type=int, default=1,
                    help="curriculum table rows K (K > 1 adds the per-update stage evaluation, as the sweep's mlp "
                         "group)")
    ap.add_argument("--eval-every", default=None, metavar="N|end",
                    help="updates between evaluations (default: the config's; 'end': one evaluation after the last "
                         "update, as the peers' scripts evaluate)")
    ap.add_argument("--eval-group", type=int, default=None, metavar="W",
                    help="queue each device's evaluation episodes over W workers (PPOConfig.eval_group; default: "
                         "the table's)")
    ap.add_argument("--profile", action="store_true", help="also time rollout / optimise / eval of one update")
    ap.add_argument("--profile-runs", type=int, default=32)
    ap.add_argument("--timeout", type=float, default=1200.0, help="seconds per case before aborting")
    ap.add_argument("--distributed", default=None, metavar="HOST:PORT,N,I",
                    help="join a multi-process run (jax.distributed; the run axis spans every process's devices; "
                         "process 0 writes the JSON); experiments.bench.distributed launches it on loopback")
    ap.add_argument("--out", default=None, help="JSON path (default bench_results/bench_ppo[_<env>].json)")
    args = ap.parse_args(argv)
    if args.config == "peers" and args.env != "nav1":
        ap.error("--config peers runs on nav1 only")
    if args.profile and args.distributed:
        ap.error("--profile runs in one process; drop --distributed")
    args.steps = args.steps or (PEERS_STEPS if args.config == "peers" else 256_000)
    suffix = ("" if args.env == "nav1" else "_" + args.env) + ("_peers" if args.config == "peers" else "")
    args.out = args.out or f"bench_results/bench_ppo{suffix}.json"
    return args


def main(argv=None):
    args = _parse_args(argv)
    use_host_devices(args.devices)

    import jax
    from jax.sharding import NamedSharding, PartitionSpec as P

    import eieo_jax as ej
    import envs
    from experiments.bench.lib import (Timer, machine_info, mlp_matmul_gflops, watchdog,
                                      write_json)
    from experiments.pipeline.hostdevices import init_distributed
    from experiments.pipeline.runner import fetch, per_device, put, run_mesh

    process, n_processes = init_distributed(args.distributed)
    n_dev = jax.device_count()  # every process's devices

    hp, options = {}, {}
    if args.env in TABLE_ENVS:  # the table's learner on its target task
        import importlib

        module, threshold, homotopy = TABLE_ENVS[args.env]
        table = importlib.import_module(f"experiments.tables.{module}").TABLE
        env, options, hp = envs.make(args.env, **getattr(table, "default_env_options", {})), table.ppo_options, table.hp
        target = env.make_params(homotopy=homotopy)
    else:
        env, threshold = envs.Navigation1(), 60.0
        target = env.make_params(barrier_size=1.0, homotopy="left")
        if args.config == "peers":
            options, hp = PEERS_OPTIONS, PEERS_HP
    config = ej.PPOConfig(total_steps=args.steps, with_bss=args.bss, n_stages=args.stages, **options)
    if args.eval_group is not None:
        config = dataclasses.replace(config, eval_group=args.eval_group)
    if args.eval_every is not None:
        every = config.n_updates if args.eval_every == "end" else int(args.eval_every)
        config = dataclasses.replace(config, eval_every=every)
    trainer = ej.make_train(env, config)
    mesh = run_mesh()

    def batch(n_runs):
        keys = jax.random.split(jax.random.key(0), n_runs)
        runs = ej.stack_runs([ej.make_run(trainer, k, "random", target, threshold, base_hp=hp) for k in keys])
        if n_runs == 1 and n_processes == 1:  # one device, not a copy of the run on each
            return jax.device_put((keys, runs), jax.devices()[0]), 1
        spec = P("runs") if n_runs % n_dev == 0 else P()
        return put((keys, runs), NamedSharding(mesh, spec)), (n_dev if spec == P("runs") else 1)

    def summarise(out):  # keep what leaves the program small
        return out.history.target.ret, out.final.solved_at

    # per device (experiments.pipeline.runner.per_device, as the sweep) when the runs divide over the devices
    sharded = per_device(lambda k, r: summarise(trainer.train(k, r)))
    replicated = jax.jit(lambda k, r: summarise(jax.vmap(trainer.train)(k, r)))
    # one run: ``train`` unvmapped, as a notebook would call it (and rejax's script at one seed)
    single = jax.jit(lambda k, r: jax.tree.map(lambda x: x[None], summarise(
        trainer.train(k[0], jax.tree.map(lambda x: x[0], r)))))
    # the ceiling beside each row, measured right after it (this machine's speed drifts): the same FLOPs as small
    # matmuls at a minibatch step's shapes, the row's runs vmapped on its devices, in a scan
    widths = (env.obs_size, *config.network.hidden)
    towers = [(*widths, trainer.network.action_size), (*widths, 1)]
    probe_steps = max(160, config.n_epochs * config.n_minibatches)

    def shaped_probe(n_runs, used):
        if used == n_dev:
            return mlp_matmul_gflops(towers, config.minibatch_size, n_runs, probe_steps, 5, per_device,
                                     lambda tree: put(tree, NamedSharding(mesh, P("runs"))))
        return mlp_matmul_gflops(towers, config.minibatch_size, n_runs, probe_steps, 5)

    rows = []
    for n_runs in args.runs:
        (keys, runs), used = batch(n_runs)
        train = single if n_runs == 1 else (sharded if used == n_dev else replicated)
        with watchdog(args.timeout, f"bench_ppo runs={n_runs}"):
            with Timer() as tc:
                compiled = train.lower(keys, runs).compile()
            with Timer() as tr:
                ret, solved_at = fetch(jax.block_until_ready(compiled(keys, runs)))
        mem = compiled.memory_analysis()
        total = n_runs * config.n_updates * config.batch_size
        rows.append({
            "runs": n_runs, "devices": used, "processes": n_processes,
            "steps_per_run": config.n_updates * config.batch_size,
            "compile_s": tc.seconds, "run_s": tr.seconds, "steps_per_s": total / tr.seconds,
            "temp_mib": getattr(mem, "temp_size_in_bytes", 0) / 2**20,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "solved": int((solved_at >= 0).sum()),
            "shaped_gflops": shaped_probe(n_runs, used),
        })
        print(f"runs={n_runs}: {rows[-1]['steps_per_s']:,.0f} env steps/s, compile {tc.seconds:.1f}s, "
              f"run {tr.seconds:.1f}s, solved {rows[-1]['solved']}/{n_runs}", flush=True)
    flops, peak, shaped, table = _report(rows, trainer, threshold)
    if process != 0:  # one process writes
        return
    payload = {"benchmark": "ppo", "env": repr(env), "config": repr(config), "hp": hp, "rows": rows, "table": table,
               "flops_per_env_step": flops, "matmul_gflops": peak,
               "matmul_at_shapes_gflops": {f"{n} runs, {d} devices": g for (n, d), g in shaped.items()},
               "machine": machine_info(), "argv": vars(args)}
    if args.profile:
        with watchdog(args.timeout, "bench_ppo profile"):
            whole = [r for r in rows if r["runs"] == args.profile_runs]
            whole_ms = whole[0]["run_s"] / config.n_updates * 1e3 if whole else None
            payload["profile"] = profile(trainer, target, args.profile_runs, mesh, n_dev, threshold, hp=hp,
                                         whole_ms=whole_ms)
    write_json(args.out, payload)


def _report(rows: list, trainer, threshold: float):
    """Each row's FLOP rate against the matmul ceilings, printed with the table; ``(flops, peak, shaped, table)``."""
    from experiments.bench.lib import matmul_gflops, print_table

    config = trainer.config
    widths = (trainer.env.obs_size, *config.network.hidden)
    towers = [(*widths, trainer.network.action_size), (*widths, 1)]
    probe_steps = max(160, config.n_epochs * config.n_minibatches)
    flops = ppo_flops_per_env_step(trainer)
    peak = matmul_gflops()
    shaped = {(r["runs"], r["devices"]): r["shaped_gflops"] for r in rows}
    for r in rows:
        r["gflops"] = flops * r["steps_per_s"] / 1e9
        r["of_matmul"] = r["gflops"] / peak  # the probe's one matmul already spreads over every core
        r["of_shaped"] = r["gflops"] / r["shaped_gflops"]
    print(f"model FLOPs per training env step: {flops:,.0f} (rollout, {config.n_epochs} epochs of forward+backward, "
          f"evaluation); dense f32 matmul on this CPU: {peak:.1f} GFLOP/s (one {1024}² · {1024}² product, which XLA "
          f"spreads over every core, so it is the machine's, whatever the row's devices); at a "
          f"minibatch step's shapes ({config.minibatch_size} samples through {towers}, the row's runs vmapped on "
          f"its devices, a scan of {probe_steps} steps, linear towers): "
          + ", ".join(f"{g:.1f} GFLOP/s for {n} run(s) on {d} device(s)" for (n, d), g in shaped.items()),
          flush=True)
    table = print_table(rows, [
        ("runs", "runs", "d"), ("processes", "processes", "d"), ("devices", "devices", "d"),
        ("steps_per_run", "steps/run", ",d"),
        ("compile_s", "compile (s)", ".1f"), ("run_s", "run (s)", ".1f"), ("steps_per_s", "env steps/s", ",.0f"),
        ("temp_mib", "XLA temp (MiB)", ".1f"), ("peak_rss_mib", "peak RSS (MiB)", ".0f"),
        ("solved", f"runs ≥ {threshold:g}", "d"), ("gflops", "GFLOP/s", ".2f"), ("of_matmul", "of matmul", ".1%"),
        ("shaped_gflops", "matmul at its shapes (GFLOP/s)", ".1f"), ("of_shaped", "of that", ".1%")])
    return flops, peak, shaped, table


def ppo_flops_per_env_step(trainer) -> float:
    """Dense-layer FLOPs (2 per multiply-add) per training env step of the reference MLP: the rollout's forward pass
    of both towers, ``n_epochs`` forward+backward passes (3× a forward) over every sample, and the evaluation's
    policy forward passes (``eval_episodes × max_steps`` per evaluation, twice with a curriculum), spread over
    the ``eval_every × batch_size`` steps between evaluations. Elementwise work (Adam, tanh, the loss) is not
    counted."""
    cfg, env = trainer.config, trainer.env
    widths = (env.obs_size, *cfg.network.hidden)
    hidden = sum(a * b for a, b in zip(widths[:-1], widths[1:]))
    pi = 2 * (hidden + widths[-1] * trainer.network.action_size)
    vf = 2 * (hidden + widths[-1])
    evals = cfg.eval_episodes * env.max_steps * (2 if cfg.n_stages > 1 else 1)
    return (pi + vf) * (1 + 3 * cfg.n_epochs) + pi * evals / (cfg.eval_every * cfg.batch_size)


def profile(trainer, target, n_runs, mesh, n_dev, threshold=60.0, n_iter=50, hp=None, whole_ms=None) -> dict:
    """Per-update wall time of the rollout, the optimisation and the evaluation, each in its own program
    (state carried through the loop so XLA cannot hoist anything). ``whole_ms``: the whole ``train``'s time per
    update for the same batch, if measured; the difference is what runs outside the three phases."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec as P

    import eieo_jax as ej
    from eieo_jax import losses
    from experiments.bench.lib import Timer, print_table
    from experiments.pipeline.runner import per_device

    keys = jax.random.split(jax.random.key(0), n_runs)
    runs = ej.stack_runs([ej.make_run(trainer, k, "random", target, threshold, base_hp=hp) for k in keys])
    keys, runs = jax.device_put((keys, runs), NamedSharding(mesh, P("runs") if n_runs % n_dev == 0 else P()))
    # as the sweep runs them (experiments.pipeline.runner.per_device) when the runs divide over the devices
    batched = (lambda f: per_device(f, mesh)) if n_runs % n_dev == 0 else (lambda f: jax.jit(jax.vmap(f)))
    states, _ = batched(trainer.init)(keys, runs)
    cfg = trainer.config

    def collect(state, run):
        def body(s, _):
            key, k = jax.random.split(s.key)
            env, traj = trainer.collect(s.params, s.env, run.target, k)
            return s.replace(env=env, key=key), traj.reward.sum()
        return jax.lax.scan(body, state.learner, None, length=n_iter)[1]

    def optimise(state, run):
        env, traj = trainer.collect(state.params, state.learner.env, run.target, state.learner.key)
        flat = losses.PPOBatch(obs=traj.obs, action=traj.action, log_prob=traj.log_prob, value=traj.value,
                               advantage=traj.reward, ret=traj.reward + traj.value)
        flat = jax.tree.map(lambda x: x.reshape((cfg.batch_size,) + x.shape[2:]), flat)

        def body(c, k):
            params, opt = c
            params, opt, terms, _ = trainer.optimise(params, opt, flat, run.hp, run.anchor_params, k)
            return (params, opt), terms.total
        return jax.lax.scan(body, (state.params, state.opt_state), jax.random.split(state.learner.key, n_iter))[1]

    def evaluate(state, run):
        def body(params, k):
            summary = trainer.evaluate(params, run.target, k)
            # perturb the params by the result so every iteration's evaluation is distinct work
            return jax.tree.map(lambda p: p + 1e-9 * summary.ret, params), summary.ret
        return jax.lax.scan(body, state.params, jax.random.split(state.learner.key, n_iter))[1]

    rows = []
    env = trainer.env
    for name, fn in [(f"rollout ({cfg.n_steps} steps)", collect),
                     (f"optimise ({cfg.n_epochs} epochs x {cfg.n_minibatches} minibatches)", optimise),
                     (f"evaluate ({cfg.eval_episodes} episode(s), {env.max_steps} steps; every {cfg.eval_every} "
                      "update(s))", evaluate)]:
        with Timer() as tc:
            compiled = batched(fn).lower(states, runs).compile()
        jax.block_until_ready(compiled(states, runs))
        with Timer() as t:
            jax.block_until_ready(compiled(states, runs))
        rows.append({"part": name, "ms_per_update": t.seconds / n_iter * 1e3, "compile_s": tc.seconds})
    rows[-1]["ms_per_update"] /= cfg.eval_every  # per update: one evaluation every eval_every updates
    rows[1]["us_per_minibatch"] = rows[1]["ms_per_update"] * 1e3 / (cfg.n_epochs * cfg.n_minibatches)
    total = sum(r["ms_per_update"] for r in rows)
    if whole_ms is not None:  # the whole train() of the same batch: what the phases leave out
        rows.append({"part": "outside the phases (stage rule, records, copies)", "ms_per_update": whole_ms - total})
        rows.append({"part": "whole train (per update)", "ms_per_update": whole_ms})
        total = whole_ms
    for r in rows:
        r["share"] = r["ms_per_update"] / total
    print(f"profile, {n_runs} vmapped runs:")
    print_table(rows, [("part", "part", "s"), ("ms_per_update", "ms / update", ".2f"),
                       ("us_per_minibatch", "µs / minibatch step", ".0f"), ("share", "share", ".0%"),
                       ("compile_s", "compile of the part alone (s)", ".1f")])
    return {"runs": n_runs, "rows": rows}


if __name__ == "__main__":
    main()
