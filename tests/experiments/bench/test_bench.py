"""The benchmark scripts' bookkeeping (no programs run): the sweep log's phase split and the peers' ceiling rows."""

import pytest

from experiments.bench.peers import OURS, ceiling_rows
from experiments.bench.sweep import phases


def test_phases_time_each_program_from_the_end_of_what_ran_before_it():
    lines = [(1.0, "== sweep nav1"), (50.0, "source (64, 64): seed 0"), (60.0, "thresholds: 1: 59"),
             (80.0, "[mlp] pool of 20 slots"), (90.0, "[mlp] pool chunk 1"), (150.0, "[mlp] pool chunk 9"),
             (155.0, "a line between programs"), (170.0, "[pnn] pool of 4 slots"), (200.0, "[pnn] pool chunk 3"),
             (205.0, "== done in 205s")]
    got = phases(lines)
    assert got["prep_s"] == 60.0
    assert got["programs"] == {"mlp": 90.0, "pnn": 45.0}
    assert got["programs_s"] == 135.0
    assert phases([(3.0, "== sweep"), (9.0, "crashed before any program")]) == {
        "prep_s": 9.0, "programs": {}, "programs_s": 0}


def _ours(sps, seeds, devices, shaped):
    sample = {"sps": sps, "compile_s": 1.0, "flops_per_env_step": 500_000.0, "shaped_gflops": shaped}
    return {"impl": f"{OURS} @ abc", "seeds": seeds, "devices": devices, "sps": sps, "samples": [sample]}


def test_ceiling_rows_give_the_gflops_each_target_needs_beside_the_matmul_only_loop():
    rows = [{"impl": "rejax 0.1.3", "seeds": 1, "devices": 1, "sps": 60_000.0},
            {"impl": "rejax 0.1.3", "seeds": 32, "devices": 1, "sps": 80_000.0},
            {"impl": "PureJaxRL-style single file", "seeds": 32, "devices": 1, "sps": 90_000.0},
            _ours(55_000.0, 1, 1, 40.0), _ours(70_000.0, 32, 1, 50.0), _ours(100_000.0, 32, 2, 80.0),
            {**_ours(1.0, 32, 2, 1.0), "impl": "eieo-jax baseline @ old"}]
    got = {(r["target"], r["seeds"]): r for r in ceiling_rows(rows)}
    assert set(got) == {("≥ 1× rejax 0.1.3", 1), ("≥ 1.5× rejax 0.1.3", 32), ("≥ 2× PureJaxRL-style single file", 32)}
    one = got[("≥ 1× rejax 0.1.3", 1)]
    assert one["needed_gflops"] == pytest.approx(60_000 * 500_000 / 1e9)  # 30
    assert one["needed_of_shaped"] == pytest.approx(30 / 40)
    two = got[("≥ 2× PureJaxRL-style single file", 32)]
    assert (two["devices"], two["needed_sps"]) == (2, 180_000.0)
    assert two["ours_gflops"] == pytest.approx(50.0)  # the 2-device row, not the baseline's
    assert two["needed_of_shaped"] == pytest.approx(90 / 80)


def test_every_table_a_benchmark_names_imports():
    """bench.ppo's and gpu_check's physics tables resolve (``experiments.tables.<module>.TABLE``) without running
    anything (a stale path after the split of 9ec8be2 broke ``make bench-physics``)."""
    import importlib

    from experiments.bench import gpu_check, ppo

    modules = {m for m, *_ in ppo.TABLE_ENVS.values()} | {m for m, *_ in gpu_check.TABLES.values()}
    for module in sorted(modules):
        table = importlib.import_module(f"experiments.tables.{module}").TABLE
        assert table.ppo_options is not None, module
