# VisNav: `make demo` sets everything up and runs the approach demo; `make test` runs the tests.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-stamp
PKGS := visnav_msgs_py visnav_sim visnav_driver visnav_estimator visnav_testbed
EXAMPLES := examples/visnav_docking_controller
PURE_PATHS := $(shell cat config/pure_modules.txt 2>/dev/null)
RATE ?=
HARDWARE ?= 0
DOCK ?= 0

# DDS stays on this machine; every make invocation gets a domain of its own.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell echo $$(( ($$$$ % 100) + 1 )))
export MPLBACKEND := Agg

.PHONY: setup test lint typecheck pytest demo bench sweep clean

setup: $(STAMP)

$(STAMP): requirements.txt $(foreach p,$(PKGS),src/$(p)/setup.py) $(foreach e,$(EXAMPLES),$(e)/setup.py)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip==26.3
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps --no-build-isolation $(foreach p,$(PKGS),-e src/$(p)) $(foreach e,$(EXAMPLES),-e $(e))
	touch $(STAMP)

lint: setup
	$(VENV)/bin/ruff check src examples test bench conftest.py

typecheck: setup
	$(VENV)/bin/mypy --strict $(PURE_PATHS)

pytest: setup
	$(VENV)/bin/pytest -q -p no:cacheprovider

test: lint typecheck pytest

# DOCK=1: the docking closed loop (sim_node, estimator_node, the reference controller,
# recorder_node) instead of the approach.
demo: setup
ifeq ($(DOCK),1)
	$(PY) -m visnav_testbed.dock_demo $(if $(RATE),--rate $(RATE)) --out bags/demo_dock
else
	$(PY) -m visnav_estimator.demo $(if $(RATE),--rate $(RATE)) --hardware $(HARDWARE) --out bags/demo
endif

BENCH_STAMP := $(VENV)/.bench-stamp

$(BENCH_STAMP): requirements-bench.txt $(STAMP)
	$(PY) -m pip install -q -r requirements-bench.txt
	touch $(BENCH_STAMP)

bench: setup $(BENCH_STAMP)
	$(PY) bench/run_all.py

# The process-noise sweeps behind the accuracy limits in the README (SEEDS=20 for the
# Monte Carlo size of make bench: 20 minutes on 2 cores; 5 take about 5).
SEEDS ?= 5
sweep: setup
	$(PY) bench/sweep_process_noise.py --seeds $(SEEDS)

clean:
	rm -rf build install log bags/demo bags/demo_dock .pytest_cache .mypy_cache .ruff_cache
