# Set-up and entry points. `.venv` is created on demand; torch is pinned (see requirements-pinned.txt).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
PROFILE ?= default
STAMP := $(VENV)/.installed

.PHONY: setup test repro bench lint clean-venv

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml requirements-pinned.txt
	$(BIN)/pip install --quiet -r requirements-pinned.txt
	$(BIN)/pip install --quiet -c requirements-pinned.txt -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest

# `make repro PROFILE=tiny` writes the untracked params.local.yaml naming the profile,
# which every stage reads on top of params.yaml; then runs the DAG.
repro: $(STAMP)
	$(BIN)/python -m stages.select_profile $(PROFILE)
	PATH=$(abspath $(BIN)):$$PATH $(BIN)/dvc repro
	PATH=$(abspath $(BIN)):$$PATH $(BIN)/dvc push -q || echo "dvc push failed: artifacts stay in the local cache"

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run_all

lint: $(STAMP)
	$(BIN)/ruff check .
