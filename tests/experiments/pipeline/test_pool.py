"""The run pool with early stop: a run leaves at its first success and a queued run takes its slot; every run's
results equal the plain group runner's up to where it stopped; a killed pool resumes with the same records."""

import jax
import numpy as np
import pytest

import eieo_jax as ej
import envs
from experiments.pipeline.pool import compile_pool_programs, pool_size, run_pool
from experiments.pipeline.runner import Group, Interrupted, RunSpec, run_group

ENV = envs.Navigation1()
CFG = ej.PPOConfig(n_steps=32, n_minibatches=2, n_epochs=1, total_steps=32 * 8, with_bss=False)


@pytest.fixture(scope="module")
def group():
    trainer = ej.make_train(ENV, CFG)
    target = ENV.make_params(barrier_size=1.0)
    # thresholds: -inf is met at the first evaluation after training starts, +inf never: some runs leave early
    thresholds = [-np.inf, np.inf, -np.inf, np.inf, np.inf]
    specs = [RunSpec(f"r{i}", {"seed": i}, jax.random.key(i),
                     ej.make_run(trainer, jax.random.key(i), "random", target, t)) for i, t in enumerate(thresholds)]
    return Group("pool", trainer, specs)


@pytest.fixture(scope="module")
def plain(group):
    return run_group(group, chunk_updates=2, log=lambda s: None, record_trajectories=False)


def test_runs_leave_at_success_and_match_the_plain_runner(group, plain):
    seen = []
    pooled = run_pool(group, slots=2, shrink="never", chunk_updates=2, log=lambda s: None, record_trajectories=False,
                      on_record=seen.append)
    assert sorted(r["run_id"] for r in seen) == [s.run_id for s in group.specs]  # each handed over once
    for a, b in zip(plain.records, pooled.records):
        assert a["run_id"] == b["run_id"] and a["solved_at"] == b["solved_at"]
        n = len(b["history"]["steps"])
        assert b["history"]["steps"] == a["history"]["steps"][:n]
        np.testing.assert_allclose(b["history"]["target_return"], a["history"]["target_return"][:n], rtol=1e-5)
        assert b["stopped_early"] == (a["solved_at"] is not None)
        assert b["steps_spent"] == b["history"]["steps"][-1]
    early = [r for r in pooled.records if r["stopped_early"]]
    assert len(early) == 2 and all(len(r["history"]["steps"]) == 3 for r in early)  # one chunk of 2 updates
    full = [r for r in pooled.records if not r["stopped_early"]]
    assert all(r["steps_spent"] == CFG.n_updates * CFG.batch_size for r in full)


def test_a_killed_pool_resumes_with_the_same_records(group, tmp_path):
    seen = []
    with pytest.raises(Interrupted):
        run_pool(group, slots=2, shrink="never", ckpt_dir=tmp_path, chunk_updates=2, log=lambda s: None,
                 record_trajectories=False,
                 crash_after_chunks={"left": 2}, on_record=seen.append)
    assert [p for p in tmp_path.iterdir() if p.is_dir()]  # the pool's orbax checkpoint
    logs = []
    again = run_pool(group, slots=2, shrink="never", ckpt_dir=tmp_path, chunk_updates=2, log=logs.append,
                     record_trajectories=False, on_record=seen.append)
    assert any("resumed pool" in line for line in logs)
    assert sorted(r["run_id"] for r in seen) == [s.run_id for s in group.specs]  # nothing twice, nothing lost
    whole = run_pool(group, slots=2, shrink="never", chunk_updates=2, log=lambda s: None, record_trajectories=False)
    by_id = {r["run_id"]: r for r in seen}
    for r in whole.records:
        assert by_id[r["run_id"]]["history"] == r["history"] and by_id[r["run_id"]]["solved_at"] == r["solved_at"]
    assert not [p for p in tmp_path.iterdir() if p.is_dir()]  # deleted when the pool finished
    del again


def test_the_sweeps_resume_skips_recorded_runs_and_picks_up_the_rest(group, plain, tmp_path):
    """What ``sweep --stop-at-success`` does after a kill: the whole program again, its recorded runs skipped.
    The pool resumes its checkpoint (not a fresh pool of the unrecorded runs) and hands over only the rest."""
    seen = []
    with pytest.raises(Interrupted):
        run_pool(group, slots=2, shrink="never", ckpt_dir=tmp_path, chunk_updates=2, log=lambda s: None,
                 record_trajectories=False,
                 crash_after_chunks={"left": 2}, on_record=seen.append)
    recorded = {r["run_id"] for r in seen}
    assert recorded and len(recorded) < len(group.specs)
    logs, later = [], []
    again = run_pool(group, slots=2, shrink="never", ckpt_dir=tmp_path, chunk_updates=2, log=logs.append,
                     record_trajectories=False, on_record=later.append, skip=recorded)
    assert any("resumed pool" in line for line in logs)
    assert sorted(r["run_id"] for r in later) == sorted(s.run_id for s in group.specs if s.run_id not in recorded)
    assert [r["run_id"] for r in again.records] == [s.run_id for s in group.specs if s.run_id not in recorded]
    by_id = {r["run_id"]: r for r in plain.records}
    for r in seen + later:  # every run's results equal the plain runner's up to where it stopped
        n = len(r["history"]["steps"])
        assert r["solved_at"] == by_id[r["run_id"]]["solved_at"]
        np.testing.assert_allclose(r["history"]["target_return"], by_id[r["run_id"]]["history"]["target_return"][:n],
                                   rtol=1e-5)
    # a fresh pool with runs skipped trains only the others
    fresh = run_pool(group, slots=2, shrink="never", chunk_updates=2, log=lambda s: None, record_trajectories=False,
                     skip={"r0", "r3"})
    assert [r["run_id"] for r in fresh.records] == ["r1", "r2", "r4"]
    with pytest.raises(ValueError, match="every run is in skip"):
        run_pool(group, slots=2, shrink="never", log=lambda s: None, skip={s.run_id for s in group.specs})


def test_a_checkpoint_interval_skips_saves_and_a_resume_with_skip_loses_nothing(group, plain, tmp_path):
    """``ckpt_every_s``: no save until the interval has passed (here: never), so a killed pool restarts from
    scratch; with the recorded runs skipped (as the sweep does) every run is still recorded exactly once."""
    seen = []
    with pytest.raises(Interrupted):
        run_pool(group, slots=2, shrink="never", ckpt_dir=tmp_path, chunk_updates=2, log=lambda s: None,
                 record_trajectories=False, crash_after_chunks={"left": 2}, on_record=seen.append, ckpt_every_s=1e9)
    assert seen and not [p for p in tmp_path.iterdir() if p.is_dir()]  # records out, no checkpoint written
    logs = []
    run_pool(group, slots=2, shrink="never", ckpt_dir=tmp_path, chunk_updates=2, log=logs.append,
             record_trajectories=False, on_record=seen.append, skip={r["run_id"] for r in seen}, ckpt_every_s=1e9)
    assert not any("resumed pool" in line for line in logs)
    assert sorted(r["run_id"] for r in seen) == [s.run_id for s in group.specs]
    by_id = {r["run_id"]: r for r in plain.records}
    for r in seen:
        assert r["solved_at"] == by_id[r["run_id"]]["solved_at"]


def test_programs_compiled_ahead_are_used_and_give_the_same_records(group, plain):
    """What the sweep compiles in a background thread for its next pool: the pool takes those programs (no compile
    of its own, no fallback) and its records equal the plain runner's."""
    size = pool_size(group, 2)
    compiled = compile_pool_programs(group, size, chunk_updates=2)
    assert compiled.size == size == 2
    logs = []
    pooled = run_pool(group, slots=2, shrink="never", chunk_updates=2, log=logs.append, record_trajectories=False,
                      compiled=compiled)
    assert any("compiled ahead" in line for line in logs)
    assert not any("refused" in line for line in logs)
    by_id = {r["run_id"]: r for r in plain.records}
    for r in pooled.records:
        n = len(r["history"]["steps"])
        assert r["solved_at"] == by_id[r["run_id"]]["solved_at"]
        np.testing.assert_allclose(r["history"]["target_return"], by_id[r["run_id"]]["history"]["target_return"][:n],
                                   rtol=1e-5)
    # programs for another slot count are not used
    logs = []
    run_pool(group, slots=4, shrink="never", chunk_updates=2, log=logs.append, record_trajectories=False,
             compiled=compiled)
    assert not any("compiled ahead" in line for line in logs)


def test_a_pool_shrinks_when_half_its_slots_are_free_and_resumes_at_the_smaller_size(tmp_path):
    """Three of five slots leave after the first chunk: two busy of five, so the pool moves them into two slots
    (five slots: the plain runner's batch, so no extra compile). Results equal the plain runner's; a pool killed
    after the shrink resumes at two slots with the same records."""
    trainer = ej.make_train(ENV, CFG)
    target = ENV.make_params(barrier_size=1.0)
    thresholds = [-np.inf, np.inf, -np.inf, -np.inf, np.inf]
    specs = [RunSpec(f"s{i}", {"seed": i}, jax.random.key(10 + i),
                     ej.make_run(trainer, jax.random.key(10 + i), "random", target, t))
             for i, t in enumerate(thresholds)]
    group = Group("shrink", trainer, specs)
    plain = {r["run_id"]: r for r in run_group(group, chunk_updates=2, log=lambda s: None,
                                               record_trajectories=False).records}
    logs = []
    pooled = run_pool(group, slots=5, chunk_updates=2, log=logs.append, record_trajectories=False, shrink="always")
    assert any("pool shrinks from 5 to 2 slots" in line for line in logs)
    for r in pooled.records:
        n = len(r["history"]["steps"])
        assert r["solved_at"] == plain[r["run_id"]]["solved_at"]
        np.testing.assert_allclose(r["history"]["target_return"], plain[r["run_id"]]["history"]["target_return"][:n],
                                   rtol=1e-5)
    assert [r["steps_spent"] for r in pooled.records] == [64, 256, 64, 64, 256]
    seen = []
    with pytest.raises(Interrupted):
        run_pool(group, slots=5, ckpt_dir=tmp_path, chunk_updates=2, log=lambda s: None, record_trajectories=False,
                 shrink="always", crash_after_chunks={"left": 1}, on_record=seen.append)
    logs = []
    run_pool(group, slots=5, ckpt_dir=tmp_path, chunk_updates=2, log=logs.append, record_trajectories=False,
             shrink="always", on_record=seen.append)
    assert any("resumed pool" in line for line in logs) and any("pool of 2 slots" in line for line in logs)
    assert sorted(r["run_id"] for r in seen) == [s.run_id for s in specs]
    by_id = {r["run_id"]: r for r in pooled.records}
    for r in seen:
        assert r["history"] == by_id[r["run_id"]]["history"]
