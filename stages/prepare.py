"""``pph prepare``: write ``data/prepared/train.parquet`` and ``test.parquet``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.errors import UserError
from pph import options as opt
from pph.data import NO_RAW_INPUT, build_hulls, synth_config

# The params that name files prepare reads. dvc.yaml lists each (``${data.hulls}``, ...) as a
# dependency of prepare, so editing the data re-runs it (tests/test_dvc_deps.py checks this).
RAW_INPUT_PARAMS = (
    "data.hulls",
    "data.pascal3d.train_json",
    "data.pascal3d.val_json",
    "data.pascal3d.image_root",
    "data.extra_labeled",
)


@opt.user_errors
def command(
    params: opt.ParamsOpt = opt.PARAMS,
    set_: opt.SetOpt = None,
    out: Annotated[Path, typer.Option(help="output directory")] = ...,
) -> None:
    """Generate (synthetic) or convert (pascal3d) the dataset into the prepared schema."""
    from pipeline.data.dataset import Pascal3DSource, SyntheticSource, prepare_dataset
    from pipeline.data.extra_labels import read_extra_labeled

    cfg = opt.config_from(params, set_)
    data = cfg.data
    if data.source == "synthetic":
        source = SyntheticSource(
            synth_config(cfg), data.n_train_per_category, data.n_test_per_category
        )
    else:
        p3d = data.pascal3d
        unset = [f"data.pascal3d.{key}" for key in ("train_json", "val_json", "image_root")
                 if getattr(p3d, key) == NO_RAW_INPUT]
        if unset:
            raise UserError(
                f"{params}: {', '.join(unset)} {'is' if len(unset) == 1 else 'are'} "
                f"{NO_RAW_INPUT}, params.yaml's stand-in while the source is synthetic; set the "
                "PASCAL3D+ paths (profiles/pascal3d.yaml has the default layout "
                "data/pascal3d/..., docs/pascal3d.md)"
            )
        source = Pascal3DSource(
            Path(p3d.train_json),
            Path(p3d.val_json),
            Path(p3d.image_root),
            p3d.bbox_enlarge,
            p3d.missing_images,
        )
    extra = (frozenset() if data.extra_labeled == NO_RAW_INPUT
             else read_extra_labeled(data.extra_labeled))
    summary = prepare_dataset(
        out, build_hulls(data), data.image_size, source, data.labeled_fraction, data.seed,
        extra_labeled=extra, extra_source=data.extra_labeled,
    )
    added = (f", {summary.n_extra} of them added by {data.extra_labeled}" if extra else "")
    typer.echo(
        f"prepared {summary.n_train} train ({summary.n_labeled} labeled{added}) and "
        f"{summary.n_test} test samples in {out}"
    )
