"""``pph reproduce``: did this run give the committed results? (``make check-repro`` runs it.)

Compares the workspace with git revision ``--rev`` (default ``HEAD``), after ``dvc repro``:

* default (exact): every figure of every committed metric file the DAG writes (each output of
  the committed ``dvc.lock`` that git tracks), every output hash in ``dvc.lock``, and then
  ``git diff`` of ``dvc.lock`` and ``reports/`` (not ``reports/bench/``: timings of the
  machine). Prints each figure that moved and by how much
  (and ``dvc metrics diff``), exit 1 if anything moved.
* ``--tolerance K``: where bytes cannot match (a GPU, another CPU architecture), each test-split
  mean of each recursion must lie within ``K`` seed standard deviations of the committed value;
  the deviations are the benchmark's measured seed spread (``reports/benchmark.json``).

Either way the first line says whether this is the environment that made the committed results
(``reports/environment.json`` at ``--rev``: its Python and ``requirements.lock``'s digest;
:mod:`pph.tools.environment`), so a moved figure can be told from a changed environment. That
file is not compared as a result: ``make repro`` rewrites it for the environment it ran in.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
import yaml

from pipeline.errors import UserError
from pipeline.report.reproduce import (
    Moved,
    changed_dependencies,
    check_tolerance,
    moved_figures,
    moved_outputs,
    outside_tolerance,
    seed_sigmas,
)
from pph.options import user_errors
from pph.tools import environment as env

LOCK = "dvc.lock"
SPREAD_FILE = "reports/benchmark.json"
BENCH = "reports/bench"  # benchmark timings (`make bench`, `pph benchmark cost`)


def _git(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], capture_output=True, text=True)


def _committed(rev: str, path: str) -> str:
    res = _git("show", f"{rev}:{path}")
    if res.returncode != 0:
        raise UserError(f"{path}: not in git revision {rev} ({res.stderr.strip()})")
    return res.stdout


def _at(rev: str, path: str) -> str | None:
    res = _git("show", f"{rev}:{path}")
    return res.stdout if res.returncode == 0 else None


def environment_line(rev: str) -> str:
    """Whether this interpreter's packages are those that made ``rev``'s results."""
    return env.describe_environment(
        rev,
        _at(rev, env.RECORD),
        _at(rev, env.LOCK),
        env.installed_versions(),
        env.python_version(),
    )


def _tracked(rev: str) -> set[str]:
    res = _git("ls-tree", "-r", "--name-only", rev)
    if res.returncode != 0:
        raise UserError(f"git revision {rev!r}: {res.stderr.strip()}")
    return set(res.stdout.splitlines())


def _load_json(text: str, where: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise UserError(f"{where}: not valid JSON ({exc})") from None


def _workspace(path: str) -> str | None:
    p = Path(path)
    return p.read_text() if p.is_file() else None


def _committed_outputs(lock: dict, tracked: set[str]) -> list[str]:
    """Outputs of the committed lock that git tracks (metrics, plots, summaries)."""
    paths = {
        out["path"]
        for entry in (lock.get("stages") or {}).values()
        for out in entry.get("outs") or []
    }
    return sorted(paths & tracked)


def _moved_text(path: str, committed: str, new: str | None) -> list[Moved]:
    if new is None:
        return [Moved(path, "present", "missing")]
    if path.endswith(".json"):
        return moved_figures(
            path, _load_json(committed, f"{path} at the revision"), _load_json(new, path)
        )
    if committed == new:
        return []
    old_lines, new_lines = committed.splitlines(), new.splitlines()
    changed = [
        i
        for i in range(max(len(old_lines), len(new_lines)))
        if (old_lines[i : i + 1] or [None]) != (new_lines[i : i + 1] or [None])
    ]
    first = changed[0]
    return [
        Moved(
            f"{path}:line {first + 1} ({len(changed)} of {len(old_lines)} lines differ)",
            (old_lines[first : first + 1] or [None])[0],
            (new_lines[first : first + 1] or [None])[0],
        )
    ]


def _exact(rev: str) -> int:
    lock_text = _committed(rev, LOCK)
    committed_lock = yaml.safe_load(lock_text) or {}
    new_text = _workspace(LOCK)
    if new_text is None:
        raise UserError(f"{LOCK}: missing in the workspace (run `dvc repro` first)")
    new_lock = yaml.safe_load(new_text) or {}
    moved: list[Moved] = moved_outputs(committed_lock, new_lock)
    files = _committed_outputs(committed_lock, _tracked(rev))
    for path in files:
        moved += _moved_text(path, _committed(rev, path), _workspace(path))
    # benchmark timings (reports/bench, `make bench`) and the environment record are about the
    # machine, not results: a run that reproduces may rewrite them
    diff = _git("diff", "--stat", rev, "--", LOCK, "reports", f":(exclude){env.RECORD}",
                f":(exclude){BENCH}")
    if not moved and not diff.stdout.strip():
        print(
            f"reproduced: {len(files)} committed result files and every output hash of "
            f"{LOCK} match {rev}"
        )
        return 0
    deps = changed_dependencies(committed_lock, new_lock)
    if moved:
        print(f"NOT reproduced: {len(moved)} figures or outputs differ from {rev}")
    elif deps:
        print(
            f"NOT reproduced: every figure and output hash matches {rev}, but {LOCK} records "
            f"other code or params: they changed after {rev}'s lock was made (commit the "
            f"regenerated {LOCK})"
        )
    else:
        print(f"NOT reproduced: every figure and output hash matches {rev}, but files differ")
    for m in moved:
        print(f"  {m.describe()}")
    for dep, stages in deps.items():
        few = ", ".join(stages[:3]) + (f" and {len(stages) - 3} more" if len(stages) > 3 else "")
        print(f"  {LOCK} dependency {dep}: changed for {len(stages)} stage(s) ({few})")
    if diff.stdout.strip():
        print(f"git diff --stat {rev} -- {LOCK} reports:\n{diff.stdout.rstrip()}")
    metrics = subprocess.run(
        [sys.executable, "-m", "dvc", "metrics", "diff", rev, "--precision", "6"],
        capture_output=True,
        text=True,
    )
    if metrics.returncode == 0 and metrics.stdout.strip():
        print(f"dvc metrics diff {rev}:\n{metrics.stdout.rstrip()}")
    return 1


def _tolerance(rev: str, k: float) -> int:
    spread = _load_json(_committed(rev, SPREAD_FILE), f"{SPREAD_FILE} at {rev}").get("spread")
    sigmas = seed_sigmas(spread or {})
    if not sigmas:
        raise UserError(
            f"{SPREAD_FILE}: field 'spread' has no r0_std/final_std per metric "
            "(run `pph benchmark report` with the seed runs)"
        )
    committed, new = {}, {}
    for path in sorted(
        p for p in _tracked(rev) if p.startswith("reports/r") and p.endswith("/metrics.json")
    ):
        rec = path.split("/")[1]
        committed[rec] = _load_json(_committed(rev, path), f"{path} at {rev}")
        text = _workspace(path)
        if text is None:
            raise UserError(f"{path}: missing in the workspace (run `dvc repro` first)")
        new[rec] = _load_json(text, path)
    outside, compared = outside_tolerance(committed, new, sigmas, k)
    if not outside:
        print(
            f"within tolerance: {compared} test-split means of {len(committed)} recursions "
            f"lie within {k:g} seed standard deviations of {rev}"
        )
        return 0
    print(f"OUTSIDE tolerance: {len(outside)} of {compared} test-split means")
    for o in outside:
        print(f"  {o.describe()}")
    return 1


@user_errors
def command(
    rev: Annotated[str, typer.Option(help="git revision holding the committed results")] = "HEAD",
    tolerance: Annotated[
        float | None,
        typer.Option(help="compare test-split means within this many seed std devs, not bytes"),
    ] = None,
) -> None:
    """Check that the workspace's results (after `dvc repro`) are the committed ones."""
    if tolerance is not None:
        check_tolerance(tolerance, "--tolerance")  # before any file is read
    _tracked(rev)  # a bad revision stops here, in one line
    print(environment_line(rev), flush=True)
    code = _exact(rev) if tolerance is None else _tolerance(rev, tolerance)
    raise typer.Exit(code=code)
