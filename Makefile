# snowcal: `make demo` sets up and runs the main job on the small built-in study; `make test` sets up
# and runs the test suite. Both install what they need (Debian's liggghts, the Python package).
PYTHON ?= python3
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
DEMO_DIR ?= demo
STAMP := .make-installed
SNOWCAL := $(PYTHON) -m calib

.PHONY: install demo test test-fast bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@command -v liggghts >/dev/null 2>&1 && command -v mpirun >/dev/null 2>&1 || { \
	  $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq liggghts liggghts-doc openmpi-bin; }
	$(PYTHON) -m pip install -q -e '.[test,dask]'
	@touch $(STAMP)

demo: install
	@[ -f $(DEMO_DIR)/study.toml ] || $(SNOWCAL) init $(DEMO_DIR) --preset small
	$(SNOWCAL) calibrate --study $(DEMO_DIR)/study.toml
	$(SNOWCAL) report --study $(DEMO_DIR)/study.toml

test: install
	$(PYTHON) -m pytest -q -ra

test-fast: install
	$(PYTHON) -m pytest -q -m "not liggghts"

bench: install
	$(PYTHON) bench/bench_measure.py
	$(PYTHON) bench/outlier_rates.py
	$(PYTHON) bench/bench_simulate.py
	$(PYTHON) bench/bench_dem_outline.py
	$(PYTHON) bench/bench_calibrate.py

clean:
	rm -rf $(STAMP) .pytest_cache build *.egg-info
