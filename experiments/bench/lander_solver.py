"""Where the Lunar Lander's time goes: MJX solver settings against env speed and against the behaviour the env was
built to show (issue 11's target is 50 k env steps/s at 256+ envs).

    python -m experiments.bench.lander_solver [--envs 256] [--steps 200] [--episodes 32] [--out PATH]

For each setting (Newton iterations / line-search steps, MuJoCo's implicit joint damping ``eulerdamp`` on or off;
the env's default since the switch is 2 / 4 with ``eulerdamp`` off, before it 4 / 8 with it on) it measures

* env steps/s: ``--envs`` envs per device, sharded over the host devices, random actions, auto-reset;
* gym's heuristic pilot (``gym.envs.box2d.lunar_lander.heuristic``, on the env's 8 observations), ``--episodes``
  episodes: mean and spread of the return, and the share that lands at rest (return ≥ 200);
* a free fall (no engine): the share that crashes (return < 0) — the spring legs exist so that it does.

A setting only qualifies if the pilot still lands and rests and a free fall still crashes. Prints a Markdown
table and writes JSON. Every case runs under a watchdog."""

from __future__ import annotations

import argparse

from experiments.pipeline.hostdevices import use_host_devices

#: (iterations, ls_iterations, eulerdamp); the first is the env's default before 0043f97, the third the default since
SETTINGS = [(4, 8, True), (4, 8, False), (2, 4, False), (1, 4, False), (2, 4, True)]


def probe_env(iterations: int, ls_iterations: int, eulerdamp: bool):
    from envs.lunar import LunarLander

    return LunarLander(iterations=iterations, ls_iterations=ls_iterations, eulerdamp=eulerdamp)


def heuristic(obs):
    """gym's ``lunar_lander.heuristic`` as a pure function of the 8 observations -> action (0 nop, 1 left, 2 main,
    3 right)."""
    import jax.numpy as jnp

    angle_targ = jnp.clip(obs[0] * 0.5 + obs[2] * 1.0, -0.4, 0.4)
    hover_targ = 0.55 * jnp.abs(obs[0])
    angle_todo = (angle_targ - obs[4]) * 0.5 - obs[5] * 1.0
    hover_todo = (hover_targ - obs[1]) * 0.5 - obs[3] * 0.5
    legs = (obs[6] > 0) | (obs[7] > 0)
    angle_todo = jnp.where(legs, 0.0, angle_todo)
    hover_todo = jnp.where(legs, -obs[3] * 0.5, hover_todo)
    return jnp.where((hover_todo > jnp.abs(angle_todo)) & (hover_todo > 0.05), 2,
                     jnp.where(angle_todo < -0.05, 3, jnp.where(angle_todo > 0.05, 1, 0))).astype(jnp.int32)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=256, help="envs per device")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--devices", type=int, default=None)
    ap.add_argument("--timeout", type=float, default=900.0)
    ap.add_argument("--out", default="bench_results/bench_lander_solver.json")
    args = ap.parse_args(argv)
    n_dev = use_host_devices(args.devices)

    import jax
    import numpy as np
    from jax.sharding import NamedSharding, PartitionSpec as P

    import envs
    from envs.core import run_episode
    from experiments.bench.lib import compile_and_time, machine_info, print_table, watchdog, write_json
    from envs.lunar import LunarLander
    from experiments.pipeline.runner import run_mesh

    default = LunarLander.LEGS["spring"][1:]  # the env's (iterations, ls_iterations, eulerdamp)
    rows = []
    for iterations, ls_iterations, eulerdamp in SETTINGS:
        env = probe_env(iterations, ls_iterations, eulerdamp)
        auto = envs.AutoReset(env)
        # the relaxed task without the homotopy term: the pilot flies straight down through the obstacle's place
        params = env.make_params(barrier_mask=np.zeros(2, bool), homotopy_weight=0.0)
        space = env.action_space

        def policy(obs, key):
            return jax.vmap(lambda k: space.sample(k, obs.dtype))(jax.random.split(key, obs.shape[0]))

        def rollout(keys):
            states = envs.batch_reset(auto, keys, params)
            final, traj = envs.rollout(auto, policy, states, params, keys[0], args.steps)
            return final.obs.sum() + traj.reward.sum()

        def episodes(keys, pilot):
            act = (lambda obs, k: heuristic(obs)) if pilot else (lambda obs, k: jax.numpy.zeros((), jax.numpy.int32))
            return jax.vmap(lambda k: run_episode(env, act, k, params)[0].ret)(keys)

        name = f"{iterations}/{ls_iterations}, eulerdamp {'on' if eulerdamp else 'off'}"
        n = args.envs * n_dev
        keys = jax.device_put(jax.random.split(jax.random.key(0), n), NamedSharding(run_mesh(), P("runs")))
        with watchdog(args.timeout, f"bench_lander_solver {name}"):
            compile_s, run_s = compile_and_time(jax.jit(rollout), keys, repeats=args.repeats)
            ep_keys = jax.random.split(jax.random.key(1), args.episodes)
            pilot = np.asarray(jax.jit(lambda k: episodes(k, True))(ep_keys))
            fall = np.asarray(jax.jit(lambda k: episodes(k, False))(ep_keys))
        rows.append({"setting": name, "iterations": iterations, "ls_iterations": ls_iterations,
                     "eulerdamp": eulerdamp, "default": (iterations, ls_iterations, eulerdamp) == default,
                     "envs": n, "compile_s": compile_s, "steps_per_s": n * args.steps / run_s,
                     "pilot_mean": float(pilot.mean()), "pilot_std": float(pilot.std()),
                     "pilot_landed": float(np.mean(pilot >= 200)), "fall_crashed": float(np.mean(fall < 0))})
        print(f"{name}: {rows[-1]['steps_per_s']:,.0f} env steps/s, pilot {pilot.mean():.1f} ± {pilot.std():.1f} "
              f"(landed {rows[-1]['pilot_landed']:.0%}), free fall crashed {rows[-1]['fall_crashed']:.0%}", flush=True)
    base = rows[0]["steps_per_s"]
    for r in rows:
        r["vs_default"] = r["steps_per_s"] / base
    table = print_table(rows, [("setting", "iterations / line search, eulerdamp", "s"), ("envs", "envs", "d"),
                               ("compile_s", "compile (s)", ".1f"), ("steps_per_s", "env steps/s", ",.0f"),
                               ("vs_default", "× default", ".2f"), ("pilot_mean", "pilot return", ".1f"),
                               ("pilot_std", "± (std)", ".1f"), ("pilot_landed", "pilot landed", ".0%"),
                               ("fall_crashed", "free fall crashed", ".0%")])
    write_json(args.out, {"benchmark": "lander_solver", "rows": rows, "table": table, "machine": machine_info(),
                          "argv": vars(args)})


if __name__ == "__main__":
    main()
