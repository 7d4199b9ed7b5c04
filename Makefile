# par4: `make run` (the paper's experiment) and `make test` do all set-up on a fresh machine.
# The venv (.venv) is built from requirements.txt (the one place dependencies are pinned), the
# interface package par4_msgs is built into it, par4 itself is installed editable, the compiled hot
# paths (par4_sim._plant_core, par4_control._control_core) are built next to their sources, and the real
# launch / ros2cli are installed from source archives where present (tools/install_ros2_tools.sh).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP_FILTER := grep -v "^WARNING: Location 'file:" || true
OUT ?= out/experiment

.PHONY: setup native ros2-tools run test lint bench clean

setup: $(VENV)/.deps.stamp $(VENV)/.par4_msgs.stamp $(VENV)/.par4.stamp native ros2-tools

$(VENV)/.deps.stamp: requirements.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@echo "[setup] installing pinned dependencies into $(VENV)"
	@set -o pipefail; $(PY) -m pip install -q -r requirements.txt 2>&1 | $(PIP_FILTER)
	@touch $@

$(VENV)/.par4_msgs.stamp: $(VENV)/.deps.stamp tools/build_interfaces.sh $(shell find interfaces/par4_msgs -type f 2>/dev/null)
	@bash tools/build_interfaces.sh $(VENV)

$(VENV)/.par4.stamp: $(VENV)/.deps.stamp setup.py setup.cfg
	@echo "[setup] installing par4 (editable) into $(VENV)"
	@set -o pipefail; $(PY) -m pip install -q --no-deps --no-build-isolation -e . 2>&1 | $(PIP_FILTER)
	@touch $@

# The simulator's compiled integrator and the controller's compiled tick (optional at run time:
# par4_sim.model and par4_control.controllers fall back to Python). Always asked: the script returns
# at once when the modules (in the packages, not in the venv) are there and newer than their
# sources and the venv's dependencies.
native: $(VENV)/.deps.stamp
	@bash tools/build_native.sh $(VENV)

# The real launch / launch_ros / ros2cli from their source archives, where those are on the machine
# (the script skips, saying so, where they are not; it is a no-op when up to date).
ros2-tools: $(VENV)/.par4_msgs.stamp
	@bash tools/install_ros2_tools.sh $(VENV)

run: setup
	$(VENV)/bin/par4 experiment --out $(OUT)

test: setup lint
	$(PY) -m pytest -q test

lint: $(VENV)/.deps.stamp
	$(VENV)/bin/ruff check .

bench: setup
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf build install log out .pytest_cache
