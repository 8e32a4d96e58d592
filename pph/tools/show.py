"""``pph show``: a PNG grid of prepared samples with keypoints, hulls and segmentation."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from pipeline.data.prepared import load_prepared
from pipeline.report.figures import (
    class_palette,
    draw_keypoints,
    grid,
    overlay_labels,
    put_label,
    save_png,
)
from pph.data import build_hulls
from pph.options import ParamsOpt, SetOpt, config_from, user_errors


@user_errors
def command(
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    data: Annotated[Path, typer.Option(help="prepared Parquet file")] = Path(
        "data/prepared/train.parquet"
    ),
    out: Annotated[Path, typer.Option(help="output PNG")] = Path("reports/samples.png"),
    per_category: Annotated[int, typer.Option(help="samples per category")] = 4,
    scale: Annotated[int, typer.Option(help="upscaling factor")] = 4,
) -> None:
    """Each sample twice: image with keypoints (hollow = invisible) and hull polygons, and the
    segmentation overlaid."""
    cfg = config_from(params, set_)
    hulls = build_hulls(cfg.data)
    ds = load_prepared(data, hulls)
    palette = class_palette(hulls.num_classes)
    tiles = []
    for ci, cat in enumerate(hulls.category_names):
        sl = hulls.keypoint_slice(cat)
        planes = hulls[cat].local_planes()
        for i in np.flatnonzero(ds.category_index == ci)[:per_category]:
            kp, dfn, vis = ds.keypoints_2d[i, sl], ds.defined[i, sl], ds.visibility[i, sl]
            a = draw_keypoints(ds.images[i], kp, dfn, scale, planes, hollow=~vis)
            seg = overlay_labels(ds.images[i], ds.segmentation[i], palette, 0.6)
            b = draw_keypoints(seg, kp, dfn & vis, scale)
            tiles += [put_label(a, cat), b]
    save_png(out, grid(tiles, columns=2 * per_category))
    typer.echo(f"wrote {out} ({len(tiles) // 2} samples)")
