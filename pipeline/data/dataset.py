"""Making ``data/prepared/{train,test}.parquet`` from a source: the procedural generator or
C3DPO's PASCAL3D+ files (both JSON files are validated before any image is converted).

Written streaming (:func:`pipeline.data.prepared.write_prepared`) into a temporary folder that
replaces ``out`` whole (both files or neither).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from pipeline.data.extra_labels import ExtraLabels
from pipeline.data.prepared import write_prepared
from pipeline.errors import UserError
from pipeline.hulls import HullSet
from pipeline.runtime.atomic import atomic_dir
from pipeline.synth import SynthConfig

PREPARED_FILES = ("train.parquet", "test.parquet")


@dataclass(frozen=True)
class SyntheticSource:
    """The procedural dataset: ``n_*_per_category`` samples of every category of the hulls."""

    config: SynthConfig
    n_train_per_category: int
    n_test_per_category: int


@dataclass(frozen=True)
class Pascal3DSource:
    """C3DPO's ``pascal3d_train.json`` (train split) and ``pascal3d_val.json`` (test split)."""

    train_json: Path
    val_json: Path
    image_root: Path
    bbox_enlarge: float
    missing_images: str  # "stop" or "skip"


class PrepareSummary(NamedTuple):
    n_train: int
    n_labeled: int
    n_test: int
    n_extra: int = 0  # labeled by data.extra_labeled (and not by the fraction already)


def check_output_dir(out: Path) -> None:
    """``out`` is replaced whole: refuse a folder that holds anything but our own files."""
    if not out.is_dir():
        return
    ours = (*PREPARED_FILES, *(f".{f}." for f in PREPARED_FILES))  # files, write leftovers
    others = sorted(p.name for p in out.iterdir() if not p.name.startswith(ours))
    if others:
        raise UserError(
            f"{out}: holds files other than {' and '.join(PREPARED_FILES)} "
            f"({others[0]}); expected a new or prepared-only --out directory"
        )


def prepare_dataset(
    out: Path,
    hulls: HullSet,
    image_size: int,
    source: SyntheticSource | Pascal3DSource,
    labeled_fraction: float,
    seed: int,
    progress: bool = True,
    extra_labeled: frozenset[str] = frozenset(),
    extra_source: str = "data.extra_labeled",
) -> PrepareSummary:
    """Write the train split (``labeled_fraction`` of each category labeled, drawn with
    ``seed``, and the samples named in ``extra_labeled``, read from ``extra_source``) and the
    test split (all labeled) of ``source`` into ``out``."""
    if not 0.0 < labeled_fraction <= 1.0:
        raise UserError(
            f"data.labeled_fraction: expected a value in (0, 1], got {labeled_fraction}"
        )
    check_output_dir(out)
    if isinstance(source, SyntheticSource):
        from pipeline.data.synthetic import synthetic_records

        for key in ("n_train_per_category", "n_test_per_category"):
            if getattr(source, key) < 1:
                raise UserError(f"data.{key}: expected at least 1, got {getattr(source, key)}")
        name = "synthetic"
        train = synthetic_records(
            hulls,
            "train",
            source.n_train_per_category,
            seed,
            source.config,
            labeled_fraction,
            progress,
        )
        test = synthetic_records(
            hulls, "test", source.n_test_per_category, seed, source.config, None, progress
        )
    else:
        from pipeline.data.pascal3d import pascal3d_chunks, scan_pascal3d

        name = "pascal3d"
        train_scan = scan_pascal3d(
            hulls, source.train_json, source.image_root, "train", source.missing_images
        )
        test_scan = scan_pascal3d(
            hulls, source.val_json, source.image_root, "test", source.missing_images
        )
        train = pascal3d_chunks(
            hulls, train_scan, image_size, source.bbox_enlarge, labeled_fraction, seed, progress
        )
        test = pascal3d_chunks(
            hulls, test_scan, image_size, source.bbox_enlarge, None, seed, progress
        )
    extra = ExtraLabels(extra_labeled, extra_source)
    if extra_labeled:
        train = extra.apply(train)
    with atomic_dir(out) as tmp:
        n_train, n_labeled = write_prepared(tmp / "train.parquet", train, hulls, image_size, name)
        n_test, _ = write_prepared(tmp / "test.parquet", test, hulls, image_size, name)
    return PrepareSummary(n_train, n_labeled, n_test, extra.added)
