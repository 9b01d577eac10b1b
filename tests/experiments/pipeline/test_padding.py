"""A program's padding is not part of a run: the curriculum rows a program compiles in (``PPOConfig.n_stages``, the
longest of its methods') and whether it computes the BSS term (``with_bss``) leave every other run's results bit
for bit the same, so the sweep takes a record made in a program of another padding as the run's own
(``runkey.padding_variants``, ``GridPlan.aliases``): a table built in parts with other methods per part joins."""

import dataclasses
import hashlib

import jax
import numpy as np

import eieo_jax as ej
import envs
from eieo_jax import curriculum
from experiments.pipeline import runkey

ENV = envs.Navigation1()
TARGET = ENV.make_params(barrier_size=1.0)


def _hashes(n_stages: int, with_bss: bool) -> list[str]:
    """Random, Fine-tune and Ours (3 rows) in one program padded to ``n_stages`` rows: a digest per run of its
    whole history and final parameters."""
    cfg = ej.PPOConfig(n_steps=32, n_minibatches=2, n_epochs=1, total_steps=32 * 8, n_stages=n_stages,
                       with_bss=with_bss)
    trainer = ej.make_train(ENV, cfg)
    keys = jax.random.split(jax.random.key(0), 3)
    src = trainer.network.init(keys[0], ENV.obs_size)
    cur = curriculum.reward_weight(TARGET, [0.5, 1.0], [50.0] * 3)
    runs = [ej.make_run(trainer, keys[0], "random", TARGET, 60.0),
            ej.make_run(trainer, keys[1], "finetune", TARGET, 60.0, source_params=src),
            ej.make_run(trainer, keys[2], "ours", TARGET, 60.0, source_params=src, curriculum=cur)]
    out = jax.jit(jax.vmap(trainer.train))(keys, ej.stack_runs(runs))
    leaves = jax.tree.leaves((out.history, out.final.params))
    return [hashlib.sha1(b"".join(np.asarray(x)[i].tobytes() for x in leaves)).hexdigest() for i in range(3)]


def test_padding_leaves_every_run_bit_for_bit_the_same():
    assert _hashes(3, False) == _hashes(5, True)


def test_padding_variants_name_every_other_padding_of_the_same_run_and_no_other_run():
    cfg = ej.PPOConfig(n_stages=4, with_bss=True)
    variants = runkey.padding_variants(cfg, rows=4, uses_bss=False)
    seen = {(v.n_stages, v.with_bss) for v in variants}
    assert seen == {(n, b) for n in range(4, runkey.MAX_PADDING + 1) for b in (False, True)} - {(4, True)}
    assert all(dataclasses.replace(v, n_stages=4, with_bss=True) == cfg for v in variants)  # nothing else moves
    assert {v.n_stages for v in runkey.padding_variants(cfg, rows=1, uses_bss=False)} == set(range(2, 9))
    assert all(v.with_bss for v in runkey.padding_variants(cfg, rows=4, uses_bss=True))  # a BSS run needs its term
    # one row evaluates the target once, more rows twice: another run
    assert {(v.n_stages, v.with_bss) for v in runkey.padding_variants(ej.PPOConfig(), 1, False)} == {(1, False)}
