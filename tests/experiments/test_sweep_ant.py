"""``python -m experiments.sweep ant``'s smallest sweep end to end (:mod:`tests.experiments.physics_sweep`):
episodes of 100 steps (``--env-option max_steps=100``) keep its 16 sampled evaluation episodes cheap, and the
budget is one evaluation period (40 960 steps); the programs are the table's. The table draws no trajectory
figure (the hip angle's record is checked)."""

import pytest

import envs
from tests.experiments.physics_sweep import check_smallest_sweep, run_smallest_sweep

pytestmark = pytest.mark.sweeps


def test_smallest_ant_sweep_runs_to_its_table_figures_and_trajectories(tmp_path):
    summary, records = run_smallest_sweep(tmp_path, "ant", "--env-option", "max_steps=100", "--budget", "40960")
    check_smallest_sweep(tmp_path, summary, records, "Down-Up", set(envs.Ant.class_names.values()))
