# Set-up is idempotent: the venv is created when missing and the package
# (re)installed whenever pyproject.toml changes.
PYTHON ?= python3
VENV ?= .venv
# The CPU wheel of this version lies on the build machine's disk; a GPU user
# chooses another build, e.g. make test TORCH_SPEC="torch==2.13.0 --index-url ...".
TORCH_SPEC ?= torch==2.13.0
BIN := $(VENV)/bin
STAMP := $(VENV)/.deepksoc-installed

.PHONY: setup demo test test-fast bench lint clean

setup: $(STAMP)

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q $(TORCH_SPEC)
	$(BIN)/python -m pip install -q -e ".[dev,sweep]"
	touch $(STAMP)

demo: setup
	$(BIN)/python -m deepksoc.demo

# a worker per core (pytest-xdist), each test file on one worker (its module fixtures built once)
PARALLEL ?= -n auto --dist loadfile

test: setup
	$(BIN)/python -m pytest $(PARALLEL)

test-fast: setup
	$(BIN)/python -m pytest $(PARALLEL) -m "not slow"

bench: setup
	$(BIN)/python scripts/bench_simulator.py

lint: setup
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache
