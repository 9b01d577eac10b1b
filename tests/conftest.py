"""Shared fixtures. Tests share shapes so each program compiles once per session."""

import jax
import pytest


@pytest.fixture
def x64():
    """Run the test body with float64 enabled (SPEC §11 vectors are checked to 1e-4 in float64)."""
    with jax.enable_x64(True):
        yield
