"""Shared fixtures of the reliability tests (``tests/test_reliability_*.py``).

``tiny_pipeline`` (session scope, built on first use only) runs prepare -> train r0 ->
infer r1 -> filter r1 -> search r1 as ``python -m pph`` subprocesses on a tiny
synthetic dataset, with this checkout on ``PYTHONPATH`` and every network connection refused
(a ``sitecustomize`` that patches :mod:`socket`). Paths inside the run directory follow
``dvc.yaml`` (``data/prepared``, ``models/r0/model.pt``, ``data/r1/mc``, ...), so a test can
copy inputs into its own directory and re-run a stage with the same command line.
"""

# ruff: noqa: E402  (the pin below must run before the imports that load numpy and torch)
from __future__ import annotations

from pipeline.runtime.numerics import pin_cpu_numerics

# The test process runs the kernels the stage processes run (pph.cli pins them), so results
# computed in-process compare with a stage's bytes; before torch/numpy load.
pin_cpu_numerics()

import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from defaults import committed_params

ROOT = Path(__file__).resolve().parents[1]
PARAMS = committed_params()

# 40 train samples (10 labeled), 20 test samples, 32 x 32 images; 4 epochs so that a killed
# training run has epochs left to resume; one torch thread (robust timing on shared cores).
TINY_SETS = (
    "data.n_train_per_category=8",
    "data.n_test_per_category=4",
    "data.labeled_fraction=0.25",
    "data.image_size=32",
    "train.epochs=4",
    "train.batch_size=8",
    "infer.n_dropout=4",
    "search.n_candidates=4",
    "train.num_threads=1",
)

PREPARED = "data/prepared/train.parquet"
STAGE_ARGS = {  # stage -> arguments, paths relative to the run directory (as in dvc.yaml)
    "prepare": ("--out", "data/prepared"),
    "train": (
        "-r",
        "r0",
        "--no-progress",
        "--data",
        PREPARED,
        "--out",
        "models/r0/model.pt",
        "--curve",
        "reports/r0/train_log.csv",
    ),
    "infer": (
        "-r",
        "r1",
        "--no-progress",
        "--model",
        "models/r0/model.pt",
        "--data",
        PREPARED,
        "--out",
        "data/r1/mc",
    ),
    "filter": (
        "-r",
        "r1",
        "--no-progress",
        "--mc",
        "data/r1/mc",
        "--data",
        PREPARED,
        "--out",
        "data/r1/filtered",
        "--metrics-out",
        "reports/r1/filter.json",
    ),
    "search": (
        "-r",
        "r1",
        "--no-progress",
        "--mc",
        "data/r1/mc",
        "--labels",
        "data/r1/filtered",
        "--data",
        PREPARED,
        "--out",
        "data/r1/targets",
        "--metrics-out",
        "reports/r1/search.json",
    ),
}
STAGE_OUT = {
    "prepare": "data/prepared",
    "train": "models/r0/model.pt",
    "infer": "data/r1/mc",
    "filter": "data/r1/filtered",
    "search": "data/r1/targets",
}

# Loaded by every stage process of the fixture: refuses DNS and inet connections, and logs the
# process so that a test can check the block was in force.
OFFLINE_SITECUSTOMIZE = """
import os, socket, sys

def _refuse(*args, **kwargs):
    raise OSError(101, "network access blocked by the reliability tests")

_connect, _connect_ex = socket.socket.connect, socket.socket.connect_ex

def connect(self, address):
    if self.family in (socket.AF_INET, socket.AF_INET6):
        _refuse()
    return _connect(self, address)

def connect_ex(self, address):
    if self.family in (socket.AF_INET, socket.AF_INET6):
        _refuse()
    return _connect_ex(self, address)

socket.socket.connect, socket.socket.connect_ex = connect, connect_ex
socket.getaddrinfo = socket.gethostbyname = socket.gethostbyname_ex = _refuse
with open(os.environ["PPH_OFFLINE_LOG"], "a") as _log:
    _log.write(" ".join(sys.orig_argv[1:4]) + "\\n")  # e.g. "-m pph prepare"
"""


def stage_argv(
    stage: str, *args: str, sets: tuple[str, ...] = TINY_SETS, params: Path | str = PARAMS
) -> list[str]:
    """``python -m pph STAGE --params P --set ... ARGS`` (``args`` after the options)."""
    argv = [sys.executable, "-m", "pph", stage, "--params", str(params)]
    for s in sets:
        argv += ["--set", s]
    return argv + list(args)


@dataclass
class TinyPipeline:
    root: Path  # run directory holding data/, models/, reports/
    env: dict[str, str]  # PYTHONPATH = offline sitecustomize + this checkout
    offline_log: Path  # one line per stage process that loaded the network block
    seconds: dict[str, float] = field(default_factory=dict)  # wall time of each stage

    sets = TINY_SETS
    args = STAGE_ARGS
    out = STAGE_OUT

    def argv(
        self, stage: str, *args: str, sets: tuple[str, ...] = TINY_SETS, params: Path | str = PARAMS
    ) -> list[str]:
        """The stage's command line (``args`` default to ``STAGE_ARGS[stage]``)."""
        return stage_argv(stage, *(args or STAGE_ARGS[stage]), sets=sets, params=params)

    def run(
        self,
        stage: str,
        *args: str,
        cwd: Path | None = None,
        sets: tuple[str, ...] = TINY_SETS,
        params: Path | str = PARAMS,
        timeout: float = 300,
    ) -> subprocess.CompletedProcess:
        """Run a stage to completion in ``cwd`` (default: the fixture's run directory)."""
        return subprocess.run(
            self.argv(stage, *args, sets=sets, params=params),
            cwd=cwd or self.root,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )


@pytest.fixture(scope="session")
def tiny_pipeline(tmp_path_factory) -> TinyPipeline:
    base = tmp_path_factory.mktemp("pph-tiny")
    offline = base / "offline"
    offline.mkdir()
    (offline / "sitecustomize.py").write_text(OFFLINE_SITECUSTOMIZE)
    log = base / "offline.log"
    env = {**os.environ, "PYTHONPATH": f"{offline}{os.pathsep}{ROOT}", "PPH_OFFLINE_LOG": str(log)}
    root = base / "run"
    root.mkdir()
    pipe = TinyPipeline(root, env, log)
    for stage in ("prepare", "train", "infer", "filter", "search"):
        t0 = time.perf_counter()
        res = pipe.run(stage)
        pipe.seconds[stage] = time.perf_counter() - t0
        assert res.returncode == 0, f"{stage} failed:\n{res.stderr[-3000:]}"
    return pipe
