# groundwatch: `make demo` and `make test` work from a fresh clone on a fresh machine.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Real ArduPilot SITL for the tests against it (tests/integration/ardupilot.py; README "Against ArduPilot
# SITL"): ../shared/ardupilot beside the repository when it is there, or your own build (a folder with
# bin/arducopter and params/, or an ArduPilot checkout after ./waf copter plane).
ARDUPILOT_SITL_DIR ?= $(if $(wildcard ../shared/ardupilot/bin/arducopter),$(abspath ../shared/ardupilot))
export ARDUPILOT_SITL_DIR

.PHONY: demo test test-long lint bench install clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,sumo]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m sitl.demo

# The operator view's browser tests drive Debian's headless Chromium (chromium-driver for Selenium).
test: $(STAMP)
	command -v chromium >/dev/null && command -v chromedriver >/dev/null || \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q -m "not long"

# The long fault and endurance tests (network namespaces with nftables loss, kill loops). Needs root
# (network namespaces); installs nftables from Debian's packages when `nft` is missing.
test-long: $(STAMP)
	command -v nft >/dev/null || (apt-get update -qq && apt-get install -y -qq nftables)
	$(PY) -m pytest -q -m long

bench: $(STAMP)
	$(PY) -m pip install --quiet -e '.[test,bench]'
	$(PY) -m bench.table1
	$(PY) -m bench.filter_throughput

clean:
	rm -rf $(VENV) build *.egg-info
