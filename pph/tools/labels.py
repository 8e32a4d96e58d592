"""``pph labels diff A B``: what changed inside a recursion's pseudo-labels and 2D targets
between two versions (``dvc diff`` only lists the files).

A version is ``rK`` (recursion ``rK`` of the workspace: ``<repo>/<data-dir>/rK/{filtered,
targets}``), ``REV:rK`` (that recursion at git revision ``REV``, read through
``dvc.api.DVCFileSystem``, i.e. from the DVC cache or remote of that revision) or ``REV``
(recursion ``--recursion`` at ``REV``). Recursion names look like ``r1``; a branch named like
a recursion is written ``r1:r1``. The counts are defined in :mod:`pipeline.pseudo.diff`.
"""

from __future__ import annotations

import json
import re
import tempfile
from pathlib import Path, PurePosixPath
from typing import Annotated, Any, NamedTuple

import pyarrow as pa
import typer

from pipeline.errors import DataError, UserError
from pipeline.pseudo.diff import LabelsVersion, as_dict, diff_labels, format_table
from pipeline.pseudo.store import OLDEST_READABLE, read_artifact
from pph.options import user_errors

app = typer.Typer(no_args_is_help=True)

KINDS = ("filtered", "targets")
_RECURSION = re.compile(r"r\d+")


@app.callback()
def labels() -> None:
    """Pseudo-label tools: compare two versions of a recursion's labels and targets."""


class Spec(NamedTuple):
    rev: str | None  # None: the workspace
    recursion: str

    def __str__(self) -> str:
        return self.recursion if self.rev is None else f"{self.rev}:{self.recursion}"


def parse_spec(text: str, recursion: str, which: str) -> Spec:
    """``rK`` -> workspace, ``REV:rK`` -> (REV, rK), ``REV`` -> (REV, ``recursion``)."""
    if _RECURSION.fullmatch(text):
        return Spec(None, text)
    rev, sep, rec = text.rpartition(":")
    if sep and _RECURSION.fullmatch(rec) and rev:
        return Spec(rev, rec)
    if sep or not text:
        raise UserError(f"{which}: {text!r}: expected rK, REV or REV:rK (recursions look like r1)")
    return Spec(text, recursion)


def _read_workspace(root: Path, spec: Spec) -> dict[str, pa.Table]:
    return {kind: read_artifact(root / spec.recursion / kind, kind, OLDEST_READABLE)[0]
            for kind in KINDS}


STAGE_OF = {"filtered": "filter", "targets": "search"}


def _read_revision(repo: Path, data_dir: PurePosixPath, spec: Spec) -> dict[str, pa.Table]:
    """Both artifacts at ``spec.rev``: copied out of DVC into a temporary folder, then read."""
    import dvc.api
    from dvc.exceptions import DvcException
    from dvc_data.index import DataIndexError
    from scmrepo.exceptions import SCMError

    tables = {}
    try:
        fs = dvc.api.DVCFileSystem(str(repo), rev=spec.rev)
        for kind in KINDS:
            remote = str(data_dir / spec.recursion / kind)
            where = f"{spec.rev}:{remote}"
            missing = DataError(
                f"{where}: tracked at that revision, but its data is neither in the local DVC "
                "cache nor on a remote: `dvc fetch -A` fetches every commit's artifacts that a "
                f"remote holds, or `git checkout {spec.rev} && dvc repro` makes them again")
            try:
                found = fs.isdir(remote)  # lists the directory: needs its .dir from the cache
            except DataIndexError:
                raise missing from None
            if not found:
                raise DataError(f"{where}: not found at that revision (expected the artifact "
                                f"directory of stage {STAGE_OF[kind]}@{spec.recursion})")
            with tempfile.TemporaryDirectory(prefix="pph-labels-") as tmp:
                local = Path(tmp) / kind
                try:
                    fs.get(remote, str(local), recursive=True)
                except (FileNotFoundError, DvcException, DataIndexError):
                    raise missing from None
                try:
                    tables[kind] = read_artifact(local, kind, OLDEST_READABLE)[0]
                except DataError as exc:
                    raise DataError(str(exc).replace(str(local), where)) from None
    except (DvcException, SCMError) as exc:
        first = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise UserError(f"{spec.rev}: {first}") from None
    return tables


def load_version(spec: Spec, repo: Path, data_dir: Path) -> LabelsVersion:
    if spec.rev is None:
        tables = _read_workspace(repo / data_dir, spec)
    else:
        if data_dir.is_absolute():
            raise UserError(f"--data-dir: {data_dir}: expected a path relative to the repository "
                            "when reading a git revision")
        tables = _read_revision(repo, PurePosixPath(data_dir.as_posix()), spec)
    return LabelsVersion(tables["filtered"], tables["targets"], str(spec))


@app.command("diff")
@user_errors
def diff(
    a: Annotated[str, typer.Argument(metavar="A", help="old version: rK, REV:rK or REV")],
    b: Annotated[str, typer.Argument(metavar="B", help="new version: rK, REV:rK or REV")],
    recursion: Annotated[str, typer.Option("--recursion", "-r",
                                           help="recursion of a plain REV")] = "r1",
    tol: Annotated[float, typer.Option(help="a target moved: by more than this, pixels")] = 1e-3,
    json_: Annotated[bool, typer.Option("--json", help="JSON on stdout (for scripts)")] = False,
    repo: Annotated[Path, typer.Option(help="repository root")] = Path("."),
    data_dir: Annotated[Path, typer.Option(help="data folder, relative to --repo")] = Path("data"),
) -> None:
    """Samples added / removed, targets moved, label pixels and directions changed, A -> B."""
    if not _RECURSION.fullmatch(recursion):
        raise UserError(f"--recursion: {recursion!r}: expected a recursion name like r1")
    specs = [parse_spec(text, recursion, which) for text, which in ((a, "A"), (b, "B"))]
    for spec, which in zip(specs, "AB", strict=True):
        if spec.recursion == "r0":
            raise UserError(f"{which}: {spec}: recursion 0 has no pseudo-labels (it trains on the "
                            "labeled samples only); compare r1 or later, e.g. r1 r2")
    va, vb = (load_version(s, repo, data_dir) for s in specs)
    result = diff_labels(va, vb, tol_px=tol)
    if json_:
        desc: list[dict[str, Any]] = [{"rev": s.rev, "recursion": s.recursion} for s in specs]
        typer.echo(json.dumps(as_dict(result, *desc), indent=2))
    else:
        typer.echo(format_table(result, str(specs[0]), str(specs[1])), nl=False)
