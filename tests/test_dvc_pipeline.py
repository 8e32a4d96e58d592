"""CI reproduces the metric reports: the real `dvc repro` of the tiny profile, end to end.

In a temporary copy of this working tree (a fresh git repository), `make repro PROFILE=tiny`'s
command runs the whole DAG as a DVC experiment; then: `dvc status` is clean, every recursion's
metrics are present with every key, `dvc repro --force` rewrites byte-identical artifacts
(`dvc.lock` unchanged), and `dvc push` / `dvc pull` round-trip them into a fresh clone.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.evaluation import METRICS

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
pytestmark = pytest.mark.slow


def sh(*args: str, cwd: Path, timeout: int = 900) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", "DVC_NO_ANALYTICS": "1"}
    env.pop("PYTHONPATH", None)
    res = subprocess.run(
        list(args), cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert res.returncode == 0, (
        f"{' '.join(args)} failed:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    )
    return res


def git(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return sh("git", "-c", "user.name=ci", "-c", "user.email=ci@localhost", *args, cwd=cwd)


@pytest.fixture(scope="module")
def repo(tmp_path_factory) -> Path:
    """A fresh repository holding this working tree (tracked and untracked, not ignored)."""
    dst = tmp_path_factory.mktemp("repro") / "repo"
    files = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        check=True,
    ).stdout.split(b"\0")
    for name in filter(None, files):
        src = ROOT / name.decode()
        if src.is_file():
            (dst / name.decode()).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / name.decode())
    remote = dst.parent / "remote"
    sh("git", "init", "-q", cwd=dst)
    sh(sys.executable, "-m", "dvc", "remote", "add", "-d", "-f", "local", str(remote), cwd=dst)
    git("add", "-A", cwd=dst)
    git("commit", "-qm", "snapshot", cwd=dst)
    sh(sys.executable, "-m", "stages.profile", "tiny", cwd=dst, timeout=1200)
    return dst


def test_status_clean_and_metrics_complete(repo):
    res = sh(sys.executable, "-m", "dvc", "status", cwd=repo)
    assert "up to date" in res.stdout, res.stdout
    for name in ("baseline", "r0", "r1", "r2", "r3"):
        metrics = json.loads((repo / "reports" / name / "metrics.json").read_text())
        for split in ("test", "unlabeled"):
            for m in METRICS:
                assert "mean" in metrics[split][m] and "per_category" in metrics[split][m]
                assert len(metrics[split][m]["per_category"]) == 5
            assert metrics[split]["mpjpe"]["mean"] > 0
    for name in ("r1", "r2", "r3"):
        for f in ("filter.json", "search.json", "train_log.csv"):
            assert (repo / "reports" / name / f).is_file()
    summary = (repo / "reports" / "summary.md").read_text()
    assert "| r3 |" in summary and "MPJPE" in summary
    assert (repo / "reports" / "galleries" / "r1.png").is_file()


def test_forced_rerun_is_byte_identical(repo):
    lock = (repo / "dvc.lock").read_bytes()
    metrics = (repo / "reports" / "r3" / "metrics.json").read_bytes()
    sh(sys.executable, "-m", "dvc", "repro", "--force", cwd=repo, timeout=1200)
    assert (repo / "dvc.lock").read_bytes() == lock
    assert (repo / "reports" / "r3" / "metrics.json").read_bytes() == metrics


def test_push_pull_roundtrip(repo, tmp_path):
    sh(sys.executable, "-m", "dvc", "push", "-q", cwd=repo)
    git("add", "-A", cwd=repo)
    git("commit", "-qm", "tiny results", cwd=repo)
    clone = tmp_path / "clone"
    sh("git", "clone", "-q", str(repo), str(clone), cwd=tmp_path)
    sh(sys.executable, "-m", "dvc", "pull", "-q", cwd=clone)
    res = sh(sys.executable, "-m", "dvc", "status", cwd=clone)
    assert "up to date" in res.stdout, res.stdout
    for rel in (
        "data/r2/targets/part-00000.parquet",
        "data/r2/filtered/part-00000.parquet",
        "models/r3/model.pt",
    ):
        assert (clone / rel).read_bytes() == (repo / rel).read_bytes(), rel
