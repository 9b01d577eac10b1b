"""The accelerator check runs end to end on a CPU with small batches (slow: it compiles the lander's and the Ant's
PPO programs)."""

import json

import pytest


@pytest.mark.slow
def test_gpu_check_quick_runs_every_mjx_env_and_writes_json(tmp_path):
    from experiments.bench import gpu_check

    out = tmp_path / "gpu.json"
    gpu_check.main(["--quick", "--out", str(out)])
    rows = json.loads(out.read_text())["rows"]
    assert [r["env"] for r in rows] == list(gpu_check.TABLES)
    assert all(r["env_steps_per_s"] > 0 and r["ppo_steps_per_s"] > 0 for r in rows)
