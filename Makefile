# snowcal: `make demo` sets up and runs the main job on the small built-in study; `make test` sets up
# and runs the test suite. Both install what they need: Debian's liggghts (apt) and the Python package
# in a virtual environment in this checkout (.venv), since Debian's Python refuses system pip (PEP 668).
PYTHON ?= python3
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
DEMO_DIR ?= demo
VENV ?= .venv
VBIN := $(abspath $(VENV))/bin
VPY := $(VBIN)/python
STAMP := $(VENV)/.snowcal-installed
SNOWCAL := $(VBIN)/snowcal
# Every recipe runs with the venv first on PATH, so `snowcal` and `python` there are this checkout's.
export PATH := $(VBIN):$(PATH)
export VIRTUAL_ENV := $(abspath $(VENV))
# Debian packages the tests and the demo need: the engine and its MPI launcher, headless chromium and a
# font (the HTML report test), EGL/Mesa for pyvista's off-screen pile renders, python3-venv for the venv.
# The already-installed check covers each one.
# Without recommends: liggghts recommends paraview, which nothing here uses.
APT_PKGS ?= liggghts liggghts-doc openmpi-bin chromium fonts-liberation libegl1 libegl-mesa0 libgl1-mesa-dri \
  python3-venv
NEED_BINS ?= liggghts mpirun chromium

.PHONY: install system-deps demo test test-fast lint verify bench fresh-check clean

install: $(STAMP)

system-deps:
	@if command -v dpkg-query >/dev/null 2>&1; then \
	  missing=$$(for p in $(APT_PKGS); do \
	    dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q 'ok installed' || echo $$p; done); \
	else missing=$$(for b in $(NEED_BINS); do command -v $$b >/dev/null 2>&1 || echo $$b; done); fi; \
	if [ -n "$$missing" ]; then \
	  echo "make: installing Debian packages:" $$missing; \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get update -qq && \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(APT_PKGS) \
	    || { echo "make: apt-get install failed; install these yourself: $(APT_PKGS)"; exit 2; }; fi
	@for b in $(NEED_BINS); do command -v $$b >/dev/null 2>&1 || { \
	  echo "make: '$$b' is still missing after installing $(APT_PKGS)"; exit 2; }; done

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory system-deps
	@$(VPY) -m pip --version >/dev/null 2>&1 || { rm -rf $(VENV) && $(PYTHON) -m venv $(VENV); } || { \
	  echo "make: could not create $(VENV): install python3-venv (apt-get install python3-venv)"; exit 2; }
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q -e '.[test,dask]'
	@touch $(STAMP)

demo: install
	@[ -f $(DEMO_DIR)/study.toml ] || $(SNOWCAL) init $(DEMO_DIR) --preset small
	$(SNOWCAL) calibrate --route seek --study $(DEMO_DIR)/study.toml
	$(SNOWCAL) report --study $(DEMO_DIR)/study.toml

# make test runs lint first, then pytest. It installed LIGGGHTS, so a LIGGGHTS test must run, never skip
# (conftest turns a skip into an error).
test: install lint
	SNOWCAL_REQUIRE_LIGGGHTS=1 SNOWCAL_REQUIRE_CHROMIUM=1 OPENBLAS_NUM_THREADS=1 $(VPY) -m pytest -q -ra

# ruff over the tree ([tool.ruff] in pyproject.toml): the linter, then the formatter's check (changes nothing)
LINT_DIRS := calib tests bench tools
lint: install
	$(VPY) -m ruff check $(LINT_DIRS)
	$(VPY) -m ruff format --check $(LINT_DIRS)

test-fast: install
	$(VPY) -m pytest -q -m "not liggghts"

verify: install
	$(SNOWCAL) verify

bench: install
	$(VPY) bench/bench_measure.py
	$(VPY) bench/bench_measure_speed.py
	$(VPY) bench/outlier_rates.py
	$(VPY) bench/bench_simulate.py
	$(VPY) bench/bench_dem_outline.py
	$(VPY) bench/bench_calibrate.py
	$(VPY) bench/bench_diagnose_calibration.py
	$(VPY) bench/pile_cost.py

# Repeat README's two commands on a fresh debootstrapped Debian 12 root (needs root; takes minutes).
# FRESH_ARGS=--demo also runs make demo there (most of an hour); see tools/fresh_debian_check.sh --help.
fresh-check:
	$(SUDO) bash tools/fresh_debian_check.sh $(FRESH_ARGS)

# Removes what make and the build made (the venv, caches, build output); leaves $(DEMO_DIR)/ (your results).
clean:
	rm -rf $(VENV) .pytest_cache build dist *.egg-info
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
