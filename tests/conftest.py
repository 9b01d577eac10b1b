"""Shared fixtures and the suite's settings. Tests share shapes so each program compiles once per session.

The suite is bound by XLA's compiles. Before JAX starts (inherited by the subprocesses and notebook kernels the
tests launch) this file sets:

* ``--xla_backend_optimization_level=0``: a 3-stage Navigation 1 ``train`` of 4 runs, 10.6 → 6.7 s of XLA
  compile, the same returns. An ``XLA_FLAGS`` that already names a level wins, e.g.
  ``XLA_FLAGS=--xla_backend_optimization_level=2 make test`` tests the optimised code. (Level 1 for the whole
  suite was slower: 1 037 s of test time against 923 s; ``--xla_cpu_use_fusion_emitters=false`` compiles a third
  faster but at level 0 computed a wrong segment distance in ``tests/envs/test_arm.py``: not used.)
* a persistent compilation cache (``JAX_COMPILATION_CACHE_DIR``): one fresh temporary folder per ``pytest`` run,
  made by the first process (pytest's controller), inherited by its xdist workers and subprocesses, removed when
  it ends; a program that two test files, or a test and the sweep it launches, compile alike is compiled once (a
  cached program is the same executable). A cache named by the caller is used and kept.

:func:`pytest_collection_modifyitems` runs the files that take longest first (:data:`LONGEST_FIRST`), so that the
last file a worker takes is a short one; ``make test`` passes ``--no-loadscope-reorder`` so that xdist keeps this
order (by default it sorts files by their number of tests, which put the single-test notebook and distributed
files last)."""

import os
import shutil
import tempfile

#: XLA's optimisation-level flag (``tests.experiments.notebook_runner`` raises it for run-bound notebooks)
OPT_LEVEL = "--xla_backend_optimization_level"
if OPT_LEVEL not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {OPT_LEVEL}=0".strip()

_OWN_CACHE = None
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _OWN_CACHE = tempfile.mkdtemp(prefix="eieo-jax-test-xla-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _OWN_CACHE
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")

import jax  # noqa: E402
import pytest  # noqa: E402

#: test files of ≥ 20 s on 2 cores (``make test --durations``, 2026-12-21), longest first; the others follow in
#: collection order. The two MJX end-to-end sweeps (marked ``sweeps``: ``make test-sweeps``) lead, one per worker
LONGEST_FIRST = ("tests/experiments/test_sweep_ant.py", "tests/experiments/test_sweep_lunar.py",
                 "tests/eieo_jax/test_ppo.py", "tests/experiments/test_sweep.py",
                 "tests/experiments/test_own_env_notebook.py", "tests/envs/test_contract.py",
                 "tests/eieo_jax/test_ppo_physics.py", "tests/experiments/pipeline/test_pool.py",
                 "tests/experiments/test_distributed.py", "tests/experiments/pipeline/test_runner.py",
                 "tests/eieo_jax/test_transfers.py", "tests/envs/test_lunar.py", "tests/envs/test_navigation2.py",
                 "tests/envs/test_navigation.py", "tests/eieo_jax/test_losses.py", "tests/envs/test_ant.py",
                 "tests/envs/test_fetch.py")


def pytest_collection_modifyitems(config, items):
    rank = {path: i for i, path in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::")[0], len(rank)))  # stable: a file keeps its order


def pytest_unconfigure(config):
    if _OWN_CACHE is not None:  # only in the process that made it
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


@pytest.fixture
def x64():
    """Run the test body with float64 enabled (SPEC §11 vectors are checked to 1e-4 in float64)."""
    with jax.enable_x64(True):
        yield
