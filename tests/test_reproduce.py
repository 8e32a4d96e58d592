"""``pph reproduce``: exact comparison with the committed results, and the tolerance check."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.report.reproduce import (
    Moved,
    changed_dependencies,
    flatten,
    moved_figures,
    moved_outputs,
    outside_tolerance,
    seed_sigmas,
)
from pph.tools.environment import LOCK as REQUIREMENTS_LOCK
from pph.tools.environment import RECORD, environment_record, installed_versions, lock_pins

ROOT = Path(__file__).resolve().parents[1]


def _metrics(mpjpe: float, l2: float) -> dict:
    """A ``metrics.json`` as evaluate writes it: each split's means."""
    return {"test": {"mpjpe": mpjpe, "l2_all": l2}, "unlabeled": {"mpjpe": mpjpe + 1.0}}


def test_flatten_and_moved_figures_name_every_changed_leaf():
    old = {"a": {"b": 1.0, "c": [1, 2]}, "d": "x"}
    assert list(flatten(old)) == [("a.b", 1.0), ("a.c[0]", 1), ("a.c[1]", 2), ("d", "x")]
    new = {"a": {"b": 1.5, "c": [1, 2, 3]}, "d": "x"}
    moved = moved_figures("m.json", old, new)
    assert moved == [Moved("m.json:a.b", 1.0, 1.5), Moved("m.json:a.c[2]", None, 3)]
    assert moved[0].delta == 0.5 and "+0.5" in moved[0].describe()
    assert moved_figures("m.json", old, old) == []
    assert moved_figures("m", {"x": float("nan")}, {"x": float("nan")}) == []


def test_moved_outputs_compares_lock_hashes_per_stage():
    lock = {"stages": {"a": {"outs": [{"path": "o1", "md5": "1"}, {"path": "o2", "md5": "2"}]}}}
    new = {"stages": {"a": {"outs": [{"path": "o1", "md5": "1"}, {"path": "o2", "md5": "9"}]}}}
    assert moved_outputs(lock, lock) == []
    assert moved_outputs(lock, new) == [Moved("dvc.lock:a/o2", "2", "9")]


def test_changed_dependencies_names_each_path_and_param_file_with_its_stages():
    def stage(code: str, lr: float) -> dict:
        return {
            "deps": [{"path": "pipeline/x.py", "md5": code}, {"path": "data/d", "md5": "d"}],
            "params": {"params.yaml": {"train.lr": lr}},
            "outs": [{"path": "o", "md5": "o"}],
        }

    lock = {"stages": {"a": stage("1", 0.1), "b": stage("1", 0.1)}}
    assert changed_dependencies(lock, lock) == {}
    new = {"stages": {"a": stage("2", 0.1), "b": stage("2", 0.2), "c": stage("1", 0.1)}}
    assert changed_dependencies(lock, new) == {
        "data/d": ["c"],
        "params:params.yaml": ["b", "c"],
        "pipeline/x.py": ["a", "b", "c"],
    }


def test_outside_tolerance_uses_r0_and_final_sigmas():
    sig = seed_sigmas(
        {
            "mpjpe": {"r0_std": 1.0, "final_std": 0.5},
            "runs": ["x"],
            "l2_all": {"r0_std": 2.0, "final_std": 1.0},
        }
    )
    assert sig == {"mpjpe": {"r0": 1.0, "final": 0.5}, "l2_all": {"r0": 2.0, "final": 1.0}}
    committed = {"r0": _metrics(10.0, 8.0), "r1": _metrics(9.0, 7.0)}
    new = {"r0": _metrics(11.9, 8.0), "r1": _metrics(10.1, 7.0)}
    outside, compared = outside_tolerance(committed, new, sig, 2.0)
    assert compared == 4
    assert [(o.recursion, o.metric) for o in outside] == [("r1", "mpjpe")]  # 2.2 sigma
    with pytest.raises(ValueError, match="> 0"):
        outside_tolerance(committed, new, sig, 0.0)
    with pytest.raises(KeyError, match="r1"):
        outside_tolerance(committed, {"r0": new["r0"]}, sig, 2.0)


def _sh(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "DVC_NO_ANALYTICS": "1"}
    return subprocess.run(list(args), cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture
def committed_repo(tmp_path: Path) -> Path:
    """A git repository with a dvc.lock, two recursions' metrics and the benchmark spread."""
    repo = tmp_path / "repo"
    (repo / "reports" / "r0").mkdir(parents=True)
    (repo / "reports" / "r1").mkdir()
    (repo / "reports" / "r0" / "metrics.json").write_text(json.dumps(_metrics(16.0, 12.0)))
    (repo / "reports" / "r1" / "metrics.json").write_text(json.dumps(_metrics(15.0, 11.0)))
    (repo / "reports" / "benchmark.json").write_text(
        json.dumps(
            {
                "spread": {
                    "mpjpe": {"r0_std": 0.9, "final_std": 1.1},
                    "l2_all": {"r0_std": 0.6, "final_std": 0.9},
                }
            }
        )
    )
    lock = {
        "schema": "2.0",
        "stages": {
            f"evaluate_{r}": {
                "cmd": "x",
                "outs": [{"path": f"reports/{r}/metrics.json", "md5": r, "size": 1}],
            }
            for r in ("r0", "r1")
        },
    }
    (repo / "dvc.lock").write_text(yaml.safe_dump(lock))
    for cmd in (
        ("init", "-q"),
        ("add", "-A"),
        ("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "results"),
    ):
        assert _sh("git", *cmd, cwd=repo).returncode == 0
    return repo


def _reproduce(repo: Path, *args: str) -> subprocess.CompletedProcess:
    return _sh(sys.executable, "-m", "pph", "reproduce", *args, cwd=repo)


def test_reproduce_passes_on_committed_results(committed_repo):
    res = _reproduce(committed_repo)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "reproduced: 2 committed result files" in res.stdout


def test_reproduce_fails_when_a_committed_metric_is_edited_by_hand(committed_repo):
    path = committed_repo / "reports" / "r1" / "metrics.json"
    path.write_text(json.dumps(_metrics(15.25, 11.0)))
    res = _reproduce(committed_repo)
    assert res.returncode == 1
    assert "reports/r1/metrics.json:test.mpjpe: 15 -> 15.25 (+0.25" in res.stdout
    # within 2 seed sigmas (final std 1.1) but not within 0.1
    assert _reproduce(committed_repo, "--tolerance", "2").returncode == 0
    res = _reproduce(committed_repo, "--tolerance", "0.1")
    assert res.returncode == 1 and "r1 test mpjpe: 15 -> 15.25" in res.stdout


@pytest.mark.parametrize("tolerance", ["-1", "0", "nan", "inf"])
def test_reproduce_refuses_a_tolerance_that_is_not_a_positive_number(committed_repo, tolerance):
    """A negative tolerance used to end in the library's ValueError traceback."""
    res = _reproduce(committed_repo, "--tolerance", tolerance)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "error: --tolerance: expected a finite number of standard deviations > 0, "
        f"got {float(tolerance)}"
    ]


def test_reproduce_names_a_moved_output_hash_and_a_missing_file(committed_repo):
    lock = yaml.safe_load((committed_repo / "dvc.lock").read_text())
    lock["stages"]["evaluate_r0"]["outs"][0]["md5"] = "other"
    (committed_repo / "dvc.lock").write_text(yaml.safe_dump(lock))
    (committed_repo / "reports" / "r1" / "metrics.json").unlink()
    res = _reproduce(committed_repo)
    assert res.returncode == 1
    assert "dvc.lock:evaluate_r0/reports/r0/metrics.json: 'r0' -> 'other'" in res.stdout
    assert "reports/r1/metrics.json: 'present' -> 'missing'" in res.stdout
    res = _reproduce(committed_repo, "--tolerance", "2")
    assert res.returncode == 2 and "reports/r1/metrics.json: missing" in res.stderr


def test_reproduce_says_when_only_the_locked_code_changed(committed_repo):
    """Outputs the same, a dependency's hash not: the lock needs committing, and which
    dependency changed for which stages is named."""
    lock = yaml.safe_load((committed_repo / "dvc.lock").read_text())
    for entry in lock["stages"].values():
        entry["deps"] = [{"path": "pipeline/x.py", "md5": "new"}]
    (committed_repo / "dvc.lock").write_text(yaml.safe_dump(lock))
    res = _reproduce(committed_repo)
    assert res.returncode == 1
    assert "every figure and output hash matches HEAD, but dvc.lock records other code" in (
        res.stdout
    )
    assert (
        "dvc.lock dependency pipeline/x.py: changed for 2 stage(s) (evaluate_r0, evaluate_r1)"
        in res.stdout
    )


def _commit_environment(repo: Path, lock_text: str, **record_changes) -> None:
    """Commit a requirements.lock and the reports/environment.json of a run made with it."""
    (repo / REQUIREMENTS_LOCK).write_text(lock_text)
    record = environment_record(lock_text, lock_pins(lock_text))  # as if installed as locked
    record.update(record_changes)
    (repo / RECORD).write_text(json.dumps(record, indent=2) + "\n")
    for cmd in (
        ("add", "-A"),
        ("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "env"),
    ):
        assert _sh("git", *cmd, cwd=repo).returncode == 0


def test_reproduce_says_first_when_the_environment_is_not_recorded(committed_repo):
    res = _reproduce(committed_repo)
    assert res.returncode == 0
    assert res.stdout.splitlines()[0].startswith("environment: not recorded at HEAD")


def test_reproduce_says_first_that_a_package_is_at_another_version(committed_repo):
    here = installed_versions()
    same = f"pyyaml=={here['pyyaml']} \\\n    --hash=sha256:00\ntyper=={here['typer']} \\\n"
    _commit_environment(committed_repo, same)
    res = _reproduce(committed_repo)
    assert res.returncode == 0, res.stdout + res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].startswith("environment: the one that made HEAD's results")
    assert lines[1].startswith("reproduced: 2 committed result files")

    _commit_environment(committed_repo, same.replace(f"pyyaml=={here['pyyaml']}", "pyyaml==0.1"))
    for args in ((), ("--tolerance", "2")):
        res = _reproduce(committed_repo, *args)
        assert res.returncode == 0, res.stdout + res.stderr  # the results still match
        assert res.stdout.splitlines()[0] == (
            "environment DIFFERS from the one that made HEAD's results: "
            f"pyyaml {here['pyyaml']} (made with 0.1); what moved may come from that, not "
            "from the code (`make setup` installs requirements.lock)"
        )


def test_reproduce_does_not_compare_the_environment_record_as_a_result(committed_repo):
    """`make repro` rewrites reports/environment.json for the environment it ran in."""
    _commit_environment(committed_repo, "pyyaml==0.1 \\\n", python="2.7.18")
    (committed_repo / RECORD).write_text('{"python": "3.99"}\n')
    res = _reproduce(committed_repo)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "python " in res.stdout.splitlines()[0] and "(made with 2.7.18)" in res.stdout


def test_reproduce_ignores_benchmark_timings_a_bench_run_rewrites(committed_repo):
    """`make bench` rewrites reports/bench/*.json with this machine's timings: not results."""
    bench = committed_repo / "reports" / "bench"
    bench.mkdir()
    (bench / "recursion.json").write_text('{"wall_s": 129.8}\n')
    for cmd in (("add", "-A"), ("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "b")):
        assert _sh("git", *cmd, cwd=committed_repo).returncode == 0
    (bench / "recursion.json").write_text('{"wall_s": 160.1}\n')
    (bench / "train.json").write_text('{"wall_s": 1.0}\n')
    res = _reproduce(committed_repo)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "reproduced: 2 committed result files" in res.stdout
    # anything else under reports/ still counts
    (committed_repo / "reports" / "summary.md").write_text("new\n")
    _sh("git", "add", "reports/summary.md", cwd=committed_repo)
    res = _reproduce(committed_repo)
    assert res.returncode == 1 and "but files differ" in res.stdout
