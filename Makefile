# Two entry points: `make demo` (the main job on the embedded toy world) and `make test`.
# Each sets up what it needs by itself: a virtual environment in .venv, the CPU build of torch,
# this package in editable mode with its dev extra, and the system library open3d needs.
# Set-up is stamped: a second run installs nothing unless pyproject.toml changed.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.pixarmesh-installed
# The CPU build of torch that lies on these machines' disk; pinned here only, never in pyproject.toml.
TORCH_PIN ?= torch==2.13.0

.PHONY: demo test setup system-deps clean-venv

setup: $(STAMP) system-deps

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade "pip>=23"
	$(PY) -m pip install --quiet "$(TORCH_PIN)"
	$(PY) -m pip install --quiet -e ".[dev]"
	@touch $(STAMP)

# open3d loads libusb-1.0 at import time; install it only where it is missing.
system-deps:
	@bash scripts/ensure_system_libs.sh

test: setup
	$(PY) -m pytest -q

demo: setup
	$(PY) -m pixarmesh demo --out runs/demo

clean-venv:
	rm -rf $(VENV)
