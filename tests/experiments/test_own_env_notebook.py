"""The worked notebook ``experiments/notebooks/own_env.ipynb`` (a gymnax env of one's own through the adapter and
``eieo_jax.transfer``) executes at its own budget and shows Ours reaching the target class."""

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_own_env_notebook_reaches_the_target_class():
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(ROOT / "experiments" / "notebooks" / "own_env.ipynb", as_version=4)
    old = dict(os.environ)
    os.environ["PYTHONPATH"] = str(ROOT)
    try:
        nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}
                                ).execute()
    finally:
        os.environ.clear()
        os.environ.update(old)
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    reached = {m: (int(k), int(n)) for m, k, n in re.findall(r"(\w+) reached the target class in (\d+)/(\d+)", text)}
    assert set(reached) == {"ours", "finetune", "random"}, text
    assert reached["ours"][0] >= 1, text
    assert any(o.get("output_type") == "display_data" for c in nb.cells for o in c.get("outputs", []))
