# The README's two commands: `make run` and `make test`. Each sets the machine up first
# (Debian packages, .venv, the patched EvoGym build) and does nothing twice.
SHELL := /bin/bash
VENV  := .venv
PY    := $(VENV)/bin/python
RUN_DIR ?= runs/quick-thrower-gat-local
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 42

.PHONY: setup run test test-fast bench clean

setup:
	@bash scripts/setup_env.sh

# the real system: manager + 2 trainer workers + simulator bridge, one process each
run: setup
	$(PY) scripts/run_system.py --task Thrower-v0 --method gat-local --config config/quick.yaml --out $(RUN_DIR) --workers 2

test: setup
	$(PY) -m pytest -q

test-fast: setup
	$(PY) -m pytest -q -m "not slow"

bench: setup
	$(PY) bench/run_all.py

clean:
	rm -rf build install log .pytest_cache
