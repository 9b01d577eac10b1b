"""``python experiments/probes/ant_bar_probe.py OUT.json``: what PPO from scratch reaches on the Ant's Up task.

Random, 3 seeds, 491 k steps, Table 5's learner with reward normalisation off and on (a deterministic evaluation of 2
episodes during training); then each run's final and best parameters evaluated deterministically (2 episodes) and
with sampled actions (8 episodes). Results: ``experiments/results/ant_bar.md``.
"""

import dataclasses
import json
import sys
import time

import jax
import numpy as np

import eieo_jax as ej
from experiments.tables.table5 import TABLE


def main() -> None:
    """Train and score the probe's runs; write the JSON named by the first argument."""
    env = TABLE.make_env()
    task = TABLE.target_task(env, ("Down", "Up"))
    opts = {**TABLE.ppo_options, "eval_episodes": 2, "eval_stochastic": False}
    out = {}
    for rn in (False, True):
        cfg = ej.PPOConfig(total_steps=500_000, with_bss=False, **{**opts, "normalize_reward": rn})
        tr = ej.make_train(env, cfg)
        keys = jax.random.split(jax.random.key(7), 3)
        runs = ej.stack_runs([ej.make_run(tr, k, "random", task, 1e9, base_hp=TABLE.hp) for k in keys])
        t0 = time.time()
        o = jax.jit(jax.vmap(tr.train))(keys, runs)
        ret = np.asarray(o.history.target.ret)
        res = {"train_s": round(time.time() - t0, 1), "curve_every_5": np.round(ret[:, ::5]).astype(int).tolist()}
        for name, stoch, n in (("det", False, 2), ("stoch", True, 8)):
            t = ej.make_train(env, dataclasses.replace(cfg, eval_stochastic=stoch, eval_episodes=n))
            ev = jax.jit(jax.vmap(lambda p, k: t.evaluate(p, task, k)))
            s = ev(o.final.params, jax.random.split(jax.random.key(1), 3))
            res[f"final_{name}"] = np.round(np.asarray(s.ret), 1).tolist()
            res[f"final_{name}_class"] = np.asarray(s.homotopy_class).ravel().tolist()
            s = ev(o.final.best_params, jax.random.split(jax.random.key(2), 3))
            res[f"best_{name}"] = np.round(np.asarray(s.ret), 1).tolist()
        res["log_std_final"] = np.round(np.asarray(o.final.params["log_std"]).mean(-1), 2).tolist()
        out[f"reward_norm={rn}"] = res
        print(json.dumps({f"reward_norm={rn}": res}), flush=True)
    json.dump(out, open(sys.argv[1], "w"), indent=1)


if __name__ == "__main__":
    main()
