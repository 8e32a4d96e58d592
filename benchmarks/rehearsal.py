"""One PASCAL3D+ recursion rehearsed on a generated fixture: the stages as DVC runs them.

The cost model (:mod:`benchmarks.cost`) and the GPU check (:mod:`benchmarks.gpu_check`) both
need the real stages on real-sized inputs without the real data: a C3DPO-format fixture of all
12 classes (``tests/fixtures_pascal3d.generated_dataset``: the JSON files and photographs of
PASCAL3D+'s typical 500 x 375 px), the committed ``params.yaml`` with a profile's overlay and a
few keys of the rehearsal's own (the fixture's paths, the step count), then the stage commands
exactly as ``dvc.yaml`` spells them (``prepare``, ``train_r0``, ``evaluate_r0`` and recursion
``r1``'s ``infer``, ``filter``, ``search``, ``train``, ``evaluate``), read from ``dvc.yaml`` so
the rehearsal cannot drift from the pipeline. No DVC is needed: each stage runs as
``python -m benchmarks.rehearsal child ...``, a process of its own that runs the ``pph``
command in-process and reports its wall time, its peak resident memory and, on CUDA, the peak
device memory torch allocated (``torch.cuda.max_memory_allocated``).
"""

from __future__ import annotations

import json
import os
import resource
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from benchmarks.settings import ROOT, committed_params

# The stages of one recursion after recursion 0, in dvc.yaml's order; the names of dvc.yaml
# (foreach stages as NAME@r1).
ONE_OFF = ("prepare", "train_r0", "evaluate_r0")
RECURSION = ("infer", "filter", "search", "train", "evaluate")
STAGES = (*ONE_OFF, *RECURSION)
# PASCAL3D+'s photographs are mostly 500 px wide, 333-375 px high.
SOURCE_HW = (375, 500)


@dataclass(frozen=True)
class StageRun:
    """What one stage's process measured: seconds running the command (``import_s`` before
    it, loading torch and the stage's modules), peak RSS, peak CUDA memory (None on CPU)."""

    stage: str
    run_s: float
    import_s: float
    peak_rss_bytes: int
    peak_cuda_bytes: int | None
    log: str


def write_fixture(base: Path, n_train: int, n_val: int, seed: int = 0) -> dict[str, Path]:
    """C3DPO's two JSON files and their images under ``base`` (all 12 classes, cycling)."""
    sys.path.insert(0, str(ROOT / "tests"))
    from fixtures_pascal3d import generated_dataset

    from pipeline.hulls import load_hulls

    data = generated_dataset(base, load_hulls("pascal3d"), n_train, n_val, SOURCE_HW, seed=seed)
    return {"train_json": data.train_json, "val_json": data.val_json,
            "image_root": data.image_root}


def rehearsal_overrides(
    fixture: dict[str, Path], steps: int, device: str, extra: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The keys a rehearsal sets over the profile: the fixture, random backbone weights (the
    FLOPs and memory do not depend on them), one epoch of ``steps`` steps per training stage,
    the device, then ``extra``."""
    keys: dict[str, Any] = {
        "data.hulls": str(ROOT / "pipeline/hulls/builtin/pascal3d.yaml"),
        **{f"data.pascal3d.{k}": str(v) for k, v in fixture.items()},
        "model.backbone_weights": None,
        "train.epochs": 1,
        "train.recursion_epochs": 1,
        "train.steps_per_epoch": steps,
        "train.device": device,
    }
    return keys | (extra or {})


def write_params(dest: Path, profile: str, overrides: dict[str, Any]) -> Path:
    """The committed ``params.yaml`` with ``profiles/<profile>.yaml`` and ``overrides`` applied,
    written whole to ``dest/params.yaml`` and checked by the config loader."""
    from pph.config import load_config, profile_overrides

    base, _ = committed_params(dest / "committed")
    tree = yaml.safe_load(base.read_text())
    pairs = [*profile_overrides(profile, ROOT / "profiles"), *overrides.items()]
    for dotted, value in pairs:
        node = tree
        *parents, leaf = dotted.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    # one recursion is all a rehearsal runs; the chain's later ones are never read
    tree["recursions"] = {"r1": {"prev": "r0"}}
    path = dest / "params.yaml"
    path.write_text(yaml.safe_dump(tree, sort_keys=False))
    load_config(path)  # a bad key or value stops here, naming the file
    return path


def stage_commands(dvc_yaml: Path = ROOT / "dvc.yaml") -> dict[str, list[str]]:
    """Each rehearsed stage's ``pph`` arguments as ``dvc.yaml`` writes its ``cmd`` (the
    launcher as one process, the foreach stages for ``r1`` after ``r0``)."""
    spec = yaml.safe_load(dvc_yaml.read_text())["stages"]
    out = {}
    for name in STAGES:
        cmd = spec[name]["cmd"] if name in ONE_OFF else spec[name]["do"]["cmd"]
        cmd = (cmd.replace("${launcher}", "python").replace("${key}", "r1")
               .replace("${item.prev}", "r0"))
        words = shlex.split(cmd)
        if words[:3] != ["python", "-m", "pph"]:
            raise ValueError(f"{dvc_yaml}: stage {name}: expected 'python -m pph ...', got {cmd}")
        out[name] = words[3:]
    return out


def with_path(env: dict[str, str] | os._Environ, *folders: Path) -> dict[str, str]:
    """A copy of ``env`` with ``folders`` in front of its ``PYTHONPATH``."""
    out = dict(env)
    out["PYTHONPATH"] = os.pathsep.join(
        p for p in (*map(str, folders), out.get("PYTHONPATH", "")) if p)
    return out


def run_stage(
    stage: str,
    pph_args: list[str],
    params: Path,
    work: Path,
    python: str = sys.executable,
    env: dict[str, str] | None = None,
) -> StageRun:
    """Run one stage command in its own process in ``work``; a failure stops with its log."""
    report = work / f".stage-{stage}.json"
    report.unlink(missing_ok=True)
    run_env = with_path(os.environ if env is None else env, ROOT)
    cmd = [python, "-m", "benchmarks.rehearsal", "child", str(report), "--",
           *pph_args, "--params", str(params)]
    res = subprocess.run(cmd, cwd=work, env=run_env, capture_output=True, text=True)
    log = res.stdout + res.stderr
    if res.returncode != 0 or not report.is_file():
        tail = "\n".join(log.strip().splitlines()[-25:])
        raise RuntimeError(f"rehearsal stage {stage} failed (exit {res.returncode}):\n{tail}")
    figures = json.loads(report.read_text())
    return StageRun(stage, figures["run_s"], figures["import_s"], figures["peak_rss_bytes"],
                    figures["peak_cuda_bytes"], log)


def count_samples(prepared: Path) -> dict[str, int]:
    """Entries of the prepared data: train, test, and the unlabeled train samples."""
    import pyarrow.parquet as pq

    train = pq.read_table(prepared / "train.parquet", columns=["is_labeled"])
    labeled = sum(bool(v) for v in train.column("is_labeled").to_pylist())
    n_test = pq.read_metadata(prepared / "test.parquet").num_rows
    return {"train": train.num_rows, "test": n_test, "unlabeled": train.num_rows - labeled}


def _child(report: Path, pph_args: list[str]) -> int:
    """Run ``pph *pph_args`` in this process and write what it cost to ``report``."""
    start = time.perf_counter()
    sys.argv = ["pph", *pph_args]
    import pph.cli  # pins the CPU numerics, imports the stage's module

    imported = time.perf_counter()
    code = 0
    try:
        pph.cli.app()
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
    finished = time.perf_counter()
    cuda = None
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available() and torch.cuda.is_initialized():
        cuda = int(torch.cuda.max_memory_allocated())
    if code == 0:
        report.write_text(json.dumps({
            "run_s": finished - imported,
            "import_s": imported - start,
            "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
            "peak_cuda_bytes": cuda,
        }))
    return code


if __name__ == "__main__":
    if len(sys.argv) < 4 or sys.argv[1] != "child" or sys.argv[3] != "--":
        print("usage: python -m benchmarks.rehearsal child REPORT.json -- PPH-ARGS...",
              file=sys.stderr)
        raise SystemExit(2)
    raise SystemExit(_child(Path(sys.argv[2]), sys.argv[4:]))
