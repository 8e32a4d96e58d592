"""`make gpu-check` (benchmarks/gpu_check.py): its refusal without CUDA, its wheel unpacking, and
its whole logic on the CPU device, as the GPU machine would run it (no dvc, no venv's PyYAML or
ijson: they come from the wheels)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import textwrap
import zipfile
from pathlib import Path

import pytest

from benchmarks import gpu_check
from benchmarks.settings import ROOT

SITE = sysconfig.get_paths()["purelib"]


def test_without_cuda_it_exits_2_in_one_line(tmp_path):
    res = subprocess.run([sys.executable, "-m", "benchmarks.gpu_check", "--out",
                          str(tmp_path / "g.json")], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 2, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert res.stderr.startswith("gpu-check: no CUDA device here") and not res.stdout
    assert not (tmp_path / "g.json").exists()
    # the make target runs the same (make itself then says the recipe failed)
    res = subprocess.run(["make", "-s", "gpu-check", f"GPU_CHECK_ARGS=--out {tmp_path}/g.json"],
                         cwd=ROOT, capture_output=True, text=True)
    lines = [line for line in res.stderr.splitlines() if not line.startswith("make")]
    assert res.returncode != 0 and lines == [
        line for line in res.stderr.splitlines() if "no CUDA device here" in line]
    assert len(lines) == 1 and not (tmp_path / "g.json").exists()


def _wheel(folder: Path, dist: str, package: str, files: dict[str, str]) -> Path:
    path = folder / f"{dist}-1.0-py3-none-any.whl"
    with zipfile.ZipFile(path, "w") as archive:
        for name, text in files.items():
            archive.writestr(f"{package}/{name}", text)
        archive.writestr(f"{dist}-1.0.dist-info/METADATA", f"Name: {dist}\nVersion: 1.0\n")
    return path


def test_missing_packages_are_unpacked_from_their_wheels(tmp_path, monkeypatch):
    wheels = tmp_path / "wheels"
    wheels.mkdir()
    _wheel(wheels, "pph_fake_dist", "pph_fake_pkg", {"__init__.py": "VALUE = 7\n"})
    monkeypatch.setattr(gpu_check, "NEEDED", {"pph_fake_pkg": "pph-fake-dist", "json": "json"})
    monkeypatch.setattr(sys, "path", list(sys.path))
    assert gpu_check.missing_packages() == ["pph-fake-dist"]
    target = gpu_check.install_wheels(tmp_path / "site", wheels)
    assert target == tmp_path / "site" and sys.path[0] == str(target)
    assert (target / "pph_fake_pkg" / "__init__.py").read_text() == "VALUE = 7\n"
    assert gpu_check.missing_packages() == []
    assert gpu_check.install_wheels(tmp_path / "again", wheels) is None  # nothing missing


def test_a_missing_wheel_stops_in_one_line_naming_the_make_target(tmp_path, monkeypatch):
    monkeypatch.setattr(gpu_check, "NEEDED", {"pph_fake_pkg": "pph-fake-dist"})
    with pytest.raises(SystemExit) as stop:
        gpu_check.install_wheels(tmp_path / "site", tmp_path / "no-wheels")
    message = str(stop.value)
    assert "\n" not in message and "pph-fake-dist" in message and "make gpu-wheels" in message


# A stand-in for the GPU machine's Python: dvc is absent, and PyYAML and ijson are only
# importable from outside this venv's site-packages (the wheels the check unpacks).
BLOCKER = textwrap.dedent(f"""
    import sys

    SITE = {SITE!r}
    ABSENT = {{"dvc", "scmrepo"}}
    FROM_WHEELS = {{"yaml", "_yaml", "ijson"}}

    class GpuMachine:
        def find_spec(self, name, path=None, target=None):
            top = name.partition(".")[0]
            if top in ABSENT:
                raise ModuleNotFoundError(f"No module named {{name!r}} (the GPU machine)")
            if top not in FROM_WHEELS:
                return None
            for finder in sys.meta_path:
                if finder is self or not hasattr(finder, "find_spec"):
                    continue
                spec = finder.find_spec(name, path, target)
                if spec is not None:
                    if (spec.origin or "").startswith(SITE):
                        raise ModuleNotFoundError(f"No module named {{name!r}} (the GPU machine)")
                    return spec
            return None

    sys.meta_path.insert(0, GpuMachine())
""")


def _wheels_from_this_venv(folder: Path) -> None:
    """Wheels of PyYAML and ijson zipped from this venv's installed files."""
    folder.mkdir()
    for dist, package in (("PyYAML", "yaml"), ("ijson", "ijson")):
        path = folder / f"{dist.lower()}-0-py3-none-any.whl"
        with zipfile.ZipFile(path, "w") as archive:
            for file in sorted(Path(SITE, package).rglob("*.py")):
                archive.write(file, str(file.relative_to(SITE)))


@pytest.mark.slow
def test_the_whole_check_runs_on_the_cpu_device_as_on_the_gpu_machine(tmp_path):
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "sitecustomize.py").write_text(BLOCKER)
    _wheels_from_this_venv(tmp_path / "wheels")
    out = tmp_path / "gpu.json"
    env = dict(os.environ, PYTHONPATH=str(shim))
    res = subprocess.run([sys.executable, "-m", "benchmarks.gpu_check", "--device", "cpu",
                          "--quick", "--out", str(out), "--wheels", str(tmp_path / "wheels")],
                         cwd=ROOT, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    record = json.loads(out.read_text())
    stages = [row["stage"] for row in record["stages"]]
    assert stages == ["prepare", "train_r0 amp", "train_r0", "evaluate_r0", "infer", "filter",
                      "search", "train", "evaluate"]
    for row in record["stages"]:
        assert row["items"] > 0 and row["items_per_s"] > 0, row
        assert row["peak_device_bytes"] is None  # CPU: no CUDA memory to read
    assert record["counts"]["train"] == 24 and record["counts"]["unlabeled"] > 0
    ddp = record["torchrun"]
    assert ddp["returncode"] == 0 and ddp["model_written"], ddp
    parity = record["parity"]
    # the CPU against itself: the same arithmetic, the same dropout masks
    assert parity["fp32_within"] and parity["default_within"]
    assert max(parity["fp32"].values()) == 0.0
    assert parity["certainty_agreement"] == 1.0 and parity["label_agreement"] == 1.0
    assert record["nccl"] == {"ran": False, "why": "CPU"}
    assert "MC certainty decisions that agree: 100.0%" in res.stdout
    assert f"wrote {out}" in res.stdout
