"""Shared fixtures. Tests share shapes so each program compiles once per session.

The suite's programs compile with XLA's backend optimisation level 0 (``--xla_backend_optimization_level=0``,
set here before JAX starts and inherited by the subprocesses the tests launch): the suite is bound by compile
time, which that cuts by about a third (a 3-stage Navigation 1 ``train`` of 4 runs: 10.6 → 6.7 s of XLA
compile, the same returns), while the programs' maths is XLA's either way. An ``XLA_FLAGS`` that already names
an optimisation level wins, e.g. ``XLA_FLAGS=--xla_backend_optimization_level=2 make test`` tests the optimised
code."""

import os

_OPT = "--xla_backend_optimization_level"
if _OPT not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_OPT}=0".strip()

import jax  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture
def x64():
    """Run the test body with float64 enabled (SPEC §11 vectors are checked to 1e-4 in float64)."""
    with jax.enable_x64(True):
        yield
