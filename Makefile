# VisNav: `make demo` sets everything up and runs the approach demo; `make test` runs the tests.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-stamp
PKGS := visnav_msgs_py visnav_sim visnav_driver visnav_estimator visnav_testbed
EXAMPLES := examples/visnav_docking_controller
PURE_PATHS := $(shell sort -u config/pure_modules.txt 2>/dev/null)
RATE ?=
HARDWARE ?= 0
DOCK ?= 0

# DDS stays on this machine; every make invocation gets a domain of its own.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell echo $$(( ($$$$ % 100) + 1 )))
export MPLBACKEND := Agg

.PHONY: setup kernels soak test lint typecheck pytest demo bench sweep clean

setup: $(STAMP)

$(STAMP): requirements.txt $(foreach p,$(PKGS),src/$(p)/setup.py) $(foreach e,$(EXAMPLES),$(e)/setup.py)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip==26.3
	$(PY) -m pip install -q -r requirements.txt
	# visnav_msgs_py first: the driver's and the estimator's setup.py import its kernel_install
	$(PY) -m pip install -q --no-deps --no-build-isolation -e src/visnav_msgs_py
	$(PY) -m pip install -q --no-deps --no-build-isolation $(foreach p,$(filter-out visnav_msgs_py,$(PKGS)),-e src/$(p)) $(foreach e,$(EXAMPLES),-e $(e))
	$(KERNELS)
	touch $(STAMP)

# The numba kernels, compiled once here into the sources' __pycache__ (where the editable
# installs run them from), so that no node or test compiles them at its start. colcon
# builds do the same through the packages' setup.py install hooks.
KERNELS := env -u NUMBA_CACHE_DIR $(PY) -c "from visnav_driver.kernels import warm_up as d; \
	from visnav_estimator.estimator import warm_up as e; \
	from visnav_sim.closed_loop import warm_up as s; d(); e(); s()"

kernels: setup
	$(KERNELS)

lint: setup
	$(VENV)/bin/ruff check src examples test bench soak conftest.py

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

# The process-noise sweeps behind the accuracy limits in the README: two campaigns
# (visnav-campaign, one worker per core) and their reports in bags/sweep_*/report.
# Resumable: an interrupted sweep continues where it stopped.
SEEDS ?= 5
sweep: setup
	$(VENV)/bin/visnav-campaign run src/visnav_testbed/campaigns/sweep_zero_accel.yaml \
		--out bags/sweep_zero_accel --seeds $(SEEDS) --report
	$(VENV)/bin/visnav-campaign run src/visnav_testbed/campaigns/sweep_hold.yaml \
		--out bags/sweep_hold --seeds $(SEEDS) --report

# The soak (not part of make test): sim_node, estimator_node (ekf_imu) and recorder_node
# over SOAK_MINUTES of scenario time at SOAK_RATE x real time, stamps from 1.8e9 s;
# soak/out/soak.png and soak/out/soak.md, exit 1 when it does not hold.
SOAK_MINUTES ?= 30
SOAK_RATE ?= 5
soak: setup
	$(PY) soak/soak.py --minutes $(SOAK_MINUTES) --rate $(SOAK_RATE)

clean:
	rm -rf build install log bags/demo bags/demo_dock bags/sweep_zero_accel bags/sweep_hold .pytest_cache .mypy_cache .ruff_cache
