"""``python -m experiments.sweep lunar``'s smallest sweep end to end (:mod:`tests.experiments.physics_sweep`)."""

import pytest

import envs
from tests.experiments.physics_sweep import check_smallest_sweep, run_smallest_sweep

pytestmark = pytest.mark.sweeps


def test_smallest_lunar_sweep_runs_to_its_table_figures_and_trajectories(tmp_path):
    summary, records = run_smallest_sweep(tmp_path, "lunar", "--pairs", "L-R")
    check_smallest_sweep(tmp_path, summary, records, "L-R", set(envs.LunarLander.class_names.values()),
                         figures=("learning_curves.png", "trajectories.png", "survival.png"))
