# The README's commands. Every target creates .venv and installs the project into it when missing,
# so a fresh machine with only Python 3.11 and pip needs nothing else.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: sweep test test-slow bench gpu-check install clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

## the main job: the default sweep (prints a table, writes results/)
sweep: $(STAMP)
	$(PY) -m experiments.sweep

## the fast test suite (what CI runs)
test: $(STAMP)
	$(PY) -m pytest -q --durations=20

## every test, the slow-marked learning tests included
test-slow: $(STAMP)
	$(PY) -m pytest -q -m "slow or not slow"

## benchmarks (print a table, write JSON under bench_results/)
bench: $(STAMP)
	$(PY) -m experiments.bench_env
	$(PY) -m experiments.bench_ppo
	$(PY) -m experiments.bench_env --env lunar
	$(PY) -m experiments.bench_ppo --env lunar --runs 64 --steps 25600

## on a lent accelerator: MJX env and PPO throughput, projected table times (prints a table, writes JSON)
gpu-check: $(STAMP)
	$(PY) -m experiments.gpu_check

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache
