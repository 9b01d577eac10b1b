"""A fingerprint of the learner: train a fixed, mixed batch of runs and hash every output by name.

    python -m experiments.probes.learner_fingerprint [--envs nav1 nav2 fetch] [--save F.json] [--compare F.json]

For refactors of ``eieo_jax/`` that must not change behaviour: run it before (``--save``) and after (``--compare``);
it exits 1 when any hash differs and prints which. The batch covers what the trainer does: every baseline's loss
term (Fine-tune, L²-SP, BSS, entropy bonus, Random), three-stage curricula whose stages end by threshold, plateau
and cap, a rollback rule that fires, automatic refinement (a midpoint stage inserted), the class gates of the
relaxed stage (in the target class, left the source class), a failed run (a NaN learning rate), and ``eval_every``
1 and 2. The hashes are of the history (every ``UpdateRecord`` field) and of the final state's named outputs
(params, best and stage-end params, counters), so they do not depend on how the state's pytree is laid out.

Bit-identical only on one host: XLA:CPU compiles for the host's CPU features (see docs/results.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import sys

#: the final state's outputs that the fingerprint reads (by attribute, whatever the state's layout)
FINAL_FIELDS = ("params", "failed", "steps", "best_params", "best_return", "solved_at", "stage", "stage_end_params",
                "stage_end_step", "stage_end_reason", "inserted", "rollbacks", "curriculum")

ENV_NAMES = ("nav1", "nav2", "fetch")


def _tasks(envs, cur) -> dict:
    """Per env name, a builder of ``(env, target task, barrier table, reward table, target class, source class)``."""

    def nav1():
        env = envs.Navigation1()
        target = env.make_params(barrier_size=7.0, homotopy="left")
        return (env, target, cur.barrier_scale(target, [4.0, 7.0], [math.inf, -math.inf, math.inf]),
                cur.reward_weight(target, [0.5, 1.0], [math.inf, math.inf, math.inf]), envs.LEFT, envs.RIGHT)

    def nav2():
        env = envs.Navigation2()
        target = env.make_params()
        return (env, target, cur.barrier_widths(target, [(4.5, 4.5), (9.0, 9.0)], [math.inf, -math.inf, math.inf]),
                cur.reward_weight(target, [0.5, 1.0], [math.inf, math.inf, math.inf]), None, None)

    def fetch():
        env = envs.make("fetch")
        target = env.default_params()
        table = cur.reward_weight(target, [0.5, 1.0], [math.inf, -math.inf, math.inf])
        return env, target, table, table, None, None

    return {"nav1": nav1, "nav2": nav2, "fetch": fetch}


def _rules():
    """The stage rules of the batch, by name (each a :class:`~eieo_jax.curriculum.StageRule`)."""
    from eieo_jax.curriculum import StageRule

    return {
        "plain": StageRule.make(),
        "online": StageRule.online(scale=50.0, plateau_window=2),
        "left": StageRule.online(scale=50.0, plateau_window=2, relax_gate="left"),
        "streak": StageRule.online(scale=50.0, plateau_window=2, relax_streak=2),
        "watch": StageRule.online(scale=50.0, plateau_window=2, plateau_watch="stage+target"),
        "threshold": StageRule.threshold_only(scale=50.0),
        "rollback": StageRule.make(rollback_window=1, rollback_drop=0.0, scale=50.0, from_best=False),
    }


def _batch(name: str):
    """``(trainer, keys, runs)`` of one env's mixed batch."""
    import jax
    import jax.numpy as jnp

    import eieo_jax as ej
    import envs
    from eieo_jax import curriculum as cur

    if name not in ENV_NAMES:
        raise ValueError(f"unknown env {name!r}; choose from {ENV_NAMES}")
    env, target, table, reward, tgt_code, src_code = _tasks(envs, cur)[name]()
    # stages that end at once by threshold: the class-gated rule's first, and the refinement's relaxed stage
    early = table.replace(thresholds=table.thresholds.at[:2].set(-jnp.inf))
    early_reward = reward.replace(thresholds=reward.thresholds.at[0].set(-jnp.inf))
    config = ej.PPOConfig(n_envs=2, n_steps=32, n_minibatches=2, n_epochs=2, total_steps=64 * 24, n_stages=4)
    trainer = ej.make_train(env, config)
    rules = _rules()
    key = jax.random.key(0)
    source = trainer.network.init(jax.random.fold_in(key, 99), env.obs_size)
    specs = [  # (method, curriculum, rule, extra)
        ("finetune", None, "plain", {}), ("l2sp", None, "plain", dict(target_threshold=-1e9)),
        ("bss", None, "plain", dict(target_threshold=-1e9)),
        ("entropy", None, "plain", {}), ("random", None, "plain", {}),
        ("random", None, "plain", dict(nan_learning_rate=True)),
        ("ours", table.with_caps(256), "online", {}), ("ours", table.with_caps(256), "left", {}),
        ("ours", table.with_caps(256), "streak", {}), ("ours", table.with_caps(256), "watch", {}),
        ("ours", early, "threshold", {}), ("ours", table.with_caps(512), "rollback", {}),
        ("ours", early_reward, "plain", dict(stage_budget=256)),
    ]
    runs = []
    for i, (method, table_i, rule, extra) in enumerate(specs):
        extra = {"target_threshold": -40.0, **extra}
        diverge = extra.pop("nan_learning_rate", False)
        run = ej.make_run(trainer, jax.random.fold_in(key, i), method, target, source_params=source,
                          curriculum=table_i, target_class=tgt_code, source_class=src_code, rule=rules[rule], **extra)
        # the failed run: make_run refuses a NaN learning rate, so it is set on the built run
        runs.append(run.replace(hp=run.hp.replace(learning_rate=jnp.float32(math.nan))) if diverge else run)
    keys = jnp.stack([jax.random.fold_in(key, 1000 + i) for i in range(len(specs))])
    return trainer, keys, ej.stack_runs(runs)


def _digest(tree) -> str:
    import jax
    import numpy as np

    h = hashlib.sha256()
    for leaf in jax.tree.leaves(tree):
        a = np.asarray(jax.random.key_data(leaf) if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key) else leaf)
        h.update(str(a.dtype).encode() + str(a.shape).encode() + np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:12]


def fingerprint(name: str, eval_every: int = 1) -> dict[str, str]:
    """Hashes of one env's batch: one per ``UpdateRecord`` field and one per :data:`FINAL_FIELDS` entry."""
    import jax

    trainer, keys, runs = _batch(name)
    if eval_every != 1:
        import eieo_jax as ej

        trainer = ej.make_train(trainer.env, dataclasses.replace(trainer.config, eval_every=eval_every))
    out = jax.jit(jax.vmap(trainer.train))(keys, runs)
    hashes = {f"history.{f.name}": _digest(getattr(out.history, f.name)) for f in dataclasses.fields(out.history)}
    hashes.update({f"final.{f}": _digest(getattr(out.final, f)) for f in FINAL_FIELDS})
    final = out.final
    print(f"  {name}, eval_every {eval_every}: final stage per run {final.stage.tolist()}, inserted "
          f"{final.inserted.tolist()}, rollbacks {final.rollbacks.tolist()}, failed "
          f"{final.failed.astype(int).tolist()}, solved_at {final.solved_at.tolist()}", flush=True)
    return hashes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.probes.learner_fingerprint", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", nargs="+", default=list(ENV_NAMES), choices=ENV_NAMES)
    ap.add_argument("--save", help="write the hashes to this JSON file")
    ap.add_argument("--compare", help="compare with the hashes in this JSON file (exit 1 on any difference)")
    args = ap.parse_args(argv)
    result = {}
    for name in args.envs:
        for every in (1, 2):
            label = f"{name}/eval_every={every}"
            result[label] = fingerprint(name, every)
            print(f"{label}: {_digest_of(result[label])}", flush=True)
    if args.save:
        with open(args.save, "w") as f:
            json.dump(result, f, indent=1, sort_keys=True)
    if args.compare:
        with open(args.compare) as f:
            want = json.load(f)
        bad = [(label, k) for label in result for k in result[label] if want.get(label, {}).get(k) != result[label][k]]
        for label, k in bad:
            print(f"DIFFERS {label} {k}: {want.get(label, {}).get(k)} -> {result[label][k]}")
        print(f"{'identical' if not bad else f'{len(bad)} hashes differ'} "
              f"({sum(len(v) for v in result.values())} compared)")
        return 1 if bad else 0
    return 0


def _digest_of(hashes: dict) -> str:
    return hashlib.sha256(json.dumps(hashes, sort_keys=True).encode()).hexdigest()[:12]


if __name__ == "__main__":
    sys.exit(main())
