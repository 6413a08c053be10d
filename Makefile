# Two commands for a fresh machine:
#   make demo   set up the environment and register a simulated pair with the bundled weights
#   make test   set up the environment, check lint and formatting (ruff), and run the test suite
PYTHON ?= python3
VENV ?= .venv
PYTEST_ARGS ?=  # e.g. make test PYTEST_ARGS=--precision=fp32 (time the suite as an AVX2-only CPU runs it)
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip

.PHONY: setup demo lint test clean

$(VENV)/.installed: pyproject.toml
	@# Open3D needs libusb-1.0 at import time (Debian: libusb-1.0-0).
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then \
		if [ "$$(id -u)" = "0" ]; then (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) >/dev/null; \
		else echo "Open3D needs libusb-1.0: run 'sudo apt-get install libusb-1.0-0'"; exit 2; fi; fi
	$(PYTHON) -m venv $(VENV)
	@# The CPU build of torch first: a plain range would pull a multi-GB CUDA build.
	$(PIP) install -q "torch==2.13.0" || $(PIP) install -q "torch>=2.3" --index-url https://download.pytorch.org/whl/cpu
	$(PIP) install -q -e ".[dev]"
	touch $@

setup: $(VENV)/.installed

demo: setup
	$(VENV)/bin/bufferx demo

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test: setup lint
	@# Two pytest-xdist workers, each with half the cores (tests/conftest.py); a file's tests stay in one worker.
	$(PY) -m pytest -q -x -n 2 --dist loadfile --durations=15 $(PYTEST_ARGS) tests

clean:
	rm -rf $(VENV) build *.egg-info
