"""What a lent accelerator runs: every physics env's (MJX, and the kinematic arms) throughput at a large batch, a short
PPO on it, and the projected
wall time of its paper table on this device.

    python -m experiments.bench.gpu_check [--envs 4096] [--runs 64] [--quick]      (or: make gpu-check)

On a CPU it runs too (with ``--quick``: small batches; ``tests/experiments/bench/test_gpu_check.py``, marked
slow). Prints a table and writes JSON (``bench_results/gpu_check.json``). Every case runs under a watchdog."""

from __future__ import annotations

import argparse

#: MJX env name -> (table module, its label, runs in the full table, env steps per run, target homotopy, threshold)
TABLES = {"lunar": ("table3", "Table 3 (lunar)", 2 * 7 * 10 + 2 * 4, 300_000, "L", 250.0),
          "ant": ("table5", "Table 5 Ant (paper budget)", 7 * 10 + 2, 10_000_000, "Up", 1200.0),
          "fetch": ("table4", "Table 4 (fetch)", 2 * 6 * 5 + 2 * 2, 512_000, "R", 10.0),
          "feeding": ("table5_feeding", "Table 5 Feeding (paper budget)", 6 * 10 + 2 + 2 * 3, 2_000_000, "Down",
                      80.0)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=4096, help="vmapped envs for the env-throughput case")
    ap.add_argument("--runs", type=int, default=64, help="vmapped PPO runs for the training case")
    ap.add_argument("--steps", type=int, default=200, help="scan length of the env case")
    ap.add_argument("--ppo-steps", type=int, default=25_600, help="env steps per PPO run")
    ap.add_argument("--quick", action="store_true", help="small batches (a CPU smoke test, not a measurement)")
    ap.add_argument("--timeout", type=float, default=900.0)
    ap.add_argument("--out", default="bench_results/gpu_check.json")
    args = ap.parse_args(argv)
    if args.quick:
        args.envs, args.runs, args.steps, args.ppo_steps = 8, 2, 20, 2560

    import jax

    import eieo_jax as ej
    import envs
    import importlib

    from experiments.bench.lib import Timer, machine_info, print_table, watchdog, write_json

    rows = []
    for name, (module, table, n_runs, per_run, homotopy, threshold) in TABLES.items():
        tdef = importlib.import_module(f"experiments.tables.{module}").TABLE
        env = envs.AutoReset(envs.make(name, **getattr(tdef, "default_env_options", {})))
        params = env.default_params()
        space = env.action_space

        def rollout(keys):
            states = envs.batch_reset(env, keys, params)

            def policy(obs, key):
                return jax.vmap(lambda k: space.sample(k, obs.dtype))(jax.random.split(key, obs.shape[0]))

            final, traj = envs.rollout(env, policy, states, params, keys[0], args.steps)
            return final.obs.sum() + traj.reward.sum()

        keys = jax.random.split(jax.random.key(0), args.envs)
        with watchdog(args.timeout, f"gpu_check env {name}"):
            with Timer() as tc:
                compiled = jax.jit(rollout).lower(keys).compile()
            jax.block_until_ready(compiled(keys))
            with Timer() as tr:
                jax.block_until_ready(compiled(keys))
        env_rate = args.envs * args.steps / tr.seconds

        opts = {"eval_every": 1, "n_envs": 1, "n_steps": 128, **tdef.ppo_options}
        period = opts["eval_every"] * opts["n_envs"] * opts["n_steps"]  # at least one evaluation period
        cfg = ej.PPOConfig(total_steps=max(args.ppo_steps, period), with_bss=False, **tdef.ppo_options)
        trainer = ej.make_train(env.env, cfg)
        target = env.env.make_params(homotopy=homotopy)
        run_keys = jax.random.split(jax.random.key(1), args.runs)
        runs = ej.stack_runs([ej.make_run(trainer, k, "random", target, threshold, base_hp=tdef.hp)
                              for k in run_keys])
        def train_fn(k, r):  # return what depends on the training (steps alone would be constant-folded)
            out = jax.vmap(trainer.train)(k, r)
            return out.history.target.ret, out.final.best_return

        train = jax.jit(train_fn)
        with watchdog(args.timeout, f"gpu_check ppo {name}"):
            with Timer() as tpc:
                ctrain = train.lower(run_keys, runs).compile()
            with Timer() as tpr:
                jax.block_until_ready(ctrain(run_keys, runs))
        ppo_rate = args.runs * cfg.n_updates * cfg.batch_size / tpr.seconds
        rows.append({"env": name, "device": str(jax.devices()[0].platform), "envs": args.envs,
                     "env_compile_s": tc.seconds, "env_steps_per_s": env_rate, "ppo_runs": args.runs,
                     "ppo_compile_s": tpc.seconds, "ppo_steps_per_s": ppo_rate, "table": table,
                     "projected_table_min": n_runs * per_run / ppo_rate / 60})
    table = print_table(rows, [("env", "env", "s"), ("device", "device", "s"), ("envs", "envs", "d"),
                               ("env_steps_per_s", "env steps/s", ",.0f"), ("ppo_runs", "PPO runs", "d"),
                               ("ppo_steps_per_s", "PPO train steps/s", ",.0f"),
                               ("projected_table_min", "table (min, projected)", ".1f"), ("table", "table", "s")])
    write_json(args.out, {"benchmark": "gpu_check", "rows": rows, "table": table, "machine": machine_info(),
                          "argv": vars(args), "note": "projection = table runs × steps per run / PPO train steps/s "
                                                      "(compile and the sweep's phase 1 overheads excluded)"})


if __name__ == "__main__":
    main()
