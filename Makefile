# groundwatch: `make demo` and `make test` work from a fresh clone on a fresh machine.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-long lint bench install clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,sumo]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m sitl.demo

test: $(STAMP)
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
