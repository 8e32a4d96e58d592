# Set-up and entry points. `.venv` is created on demand; torch is pinned (see requirements-pinned.txt).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
PROFILE ?= default
STAMP := $(VENV)/.installed

.PHONY: setup test repro check-repro bench lint clean-venv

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

# `make repro` runs the DAG on params.yaml (the default profile); `make repro PROFILE=tiny`
# runs it as a DVC experiment with profiles/tiny.yaml's values (dvc exp run -S ...).
# Then the artifacts are pushed to the default DVC remote (a local directory, see README).
repro: $(STAMP)
	PATH=$(abspath $(BIN)):$$PATH $(BIN)/python -m pph.tools.profile $(PROFILE)
	PATH=$(abspath $(BIN)):$$PATH $(BIN)/dvc push -q

# `make check-repro`: `make repro`, then fail unless every committed metric figure and every
# dvc.lock output hash came out the same, printing what moved (`pph reproduce`; CI runs it
# from a clean clone). Elsewhere (a GPU, another architecture): `pph reproduce --tolerance 2`.
check-repro: repro
	PATH=$(abspath $(BIN)):$$PATH $(BIN)/python -m pph reproduce

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run_all

lint: $(STAMP)
	$(BIN)/ruff check .
