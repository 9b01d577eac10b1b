# The README's commands. Every target creates .venv and installs the project into it when missing,
# so a fresh machine with only Python 3.11 and pip needs nothing else.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: sweep test lint test-sweeps test-slow bench bench-physics gpu-check install clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

## the main job: the default sweep (prints a table, writes results/)
sweep: $(STAMP)
	$(PY) -m experiments.sweep

## the fast test suite (what CI runs). The suite is bound by XLA compiles, which run on one core each, so
## TEST_WORKERS pytest-xdist workers (default 2, one per core here) take whole test files each (--dist loadfile:
## a file's tests share their compiled programs): 427.5 s of pytest instead of 667.5 s on this 2-core CPU.
## --no-loadscope-reorder keeps tests/conftest.py's order (the longest files first) instead of xdist's (the files
## with the most tests first), so that no worker is left with a long file at the end
TEST_WORKERS ?= 2
XDIST := -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder
test: $(STAMP)
	$(PY) -m pytest -q --durations=20 $(XDIST)

## the linter, with the rules in pyproject.toml's [tool.ruff] (CI runs it before the tests)
lint: $(STAMP)
	$(PY) -m ruff check .

## the smallest sweep of each MJX table (lander, Ant) end to end, one per worker (CI runs it after `make test`):
## ~1.5 and ~3.5 min of compiles on this 2-core CPU, which the default suite's 10 minutes cannot hold
test-sweeps: $(STAMP)
	$(PY) -m pytest -q --durations=5 -m sweeps $(XDIST)

## every test, the slow-marked learning tests and the MJX sweeps included
test-slow: $(STAMP)
	$(PY) -m pytest -q -m "slow or not slow" $(XDIST)

## benchmarks (print a table, write JSON under bench_results/)
bench: $(STAMP)
	$(PY) -m experiments.bench.env
	$(PY) -m experiments.bench.ppo
	$(PY) -m experiments.bench.env --env lunar
	$(PY) -m experiments.bench.ppo --env lunar --runs 64 --steps 25600

## each physics table's own PPO program beside its env alone: throughput, compile, and the profile of one update
## (rollout / optimisation / evaluation / the rest); JSON under bench_results/
bench-physics: $(STAMP)
	$(PY) -m experiments.bench.ppo --env lunar --runs 64 --steps 25600 --profile --profile-runs 64
	$(PY) -m experiments.bench.ppo --env fetch --runs 8 --steps 32768 --profile --profile-runs 8
	$(PY) -m experiments.bench.ppo --env feeding --runs 4 --steps 64000 --profile --profile-runs 4
	$(PY) -m experiments.bench.ppo --env ant --runs 4 --steps 40960 --profile --profile-runs 4
	$(PY) -m experiments.bench.env --env lunar --envs 64 256 --steps 1000
	$(PY) -m experiments.bench.env --env fetch --envs 128 256 --steps 200
	$(PY) -m experiments.bench.env --env feeding --envs 32 256 --steps 200
	$(PY) -m experiments.bench.env --env ant --envs 128 256 --steps 200

## on a lent accelerator: MJX env and PPO throughput, projected table times (prints a table, writes JSON)
gpu-check: $(STAMP)
	$(PY) -m experiments.bench.gpu_check

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache
