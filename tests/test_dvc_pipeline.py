"""CI reproduces the metric reports: the real `dvc repro` of the tiny profile, end to end.

In a temporary copy of this working tree (a fresh git repository), `make repro PROFILE=tiny`'s
command runs the whole DAG as a DVC experiment; then: `dvc status` is clean, every recursion's
metrics are present with every key, `dvc repro --force` rewrites byte-identical artifacts
(`dvc.lock` unchanged), `dvc push` / `dvc pull` round-trip them into a fresh clone, and editing
a library module marks exactly the stages that import it, and what follows them, stale.

A second copy runs `prepare` on a PASCAL3D+ fixture as a DVC experiment: the raw files are its
dependencies (an edit marks it stale) and the experiment's commit holds none of them.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import fixtures_pascal3d as F
import pandas as pd
import pytest
from defaults import committed_params

from pipeline.eval.evaluation import METRICS
from pipeline.hulls import load_hulls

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


def snapshot(dst: Path) -> Path:
    """A fresh git repository at ``dst`` holding this working tree (tracked and untracked files,
    not ignored ones), committed, with a local DVC remote beside it."""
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
    shutil.copy(committed_params(), dst / "params.yaml")  # the defaults, not a profile's values
    remote = dst.parent / "remote"
    sh("git", "init", "-q", cwd=dst)
    sh(sys.executable, "-m", "dvc", "remote", "add", "-d", "-f", "local", str(remote), cwd=dst)
    git("add", "-A", cwd=dst)
    git("commit", "-qm", "snapshot", cwd=dst)
    return dst


def dvc(*args: str, cwd: Path, timeout: int = 900) -> subprocess.CompletedProcess:
    return sh(sys.executable, "-m", "dvc", *args, cwd=cwd, timeout=timeout)


def stale_stages(repo: Path, *targets: str) -> set[str]:
    """The stages (of ``targets``, default all) that `dvc status` reports changed."""
    return set(json.loads(dvc("status", "--json", *targets, cwd=repo).stdout))


def downstream(repo: Path, stages: set[str]) -> set[str]:
    """``stages`` and every stage after them in the DAG (`dvc dag --dot --full`)."""
    edges = re.findall(r'"([^"]+)" -> "([^"]+)"', dvc("dag", "--dot", "--full", cwd=repo).stdout)
    out, todo = set(), list(stages)
    while todo:
        s = todo.pop()
        if s not in out:
            out.add(s)
            todo += [b for a, b in edges if a == s]
    return out


@pytest.fixture(scope="module")
def repo(tmp_path_factory) -> Path:
    """This working tree in a fresh repository, after the tiny profile's `dvc exp run`."""
    dst = snapshot(tmp_path_factory.mktemp("repro") / "repo")
    sh(sys.executable, "-m", "pph.tools.profile", "tiny", cwd=dst, timeout=1200)
    return dst


def test_status_clean_and_metrics_complete(repo):
    res = sh(sys.executable, "-m", "dvc", "status", cwd=repo)
    assert "up to date" in res.stdout, res.stdout
    for name in ("baseline", "r0", "r1", "r2", "r3"):
        metrics = json.loads((repo / "reports" / name / "metrics.json").read_text())
        detail = json.loads((repo / "reports" / name / "per_category.json").read_text())
        for split in ("test", "unlabeled"):
            assert list(metrics[split]) == sorted(METRICS)  # the headline: five means
            for m in METRICS:
                assert metrics[split][m] == detail[split][m]["mean"]
                assert len(detail[split][m]["per_category"]) == 5
            assert metrics[split]["mpjpe"] > 0
    for name in ("r1", "r2", "r3"):
        for f in ("filter.json", "search.json", "train_log.csv"):
            assert (repo / "reports" / name / f).is_file()
    summary = (repo / "reports" / "summary.md").read_text()
    assert "| r3 |" in summary and "MPJPE" in summary
    assert (repo / "reports" / "galleries" / "r1.png").is_file()


def test_suggest_ranks_an_experiment_as_it_ranks_the_workspace(repo, tmp_path):
    """``pph suggest --rev NAME`` reads the experiment's params and artifacts through DVC: the
    same ranking as the workspace that the experiment left behind (so this runs before the
    tests that edit the workspace)."""
    name = dvc("exp", "list", "--all-commits", "--name-only", cwd=repo).stdout.split()[0]
    here, there = tmp_path / "workspace", tmp_path / "experiment"
    sh(sys.executable, "-m", "pph", "suggest", "-r", "r3", "--count", "5", "--out", str(here),
       cwd=repo)
    sh(sys.executable, "-m", "pph", "suggest", "-r", "r3", "--count", "5", "--rev", name,
       "--out", str(there), cwd=repo)
    a, b = (pd.read_csv(d / "suggested.csv") for d in (here, there))
    assert a.drop(columns="image").equals(b.drop(columns="image"))
    assert b["image"].str.startswith(f"{name}:data/prepared/train.parquet#").all()


def test_benchmark_suggest_writes_each_arm_as_pph_suggest_ranks_it(repo, tmp_path,
                                                                   monkeypatch):
    """``pph benchmark suggest --ablations --typical``'s CSVs are ``pph suggest --rev``'s: all
    parts, random at the seed, each part at weight 0, and typicality alone per category, each
    from the benchmark's WEIGHTS (right after the fixture, as above)."""
    from pph.tools import bench_suggest

    name = dvc("exp", "list", "--all-commits", "--name-only", cwd=repo).stdout.split()[0]
    monkeypatch.setattr(bench_suggest, "COUNT", 5)
    monkeypatch.setattr(bench_suggest, "FOLDER", tmp_path / "bench")
    monkeypatch.chdir(repo)
    written = bench_suggest.make_suggestions(1, name, ablations=True, typical=True)
    assert sorted(written) == sorted(["score", "random", *(f"score without {p}" for p in (
        "uncertain", "rejected", "disagreement", "uncertain and rejected")),
        "typical, per category"])
    assert written["score without uncertain and rejected"] == (
        tmp_path / "bench/seed1-no-uncertain-rejected/suggested.csv")
    assert written["score without rejected"] == tmp_path / "bench/seed1-no-rejected/suggested.csv"
    for kind, args in (("score", []), ("random", ["--strategy", "random", "--seed", "1"]),
                       ("score without rejected", ["--weight", "rejected=0"]),
                       ("typical, per category", [
                           *(a for p in ("uncertain", "rejected", "disagreement", "scarcity")
                             for a in ("--weight", f"{p}=0")),
                           "--weight", "typical=1", "--per-category"])):
        out = tmp_path / kind.replace(",", "").replace(" ", "-")
        weights = [a for p, w in bench_suggest.WEIGHTS.items() for a in ("--weight", f"{p}={w}")]
        sh(sys.executable, "-m", "pph", "suggest", "-r", "r3", "--count", "5", "--rev", name,
           "--out", str(out), *weights, *args, cwd=repo)  # a later --weight replaces one
        assert (out / "suggested.csv").read_text() == written[kind].read_text(), kind
    assert all(len(pd.read_csv(p)) == 5 for p in written.values())


RECURSIONS = ("r1", "r2", "r3")  # params.yaml's, which the tiny profile keeps


def _at(*names: str) -> set[str]:
    return {f"{n}@{r}" for n in names for r in RECURSIONS}


@pytest.mark.parametrize(
    "module, direct, stale, untouched",
    [
        # imported by pipeline/pseudo/labelling.py, hence by filter and search; never by training
        # (the lazy pipeline/pseudo/__init__.py), so train_r0 and what only follows it stay clean
        (
            "pipeline/pseudo/agreement.py",
            _at("filter", "search"),
            _at("filter", "search", "train", "evaluate") | {"infer@r2", "infer@r3", "report"},
            {"prepare", "train_r0", "infer@r1"},
        ),
        # the search is also the train stage's (search.online), r0's included: all but the data
        (
            "pipeline/pseudo/search.py",
            _at("filter", "search", "train") | {"train_r0"},
            _at("infer", "filter", "search", "train", "evaluate")
            | {"train_r0", "evaluate_r0", "report"},
            {"prepare", "baseline"},
        ),
        (
            "pipeline/eval/evaluation.py",
            {"baseline", "evaluate_r0", "report"} | _at("evaluate"),
            {"baseline", "evaluate_r0", "report"} | _at("evaluate"),
            {"prepare", "train_r0", "infer@r1"},
        ),
    ],
)
def test_editing_a_module_marks_its_stages_and_what_follows_stale(
    repo, module, direct, stale, untouched
):
    path = repo / module
    original = path.read_bytes()
    try:
        path.write_bytes(original + b"\n# an edit\n")
        changed = stale_stages(repo)
    finally:
        path.write_bytes(original)
    assert changed == direct  # the stages whose deps cover the module, and no other
    assert downstream(repo, changed) == stale
    assert not untouched & downstream(repo, changed)
    assert stale_stages(repo) == set()  # restored: clean again for the other tests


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


# ---------------------------------------------------------------------------------------------
# PASCAL3D+: the raw data are dependencies of prepare, and never in git

P3D = "data/pascal3d"
P3D_SETS = (
    "data.source=pascal3d",
    "data.hulls=hulls/mine.yaml",  # a user's hull file (a copy of the built-in pascal3d)
    f"data.pascal3d.train_json={P3D}/pascal3d_train.json",
    f"data.pascal3d.val_json={P3D}/pascal3d_val.json",
    f"data.pascal3d.image_root={P3D}/images",
    "data.categories=[car,chair,diningtable]",
    "data.image_size=32",
)


@pytest.fixture(scope="module")
def p3d_repo(tmp_path_factory) -> Path:
    """A copy of the tree with a small PASCAL3D+ fixture at the documented place, after
    `dvc exp run -n p3d prepare` on it (the data themselves are never added to git)."""
    dst = snapshot(tmp_path_factory.mktemp("p3d") / "repo")
    F.small_dataset(dst / P3D, load_hulls("pascal3d"))
    (dst / "hulls").mkdir()
    shutil.copy(ROOT / "pipeline/hulls/builtin/pascal3d.yaml", dst / "hulls/mine.yaml")
    git("add", "hulls/mine.yaml", cwd=dst)
    git("commit", "-qm", "my hull file", cwd=dst)
    argv = ["exp", "run", "-n", "p3d"]
    for s in P3D_SETS:
        argv += ["-S", s]
    dvc(*argv, "prepare", cwd=dst, timeout=600)
    return dst


def test_exp_run_commits_no_raw_data_to_git(p3d_repo):
    refs = git("for-each-ref", "--format=%(refname)", "refs/exps", cwd=p3d_repo).stdout.split()
    ref = [r for r in refs if r.endswith("/p3d")]
    assert len(ref) == 1, refs
    files = git("ls-tree", "-r", "--name-only", ref[0], cwd=p3d_repo).stdout.split()
    assert "dvc.lock" in files and "hulls/mine.yaml" in files
    assert not [f for f in files if f.startswith(P3D + "/")], files
    lock = git("show", f"{ref[0]}:dvc.lock", cwd=p3d_repo).stdout
    for dep in ("pascal3d_train.json", "pascal3d_val.json", "images"):
        assert f"path: {P3D}/{dep}" in lock  # tracked by DVC, as a dependency
    assert "path: hulls/mine.yaml" in lock
    assert (p3d_repo / "data/prepared/train.parquet").is_file()


@pytest.mark.parametrize(
    "raw", [f"{P3D}/pascal3d_val.json", f"{P3D}/images/train/car_00.png", "hulls/mine.yaml"]
)
def test_editing_raw_data_marks_prepare_stale(p3d_repo, raw):
    assert stale_stages(p3d_repo, "prepare") == set()  # only prepare ran in this copy
    path = p3d_repo / raw
    original = path.read_bytes()
    try:
        path.write_bytes(original + (b"\n" if raw.endswith((".json", ".yaml")) else b"\0"))
        status = json.loads(dvc("status", "--json", "prepare", cwd=p3d_repo).stdout)
        dry = dvc("repro", "--dry", "prepare", cwd=p3d_repo).stdout
    finally:
        path.write_bytes(original)
    assert set(status) == {"prepare"}, status
    changed = status["prepare"][0]["changed deps"]
    assert set(changed.values()) == {"modified"}
    assert [p for p in changed if raw.startswith(p)], changed  # the file, or the image root
    assert "Running stage 'prepare'" in dry and "didn't change" not in dry
    assert stale_stages(p3d_repo, "prepare") == set()

