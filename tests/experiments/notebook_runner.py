"""Execute a notebook of ``experiments/notebooks/`` in a fresh kernel (the tests' shared helper)."""

import os
import re
from pathlib import Path

import pytest

from tests.conftest import OPT_LEVEL

ROOT = Path(__file__).resolve().parents[2]


def execute(name: str, env: dict | None = None, opt_level: int | None = None):
    """The executed notebook ``experiments/notebooks/<name>`` (``env``: extra environment variables for its kernel,
    which also inherits the suite's ``XLA_FLAGS``; ``opt_level``: XLA's optimisation level for a kernel bound by
    running its programs rather than compiling them, in place of the suite's level 0 — a level the caller set
    stays); skips when nbclient is not installed."""
    if opt_level is not None:
        flags = os.environ.get("XLA_FLAGS", "").replace(f"{OPT_LEVEL}=0", f"{OPT_LEVEL}={int(opt_level)}")
        env = {"XLA_FLAGS": flags, **(env or {})}
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(ROOT / "experiments" / "notebooks" / name, as_version=4)
    old = dict(os.environ)
    os.environ.update({"PYTHONPATH": str(ROOT), **(env or {})})
    try:
        nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}
                                ).execute()
    finally:
        os.environ.clear()
        os.environ.update(old)
    return nb


def text_of(nb) -> str:
    """Every code cell's text output, joined."""
    return "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))


def has_figure(nb) -> bool:
    return any(o.get("output_type") == "display_data" for c in nb.cells for o in c.get("outputs", []))


def reached(text: str) -> dict[str, tuple[int, int]]:
    """``{method: (successes, runs)}`` from a worked notebook's "<method> reached the target class in k/n" lines."""
    return {m: (int(k), int(n)) for m, k, n in re.findall(r"(\w+) reached the target class in (\d+)/(\d+)", text)}
