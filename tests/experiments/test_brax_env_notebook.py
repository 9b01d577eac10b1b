"""The worked notebook ``experiments/notebooks/brax_env.ipynb`` (a Brax/MJX env of one's own through
``envs.from_brax``, ``eieo_jax.train_source``, ``eieo_jax.transfer`` with TensorBoard tracking, the survival
analysis) executes end to end and shows Ours reaching the target class. About 5 minutes on 2 cores (its MJX
programs compile in about a minute), more than the default suite can spend: marked slow (``make test-slow``); the
default suite covers the Brax adapter's contract (``tests/envs/test_contract.py``)."""

import pytest

from tests.experiments import notebook_runner


@pytest.mark.slow
def test_brax_env_notebook_reaches_the_target_class_and_tracks():
    nb = notebook_runner.execute("brax_env.ipynb", opt_level=1)
    text = notebook_runner.text_of(nb)
    reached = notebook_runner.reached(text)
    assert set(reached) == {"ours", "finetune", "random"}, text
    assert reached["ours"][0] >= 1, text
    assert "read back:" in text and "scalar series" in text and "log-rank" in text, text
    assert notebook_runner.has_figure(nb)
