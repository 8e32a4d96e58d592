"""Where ``pph benchmark report`` finds each experiment's results: DVC's experiment, else its
committed record.

A run of ``pph benchmark run`` is a DVC experiment: its metric files and ``params.yaml`` sit on
an experiment commit, which ``git clone`` does not fetch and which stays on the machine that ran
it (``dvc exp push`` needs a Git remote). So the report keeps one committed record per
experiment, ``reports/benchmark/runs/<name>.json``: the ref and commit it came from, the run's
params (dotted leaves), the metric files of each recursion it reproduced, their per-recursion
means (:func:`pipeline.report.study.curves`) and, for the reference run, the search-choice
table. A clone, or a machine without the experiments, renders the committed report from the
records; an experiment run with the plan's params, where there is one, replaces its record.

Everything is read through DVC: the experiments of every baseline commit from DVC's own
listing (what ``dvc exp list --all-commits`` prints; ``dvc.api.exp_show`` covers one baseline
at a time and takes about 0.7 s per commit), their files with ``dvc.api.DVCFileSystem`` at the
experiment's revision. The record needs more than DVC's metrics: ``dvc.api.exp_show`` and
``metrics_show`` give each recursion's ``metrics.json`` (the five headline means), not
``per_category.json``, ``filter.json`` and ``search.json``; ``exp_show``'s params are display
values (200 as 200.0, lists and booleans as strings) and ``metrics_show`` stops at a declared
metrics file that a partial run lacks (an added recursion it did not reproduce).
"""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path
from typing import Any, NamedTuple

import yaml

from pipeline.errors import UserError
from pipeline.report.study import RunSpec, curves
from pph.config import flatten as flatten_params  # dotted leaves, lists as values
from pph.config import parse_override
from pph.tools.bench_plan import Plan, exp_settings, load_plan

RUNS = Path("reports/benchmark/runs")
RECURSIONS = ("r0", "r1", "r2", "r3")
# evaluate's full tree is per_category.json; runs made before the headline/detail split kept
# the same tree in metrics.json, which is read when a run has no per_category.json
STAGE_FILES = {"metrics": ("per_category.json", "metrics.json"), "filter": ("filter.json",),
               "search": ("search.json",)}
# Keys added to params.yaml after runs were made, each with the value that does what the code
# did before the key existed: a run whose params.yaml lacks the key is the run with that value
# (:func:`settings_mismatch`). Kept here, not in pph/config.py, which every stage depends on.
ADDED_KEYS: dict[str, Any] = {
    "train.balance_unlabeled_seg": False,
    "infer.alpha_decay": 1.0,
    "filter.oracle_labels": "none",
    "data.extra_labeled": "data/README.md",  # pph.data.NO_RAW_INPUT: no samples added
}
_MISSING = object()


class Experiment(NamedTuple):
    """One DVC experiment: its Git ref (``refs/exps/<baseline>/<name>``) and commit."""

    ref: str
    commit: str


def experiment_refs() -> dict[str, Experiment]:
    """Experiment name -> its newest run (by commit time) over every baseline commit."""
    from dvc.repo import Repo
    from dvc.repo.experiments.refs import ExpRefInfo

    with Repo() as repo:
        found = [(repo.scm.resolve_commit(sha).commit_time, str(ExpRefInfo(baseline, name)),
                  sha, name)
                 for baseline, runs in repo.experiments.ls(all_commits=True).items()
                 for name, sha in runs if name]
    out: dict[str, Experiment] = {}
    for _, ref, sha, name in sorted(found, key=lambda f: f[0], reverse=True):
        out.setdefault(name, Experiment(ref, sha))
    return out


def _warn(line: str) -> None:
    print(line, file=sys.stderr)


def _text_at(fs: Any, path: str) -> str | None:
    try:
        return fs.read_text(path)
    except FileNotFoundError:
        return None


def files_at(rev: str) -> Any:
    """A ``dvc.api.DVCFileSystem`` of the repository at ``rev`` (a ref, a commit, HEAD)."""
    from dvc.api import DVCFileSystem

    return DVCFileSystem(".", rev=rev)


def yaml_at(rev: str, path: str) -> dict | None:
    """``path`` at revision ``rev``, parsed; None when the revision lacks it."""
    text = _text_at(files_at(rev), path)
    return None if text is None else yaml.safe_load(text)


def ref_params(ref: str, fs: Any = None) -> dict[str, Any] | None:
    """The ``params.yaml`` at ``ref`` as dotted leaves; None when the ref has none."""
    text = _text_at(fs or files_at(ref), "params.yaml")
    return None if text is None else dict(flatten_params(yaml.safe_load(text)))


def read_run(ref: str, recursions: tuple[str, ...] = RECURSIONS, fs: Any = None
             ) -> dict[str, dict]:
    """``{recursion: {"metrics"|"filter"|"search": dict}}`` of one experiment."""
    fs = fs or files_at(ref)
    # only the report folders the run has (a missing folder costs DVC a second to rule out)
    present = {Path(p).name for p in fs.ls("reports", detail=False)} if fs.isdir("reports") \
        else set()
    run: dict[str, dict] = {}
    for r in (r for r in recursions if r in present):
        parts = {}
        for key, names in STAGE_FILES.items():
            for fname in names:
                text = _text_at(fs, f"reports/{r}/{fname}")
                if text is not None:
                    try:
                        parts[key] = json.loads(text)
                    except json.JSONDecodeError as exc:
                        raise UserError(f"{ref}:reports/{r}/{fname}: not JSON ({exc})") from None
                    break
        if "metrics" in parts:
            run[r] = parts
    return run


def record_from_ref(name: str, exp: Experiment, recursions: tuple[str, ...]
                    ) -> dict[str, Any] | None:
    """The record of experiment ``name`` from its run; None when the run holds no metrics of
    ``recursions``. Its params are None when the run has no ``params.yaml``."""
    fs = files_at(exp.ref)
    run = read_run(exp.ref, recursions, fs)
    if not run:
        return None
    return {
        "name": name,
        "ref": exp.ref,
        "commit": exp.commit,
        "source": "ref",
        "params": ref_params(exp.ref, fs),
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


def head_params() -> dict:
    """HEAD's ``params.yaml``, which every run of the plan starts from."""
    head = yaml_at("HEAD", "params.yaml")
    if head is None:
        raise UserError("params.yaml: not in HEAD; the plan's runs start from HEAD")
    return head


def planned_params(spec: RunSpec, base: dict, loaded: Plan | None = None) -> dict[str, Any]:
    """Every leaf of ``base`` (HEAD's ``params.yaml``) with the experiment's settings
    (:func:`pph.tools.bench_plan.exp_settings` of plan ``loaded``) applied: the params the
    plan's run of ``spec`` has."""
    params = dict(flatten_params(base))
    params.update(parse_override(setting) for setting in exp_settings(spec, loaded))
    return params


def settings_mismatch(found: dict[str, Any] | None, spec: RunSpec, head: dict | None = None,
                      loaded: Plan | None = None) -> list[str]:
    """The params in which a run (``found``: its ``params.yaml`` as dotted leaves, None when it
    has none) differs from the plan's run of ``spec`` (HEAD's ``params.yaml`` with its
    settings: :func:`planned_params`), as ``key=found (plan: expected)``: a run made before the
    plan or a default changed, or before a key existed (unless the plan wants the value that
    :data:`ADDED_KEYS` says the code before it had); empty when the run is the plan's.
    ``head``: HEAD's params (:func:`head_params`), read when not given."""
    if found is None:
        return ["params.yaml (not in the run)"]
    expected = planned_params(spec, head_params() if head is None else head, loaded)
    out = []
    for key in [*expected, *(k for k in found if k not in expected)]:
        want, got = expected.get(key, _MISSING), found.get(key, _MISSING)
        if got is _MISSING and key in ADDED_KEYS and want == ADDED_KEYS[key]:
            continue  # made before the key existed, with the code that the value reproduces
        if want != got:
            shown = "missing" if got is _MISSING else repr(got)
            out.append(f"{key}={shown} (plan: "
                       f"{'no such key' if want is _MISSING else repr(want)})")
    return out


def recursions_of(spec: RunSpec) -> tuple[str, ...]:
    """The recursions an experiment reproduces: all (with those its overrides add to
    params.yaml's ``recursions``), or those its ``targets`` name (a run of ``evaluate_r0``
    only still carries the workspace's older ``reports/r1..`` files, which are not its
    results)."""
    added = (key.split(".")[1] for key, _ in map(parse_override, spec.overrides)
             if key.startswith("recursions."))
    every = RECURSIONS + tuple(r for r in added if r not in RECURSIONS)
    if not spec.targets:
        return every
    return tuple(r for r in every if any(t.endswith((f"_{r}", f"@{r}")) for t in spec.targets))


def collect_runs(specs: list[RunSpec], head: dict, directory: Path = RUNS,
                 loaded: Plan | None = None) -> tuple[dict[str, dict], dict[str, list[str]]]:
    """Each planned experiment's record: from its newest DVC experiment when there is one and
    it was run with the plan's params (:func:`settings_mismatch` against ``head``, HEAD's
    ``params.yaml``), else from its committed record in ``directory`` when that one was; and,
    for the experiments that have only other runs, what differs (``stale``: the newest run's
    :func:`settings_mismatch`), with a warning on stderr."""
    loaded = loaded or load_plan()
    refs = experiment_refs()
    records, stale = {}, {}
    for spec in specs:
        committed = read_record(spec.name, directory)
        candidates = []
        if spec.name in refs:
            fresh = record_from_ref(spec.name, refs[spec.name], recursions_of(spec))
            if fresh is not None and committed and committed["commit"] == fresh["commit"] \
                    and "search_diagnostics" in committed:
                # the table read once from the DVC cache that held the experiment's targets
                fresh["search_diagnostics"] = committed["search_diagnostics"]
            candidates.append(fresh)
        candidates = [c for c in (*candidates, committed) if c is not None]
        for record in candidates:
            if not settings_mismatch(record["params"], spec, head, loaded):
                records[spec.name] = record
                break
        else:
            if candidates:
                newest = candidates[0]
                stale[spec.name] = settings_mismatch(newest["params"], spec, head, loaded)
                _warn(f"warning: {spec.name}: {newest['ref']} was run with other settings "
                     f"({', '.join(stale[spec.name])}); left out, rerun it")
    return records, stale


def search_diagnostics(
    ref: str, hulls_name: str = "synthetic", known: dict[str, dict] | None = None
) -> dict[str, dict]:
    """:func:`pipeline.report.search_choices.plane_choice_stats` of each recursion's
    ``targets`` artifact of an experiment, read from the DVC cache at that experiment's
    revision.

    ``known``: the statistics a previous report computed for the same ``ref`` (its
    ``benchmark.json``); a recursion whose artifact this cache lacks takes them from there (an
    experiment's outputs stay in the cache of the machine that ran it: ``dvc push`` sends the
    workspace's only), so a clone with the experiments renders the committed table."""
    import dvc.api
    import pyarrow.parquet as pq

    from pipeline.hulls import load_hulls
    from pipeline.report.search_choices import plane_choice_stats

    hulls = load_hulls(hulls_name)
    n_planes = {c: hulls[c].num_planes for c in hulls.category_names}
    out = {}
    for r in RECURSIONS[1:]:
        path = f"data/{r}/targets/part-00000.parquet"
        try:
            with dvc.api.open(path, rev=ref, mode="rb") as fh:
                table = pq.read_table(io.BytesIO(fh.read()))
        except Exception as exc:  # a missing artifact only drops this table
            if known and r in known:
                out[r] = known[r]
                continue
            _warn(f"warning: {ref}:{path}: not readable ({type(exc).__name__})")
            continue
        out[r] = plane_choice_stats(table.column("category").to_pylist(),
                                    table.column("chosen_plane").to_pylist(),
                                    table.column("chosen_candidate").to_pylist(), n_planes)
    return out


__all__ = ["ADDED_KEYS", "RECURSIONS", "RUNS", "Experiment", "collect_runs", "experiment_refs",
           "files_at", "head_params", "planned_params", "read_record", "read_run",
           "record_from_ref", "record_json", "record_path", "recursions_of", "ref_params",
           "search_diagnostics", "settings_mismatch", "yaml_at"]
