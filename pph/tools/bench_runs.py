"""Where ``pph benchmark report`` finds each experiment's results: its Git ref, else its record.

A run of ``pph benchmark run`` is a DVC experiment: its metric files and ``params.yaml`` sit on
a Git ref under ``refs/exps``, which ``git clone`` does not fetch and which stays on the machine
that ran it (``dvc exp push`` needs a Git remote). So the report keeps one committed record per
experiment, ``reports/benchmark/runs/<name>.json``: the ref and commit it came from, the run's
params (dotted leaves), the metric files of each recursion it reproduced, their per-recursion
means (:func:`pipeline.report.study.curves`) and, for the reference run, the search-choice
table. A clone, or a machine without the refs, renders the committed report from the records;
a ref, where there is one, replaces its experiment's record.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import yaml

from pipeline.errors import UserError
from pipeline.report.study import curves
from pph.config import _flatten as flatten_params  # dotted leaves, lists as values

RUNS = Path("reports/benchmark/runs")
RECURSIONS = ("r0", "r1", "r2", "r3")
# evaluate's full tree is per_category.json; runs made before the headline/detail split kept
# the same tree in metrics.json, which is read when a ref has no per_category.json
STAGE_FILES = {"metrics": ("per_category.json", "metrics.json"), "filter": ("filter.json",),
               "search": ("search.json",)}


def git(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], capture_output=True, text=True, check=check)


def yaml_at(rev: str, path: str) -> dict | None:
    """``path`` at Git revision ``rev``, parsed; None when the revision lacks it."""
    proc = git("show", f"{rev}:{path}", check=False)
    return yaml.safe_load(proc.stdout) if proc.returncode == 0 else None


def ref_params(ref: str) -> dict[str, Any] | None:
    """The ``params.yaml`` at ``ref`` as dotted leaves; None when the ref has none."""
    params = yaml_at(ref, "params.yaml")
    return None if params is None else dict(flatten_params(params))


def experiment_refs() -> dict[str, str]:
    """Experiment name -> newest Git ref under ``refs/exps``."""
    out = git("for-each-ref", "--sort=-committerdate", "--format=%(refname)",
              "refs/exps").stdout.split()
    refs: dict[str, str] = {}
    for ref in out:
        refs.setdefault(ref.rsplit("/", 1)[-1], ref)
    return refs


def read_run(ref: str, recursions: tuple[str, ...] = RECURSIONS) -> dict[str, dict]:
    """``{recursion: {"metrics"|"filter"|"search": dict}}`` of one experiment ref."""
    run: dict[str, dict] = {}
    for r in recursions:
        parts = {}
        for key, names in STAGE_FILES.items():
            for fname in names:
                proc = git("show", f"{ref}:reports/{r}/{fname}", check=False)
                if proc.returncode == 0:
                    try:
                        parts[key] = json.loads(proc.stdout)
                    except json.JSONDecodeError as exc:
                        raise UserError(f"{ref}:reports/{r}/{fname}: not JSON ({exc})") from None
                    break
        if "metrics" in parts:
            run[r] = parts
    return run


def record_from_ref(name: str, ref: str, recursions: tuple[str, ...]) -> dict[str, Any] | None:
    """The record of experiment ``name`` from its ref; None when the ref holds no metrics of
    ``recursions``. Its params are None when the ref has no ``params.yaml``."""
    run = read_run(ref, recursions)
    if not run:
        return None
    return {
        "name": name,
        "ref": ref,
        "commit": git("rev-parse", ref).stdout.strip(),
        "source": "ref",
        "params": ref_params(ref),
        "stage_files": run,
        "digest": curves(run),
    }


def record_path(name: str, directory: Path = RUNS) -> Path:
    return directory / f"{name}.json"


def read_record(name: str, directory: Path = RUNS) -> dict[str, Any] | None:
    """The committed record of ``name``, None when there is none; a clear error when the file
    is not one (not JSON, or a field missing)."""
    path = record_path(name, directory)
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: not JSON ({exc})") from None
    missing = [k for k in ("name", "ref", "commit", "params", "digest") if k not in record]
    if missing or record.get("name") != name:
        what = f"no {', '.join(missing)}" if missing else f"name {record.get('name')!r}"
        raise UserError(f"{path}: not the benchmark record of {name} ({what})")
    if record.get("stage_files"):
        record["digest"] = curves(record["stage_files"])  # the metric files are the source
    return record


def record_json(record: dict[str, Any]) -> str:
    return json.dumps(record, indent=1, sort_keys=True) + "\n"


__all__ = ["RUNS", "experiment_refs", "read_record", "read_run", "record_from_ref",
           "record_json", "record_path", "ref_params", "yaml_at"]
