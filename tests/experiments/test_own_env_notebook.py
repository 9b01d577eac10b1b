"""The worked notebook ``experiments/notebooks/own_env.ipynb`` (a gymnax env of one's own through the adapter and
``eieo_jax.transfer``) executes at its own budget and shows Ours reaching the target class."""

from tests.experiments import notebook_runner


def test_own_env_notebook_reaches_the_target_class():
    # the notebook is bound by running its programs (234 updates, an evaluation after each), not by compiling
    # them: its kernel runs at XLA's level 1 where the suite's is 0 (the transfer cell: 61 s at level 0, 30 s at
    # level 1, 37 s at level 2 on 2 cores)
    nb = notebook_runner.execute("own_env.ipynb", opt_level=1)
    text = notebook_runner.text_of(nb)
    reached = notebook_runner.reached(text)
    assert set(reached) == {"ours", "finetune", "random"}, text
    assert reached["ours"][0] >= 1, text
    assert notebook_runner.has_figure(nb)
