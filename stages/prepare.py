"""``pph prepare``: write ``data/prepared/train.parquet`` and ``test.parquet``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.errors import UserError
from pipeline.runtime.atomic import atomic_dir
from pph.data import build_hulls, synth_config
from pph.options import ParamsOpt, SetOpt, config_from, user_errors

PREPARED_FILES = ("train.parquet", "test.parquet")
# The params that name files prepare reads. dvc.yaml lists each (``${data.hulls}``, ...) as a
# dependency of prepare, so editing the data re-runs it (tests/test_dvc_deps.py checks this).
RAW_INPUT_PARAMS = (
    "data.hulls",
    "data.pascal3d.train_json",
    "data.pascal3d.val_json",
    "data.pascal3d.image_root",
)
# What params.yaml gives the PASCAL3D+ paths while the source is synthetic: DVC stops on a
# dependency that does not exist, and this file always does (docs/pascal3d.md).
NO_RAW_INPUT = "data/README.md"


@user_errors
def command(
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    out: Annotated[Path, typer.Option(help="output directory")] = ...,
) -> None:
    """Generate (synthetic) or convert (pascal3d) the dataset into the prepared schema."""
    from pipeline.data.prepared import write_prepared

    cfg = config_from(params, set_)
    d = cfg.data
    if not 0.0 < d.labeled_fraction <= 1.0:
        raise UserError(
            f"{params}: data.labeled_fraction: expected a value in (0, 1], got {d.labeled_fraction}"
        )
    if out.is_dir():  # it is replaced whole below: never delete anything but our own files
        ours = (*PREPARED_FILES, *(f".{f}." for f in PREPARED_FILES))  # files, write leftovers
        others = sorted(p.name for p in out.iterdir() if not p.name.startswith(ours))
        if others:
            raise UserError(
                f"{out}: holds files other than {' and '.join(PREPARED_FILES)} "
                f"({others[0]}); expected a new or prepared-only --out directory"
            )
    hulls = build_hulls(d)
    if d.source == "synthetic":
        from pipeline.data.synthetic import synthetic_records

        sc = synth_config(cfg)
        train = synthetic_records(
            hulls, "train", d.n_train_per_category, d.seed, sc, d.labeled_fraction
        )
        test = synthetic_records(hulls, "test", d.n_test_per_category, d.seed, sc)
    else:
        from pipeline.data.pascal3d import pascal3d_records

        p = d.pascal3d
        for key in ("train_json", "val_json", "image_root"):
            if getattr(p, key) == NO_RAW_INPUT:
                raise UserError(
                    f"{params}: data.pascal3d.{key} is {NO_RAW_INPUT}, params.yaml's stand-in "
                    "while the source is synthetic; set the PASCAL3D+ paths (profiles/"
                    "pascal3d.yaml has the default layout data/pascal3d/..., docs/pascal3d.md)"
                )
        train = pascal3d_records(
            hulls,
            p.train_json,
            p.image_root,
            "train",
            d.image_size,
            p.bbox_enlarge,
            p.missing_images,
            d.labeled_fraction,
            d.seed,
        )
        test = pascal3d_records(
            hulls,
            p.val_json,
            p.image_root,
            "test",
            d.image_size,
            p.bbox_enlarge,
            p.missing_images,
            None,
            d.seed,
        )
    with atomic_dir(out) as tmp:  # both files or neither: a killed run leaves no mix
        write_prepared(tmp / "train.parquet", train, hulls, d.image_size, d.source)
        write_prepared(tmp / "test.parquet", test, hulls, d.image_size, d.source)
    n_train = sum(len(r.sample_ids) for r in train)
    n_lab = sum(int(r.is_labeled.sum()) for r in train)
    n_test = sum(len(r.sample_ids) for r in test)
    typer.echo(f"prepared {n_train} train ({n_lab} labeled) and {n_test} test samples in {out}")
