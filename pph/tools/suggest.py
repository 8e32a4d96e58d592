"""``pph suggest -r rK --count N --out DIR``: which unlabeled images to label next.

Ranks recursion ``rK``'s unlabeled training samples by what that recursion's ``mc``,
``filtered`` and ``targets`` artifacts say about them (:mod:`pipeline.suggest.score`: by
default the object pixels the visibility and agreement rules rejected, search targets far from
the prediction and the category's labels so far; the uncertain share of the object's pixels and
the pose's typicality on request), takes the ``N`` best apart in pose, and writes

* ``DIR/suggested.parquet`` and ``DIR/suggested.csv``: rank, sample id, category, image
  reference, score and each part;
* ``DIR/suggested.png``: the chosen images with the model's current prediction drawn on them.

``--strategy random`` writes the same files for ``N`` samples drawn at random (the benchmark's
reference arm). ``--rev REV`` ranks the recursion of a git revision or a DVC experiment (its
name, e.g. ``bench-f05``) instead of the workspace's: its params and artifacts are read through
``dvc.api.DVCFileSystem`` (from the DVC cache or a remote). The CSV is what
``data.extra_labeled`` reads: ``dvc exp run -S data.extra_labeled=DIR/suggested.csv`` trains
with those samples' labels (README, "Which images to label next").
"""

from __future__ import annotations

import io
import subprocess
import tempfile
from pathlib import Path, PurePosixPath
from typing import Annotated, NamedTuple

import numpy as np
import pandas as pd
import typer
import yaml

from pipeline.data.prepared import PreparedData, load_prepared
from pipeline.errors import UserError
from pipeline.hulls import HullSet
from pipeline.pseudo.io import MCRows
from pipeline.report.figures import encode_png
from pipeline.report.suggest_sheet import contact_sheet
from pipeline.runtime.atomic import atomic_dir
from pipeline.suggest.rank import (
    DEFAULT_WEIGHTS,
    random_choice,
    score_parts,
    suggest,
    take_rows,
)
from pipeline.suggest.score import PARTS, combine
from pph import options as opt
from pph.data import NO_RAW_INPUT, build_hulls
from pph.tools.revision import copy_at_revision

ARTIFACTS = ("mc", "filtered", "targets")
SHEET_COLUMNS = 8
OUTPUTS = ("suggested.parquet", "suggested.csv", "suggested.png")


def parse_weights(texts: list[str] | None) -> dict[str, float]:
    """``--weight part=w`` options over :data:`~pipeline.suggest.rank.DEFAULT_WEIGHTS`."""
    weights = dict(DEFAULT_WEIGHTS)
    for text in texts or []:
        name, sep, value = text.partition("=")
        if not sep or name not in PARTS:
            raise UserError(f"--weight {text}: expected PART=WEIGHT with PART one of "
                            f"{', '.join(PARTS)}")
        try:
            weights[name] = float(value)
        except ValueError:
            raise UserError(f"--weight {text}: expected a number after =") from None
        if not weights[name] >= 0:
            raise UserError(f"--weight {text}: expected a weight >= 0")
    if not any(weights.values()):
        raise UserError("--weight: every part has weight 0; expected at least one above 0")
    return weights


def recursion_dirs(data_dir: Path, recursion: str, known: list[str]) -> dict[str, Path]:
    """The recursion's artifact folders, each checked to exist (one line naming what to run)."""
    if recursion == "r0":
        raise UserError("-r r0: recursion 0 has no pseudo-label artifacts (it trains on the "
                        "labeled samples only); suggest from r1 or later")
    if recursion not in known:
        raise UserError(f"-r {recursion}: not a recursion of these params (known: "
                        f"{', '.join(known[1:]) or 'none'})")
    dirs = {kind: data_dir / recursion / kind for kind in ARTIFACTS}
    for kind, path in dirs.items():
        if not path.is_dir():
            stage = {"mc": "infer", "filtered": "filter", "targets": "search"}[kind]
            raise UserError(f"{path}: no {kind} artifact; run `dvc repro {stage}@{recursion}` "
                            "(or `make repro`) first")
    return dirs


def csv_text(table: pd.DataFrame) -> str:
    """The table as people read it (and ``data.extra_labeled`` does): six significant digits."""
    return table.to_csv(index=False, float_format="%.6g")


def write_outputs(out: Path, table: pd.DataFrame, sheet: np.ndarray) -> None:
    """The table (Parquet and CSV) and the contact sheet, all three or none (``out`` is
    replaced whole)."""
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    if out.is_dir():  # replaced whole: never a folder that holds anything else
        others = sorted(p.name for p in out.iterdir() if p.name not in OUTPUTS)
        if others:
            raise UserError(f"--out {out}: holds files other than {', '.join(OUTPUTS)} "
                            f"({others[0]}); expected a new folder or an earlier suggestion's")
    with atomic_dir(out) as tmp:
        buffer = io.BytesIO()
        table.to_parquet(buffer, index=False)
        (tmp / "suggested.parquet").write_bytes(buffer.getvalue())
        (tmp / "suggested.csv").write_text(csv_text(table))
        (tmp / "suggested.png").write_bytes(encode_png(sheet))


def fetch_revision(rev: str, data_dir: Path, recursion: str, dest: Path) -> str:
    """Copy ``params.yaml``, the prepared train split and ``recursion``'s three artifacts of
    ``rev`` (a git revision, or a DVC experiment's name) into ``dest``; the revision read."""
    from dvc.exceptions import DvcException
    from scmrepo.exceptions import SCMError

    from pph.tools.bench_runs import experiment_refs

    if data_dir.is_absolute():
        raise UserError(f"--data-dir {data_dir}: expected a path relative to the repository "
                        "with --rev")
    try:
        experiment = experiment_refs().get(rev)
    except (DvcException, SCMError):  # not a DVC repository: a git revision at most
        experiment = None
    resolved = experiment.ref if experiment else rev
    known = subprocess.run(["git", "rev-parse", "--verify", "--quiet", f"{resolved}^{{commit}}"],
                           capture_output=True, text=True)
    if known.returncode != 0:
        raise UserError(f"--rev {rev}: neither a git revision nor a DVC experiment of this "
                        "repository (`dvc exp list -A` lists the experiments)")
    base = PurePosixPath(data_dir.as_posix())
    paths = ["params.yaml", str(base / "prepared" / "train.parquet"),
             *(str(base / recursion / kind) for kind in ARTIFACTS)]
    copy_at_revision(Path("."), resolved, paths, dest, name=rev, lead=f"--rev {rev}",
                     expected=lambda path: f"the outputs of `dvc repro` up to {recursion}")
    params = yaml.safe_load((dest / "params.yaml").read_text())
    data = params.get("data") if isinstance(params, dict) else None
    if isinstance(data, dict) and "extra_labeled" not in data:  # made before the key existed
        data["extra_labeled"] = NO_RAW_INPUT
        (dest / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    return resolved


@opt.user_errors
def command(
    recursion: opt.RecursionOpt = "r3",
    params: opt.ParamsOpt = opt.PARAMS,
    set_: opt.SetOpt = None,
    count: Annotated[int, typer.Option(help="how many images to suggest")] = 50,
    out: Annotated[Path, typer.Option(help="output folder: new, or an earlier suggestion's")] = ...,
    strategy: Annotated[str, typer.Option(help="score (the default) or random")] = "score",
    weight: Annotated[list[str] | None, typer.Option(
        help="PART=WEIGHT, repeatable (parts: rejected, disagreement, scarcity at 1, "
             "uncertain and typical at 0 by default; 0 drops one)", show_default=False)] = None,
    diversity: Annotated[float, typer.Option(
        help="how strongly a pick near an earlier one in pose is held back (0: not)")] = 0.5,
    per_category: Annotated[bool, typer.Option(
        help="an equal share of the --count per category (as equal as the images allow)")
    ] = False,
    seed: Annotated[int, typer.Option(help="--strategy random: the draw's seed")] = 0,
    data_dir: Annotated[Path, typer.Option(help="the pipeline's data folder")] = Path("data"),
    rev: Annotated[str | None, typer.Option(
        help="a git revision or DVC experiment name to read instead of the workspace",
        show_default=False)] = None,
) -> None:
    """Rank a recursion's unlabeled images by how much labeling each is expected to help."""
    if strategy not in ("score", "random"):
        raise UserError(f"--strategy {strategy}: expected score or random")
    if diversity < 0:
        raise UserError(f"--diversity {diversity}: expected a value >= 0")
    if per_category and strategy != "score":
        raise UserError("--per-category: expected --strategy score (a random draw has no quota)")
    weights = parse_weights(weight)
    with tempfile.TemporaryDirectory(prefix="pph-suggest-") as tmp:
        source = Source(params, data_dir, data_dir)
        if rev is not None:
            fetch_revision(rev, data_dir, recursion, Path(tmp))
            source = Source(Path(tmp) / "params.yaml", Path(tmp) / data_dir,
                            Path(f"{rev}:{data_dir.as_posix()}"))
        ranked = rank_recursion(source, set_, recursion, count, strategy, weights, diversity,
                                seed, per_category)
        write_outputs(out, ranked.table, sheet(ranked))
    shares = ", ".join(f"{c} {n}" for c, n in
                       ranked.table["category"].value_counts(sort=False).items())
    typer.echo(f"wrote {out}/suggested.csv, .parquet and .png: {len(ranked.table)} of "
               f"{ranked.n_unlabeled} unlabeled samples ({shares})")


class Source(NamedTuple):
    """Where a ranking reads from: the params file, the data folder, and how the table names
    that folder (``REV:data`` for a revision)."""

    params: Path
    data_dir: Path
    shown_dir: Path


class Ranked(NamedTuple):
    """A ranking: its table, and what its picture is drawn from."""

    table: pd.DataFrame
    picked: PreparedData
    mc: MCRows
    hulls: HullSet
    title: str
    n_unlabeled: int


def rank_recursion(source: Source, set_: list[str] | None, recursion: str, count: int,
                   strategy: str, weights: dict[str, float], diversity: float, seed: int,
                   per_category: bool = False) -> Ranked:
    """``count`` of the recursion's unlabeled samples, by score (``suggest``) or at random
    (with every part computed for them too), as a table and the rows of their picture."""
    cfg = opt.config_from(source.params, set_)
    dirs = recursion_dirs(source.data_dir, recursion, cfg.recursion_names())
    hulls = build_hulls(cfg.data)
    train = load_prepared(source.data_dir / "prepared" / "train.parquet", hulls)
    unlabeled = train.subset(~train.is_labeled)
    if strategy == "score":
        chosen = suggest(train, hulls, dirs["mc"], dirs["filtered"], dirs["targets"], count,
                         weights, diversity, per_category)
        index, score, parts, mc_rows = chosen.index, chosen.score, chosen.parts, chosen.mc
    else:
        ids = random_choice(train, count, seed)
        where = {s: i for i, s in enumerate(unlabeled.sample_ids)}
        index = np.array([where[s] for s in ids], dtype=np.int64)
        all_parts, _, _, all_mc = score_parts(unlabeled, train, hulls, dirs["mc"],
                                           dirs["filtered"], dirs["targets"])
        score = combine(all_parts, weights)[index]
        parts = {name: values[index] for name, values in all_parts.items()}
        mc_rows = take_rows(all_mc, index)
    picked = unlabeled.subset(index)
    shown = source.shown_dir / "prepared" / "train.parquet"
    table = pd.DataFrame({
        "rank": np.arange(1, len(index) + 1),
        "sample_id": picked.sample_ids,
        "category": picked.categories,
        "image": [f"{shown}#{s}" for s in picked.sample_ids],
        "score": score,
        **parts,
    })
    title = (f"{recursion}: the {len(index)} unlabeled images "
             + ("most worth labeling (pph suggest)" if strategy == "score"
                else f"drawn at random (seed {seed})"))
    return Ranked(table, picked, mc_rows, hulls, title, len(unlabeled))


def sheet(ranked: Ranked, first: int | None = None, title: str | None = None,
          columns: int = SHEET_COLUMNS) -> np.ndarray:
    """The contact sheet of the ranking's first ``first`` images (all by default)."""
    n = len(ranked.table) if first is None else min(first, len(ranked.table))
    keep = np.arange(n)
    captions = [f"#{r} {c} {s:.2f}" for r, c, s in zip(
        ranked.table["rank"][:n], ranked.table["category"][:n], ranked.table["score"][:n],
        strict=True)]
    mc = take_rows(ranked.mc, keep)
    return contact_sheet(ranked.picked.images[keep], mc, ranked.hulls, captions,
                         title or ranked.title, columns)
