# snowcal: `make demo` sets up and runs the main job on the small built-in study; `make test` sets up
# and runs the test suite. Both install what they need: Debian's liggghts (apt) and the Python package
# in a virtual environment in this checkout (.venv), since Debian's Python refuses system pip (PEP 668).
PYTHON ?= python3
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
DEMO_DIR ?= demo
VENV ?= .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.snowcal-installed
SNOWCAL := $(VPY) -m calib

.PHONY: install system-deps demo test test-fast lint verify bench fresh-check clean

install: $(STAMP)

system-deps:
	@command -v liggghts >/dev/null 2>&1 && command -v mpirun >/dev/null 2>&1 || { \
	  $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq liggghts liggghts-doc openmpi-bin; }

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory system-deps
	@[ -x $(VPY) ] || $(PYTHON) -m venv $(VENV) || { \
	  echo "make: could not create $(VENV): install python3-venv (apt-get install python3-venv)"; exit 2; }
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q -e '.[test,dask]'
	@touch $(STAMP)

demo: install
	@[ -f $(DEMO_DIR)/study.toml ] || $(SNOWCAL) init $(DEMO_DIR) --preset small
	$(SNOWCAL) calibrate --study $(DEMO_DIR)/study.toml
	$(SNOWCAL) report --study $(DEMO_DIR)/study.toml

test: install
	$(VPY) -m pytest -q -ra

# ruff over the tree ([tool.ruff] in pyproject.toml); to be added to `test` once the tree is formatted
lint: install
	$(VPY) -m ruff check calib tests bench

test-fast: install
	$(VPY) -m pytest -q -m "not liggghts"

verify: install
	$(SNOWCAL) verify

bench: install
	$(VPY) bench/bench_measure.py
	$(VPY) bench/outlier_rates.py
	$(VPY) bench/bench_simulate.py
	$(VPY) bench/bench_dem_outline.py
	$(VPY) bench/bench_calibrate.py
	$(VPY) bench/bench_diagnose_calibration.py

# Repeat README's two commands on a fresh debootstrapped Debian 12 root (needs root; takes minutes).
fresh-check:
	$(SUDO) bash tools/fresh_debian_check.sh

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
