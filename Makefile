# Set-up and entry points. `.venv` is created on demand and gets requirements.lock, the whole
# environment with hashes (`make lock` regenerates it from pyproject.toml and
# requirements-pinned.txt). INSTALL=ranges installs pyproject.toml's ranges instead (another
# Python, a CUDA build of torch: README, "Reproducible numerics").
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
PROFILE ?= default
INSTALL ?= locked
STAMP := $(VENV)/.installed-$(INSTALL)
LOCK := requirements.lock
# where the lock's torch (the CPU build) lies; pip's own configuration may name it too
WHEELS ?= /opt/wheels

.PHONY: setup test test-fast repro check-repro bench lint clean-venv lock check-lock gpu-check gpu-wheels

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml $(LOCK)
ifeq ($(INSTALL),locked)
	$(BIN)/pip install --quiet --require-hashes --find-links $(WHEELS) -r $(LOCK)
	$(BIN)/pip install --quiet --no-deps -e .
else ifeq ($(INSTALL),ranges)
	$(BIN)/pip install --quiet -e '.[dev]'
else
	$(error INSTALL=$(INSTALL): expected locked or ranges)
endif
	touch $(STAMP)

setup: $(STAMP)

# `make lock`: resolve pyproject.toml (every extra) under requirements-pinned.txt again, keeping
# the locked versions the ranges still admit (UPGRADE=1: the newest); commit the result.
# `make check-lock` (CI, and tests/test_lock.py) fails in one line when it was not rerun.
lock: $(STAMP)
	$(BIN)/python -m pph.tools.lock compile --find-links $(WHEELS) $(if $(UPGRADE),--upgrade)

check-lock:
	$(PYTHON) -m pph.tools.lock check

test: $(STAMP)
	$(BIN)/python -m pytest

# the suite without the `slow` marker (the DVC reproductions, the PASCAL3D+ smoke run, the
# cost model's and gpu-check's end-to-end runs): for the edit-test loop, not for CI
test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow"

# `make repro` runs the DAG on params.yaml (the default profile); `make repro PROFILE=tiny`
# runs it as a DVC experiment with profiles/tiny.yaml's values (dvc exp run -S ...);
# TARGETS=prepare (stage names) runs those stages and what they need only.
# The default profile's run records its environment (Python, requirements.lock's digest) in
# reports/environment.json, no DVC stage's file, which `pph reproduce` compares with its own.
# Then the artifacts are pushed to the default DVC remote (a local directory, see README).
repro: $(STAMP)
	PATH=$(abspath $(BIN)):$$PATH $(BIN)/python -m pph.tools.profile $(PROFILE) $(TARGETS)
	if [ "$(PROFILE)" = default ] && [ -z "$(TARGETS)" ]; then $(BIN)/python -m pph.tools.lock record; fi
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

# `make gpu-check`: the pascal3d profile's stages on the first CUDA machine, in minutes
# (benchmarks/gpu_check.py; exit 2 without CUDA; reports/bench/gpu.json). It needs no venv: on a
# GPU machine without ours, the Python that holds torch runs it (`make gpu-check
# CHECK_PYTHON=python3`, or `python3 -m benchmarks.gpu_check`), with `make gpu-wheels`'s folder
# (the pure-Python packages it may lack) copied beside it. docs/pascal3d.md, "The first GPU".
CHECK_PYTHON ?= $(if $(wildcard $(BIN)/python),$(BIN)/python,$(PYTHON))
GPU_PYTHON_VERSION ?= 3.12

gpu-check:
	$(CHECK_PYTHON) -m benchmarks.gpu_check $(GPU_CHECK_ARGS)

gpu-wheels:
	$(PYTHON) -m pip download --quiet --only-binary :all: --python-version $(GPU_PYTHON_VERSION) \
		--platform manylinux2014_x86_64 --dest .gpu-wheels ijson PyYAML
