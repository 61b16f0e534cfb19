# rerl_jax: every target that needs Python bootstraps .venv first (pinned by constraints.txt).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
ENV    ?= point_maze
METHOD ?= rerl
ARGS   ?=
RUN    ?=
# Test workers (pytest-xdist, one test file per worker at a time): the CPU machine has 2 cores,
# and compiling is single-threaded, so 2 workers keep both busy. TEST_WORKERS=0 runs serially.
TEST_WORKERS ?= 2

.PHONY: setup test test-fast lint train resume eval play plot bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q pip==26.3
	$(PY) -m pip install -q -c constraints.txt -e '.[test]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q --durations=15 -n $(TEST_WORKERS) --dist loadfile tests

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow" tests

lint: $(STAMP)
	$(VENV)/bin/ruff check rerl_jax envs experiments tests

train: $(STAMP)
	$(VENV)/bin/rerl-jax train --env $(ENV) --method $(METHOD) $(ARGS)

# Continue or inspect a run directory: make resume RUN=runs/point_maze-rerl-20261212-101500
resume: $(STAMP)
	$(VENV)/bin/rerl-jax train --resume $(RUN) $(ARGS)

eval: $(STAMP)
	$(VENV)/bin/rerl-jax eval $(RUN) $(ARGS)

play: $(STAMP)
	$(VENV)/bin/rerl-jax play $(RUN) $(ARGS)

plot: $(STAMP)
	$(VENV)/bin/rerl-jax plot $(RUN) $(ARGS)

bench: $(STAMP)
	$(PY) experiments/bench/train_throughput.py $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info

# A ready sweep of experiments/sweeps/ (docs/SWEEPS.md), e.g. make sweep SWEEP=ablation_beta_ant_maze
SWEEP ?= ablation_beta_point_maze
.PHONY: sweep
sweep: $(STAMP)
	$(PY) -m rerl_jax.sweep --spec $(SWEEP) $(ARGS)
