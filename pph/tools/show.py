"""``pph show``: a PNG grid of prepared samples with keypoints, hulls and segmentation."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from pipeline.data.prepared import load_prepared
from pipeline.errors import UserError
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

MAX_SCALE = 16  # a 64 px sample becomes a 1024 px tile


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
    images: Annotated[
        Path | None,
        typer.Option(help="also write each shown sample's image here as <category>-<n>.png"),
    ] = None,
) -> None:
    """Each sample twice: image with keypoints (hollow = invisible) and hull polygons, and the
    segmentation overlaid. ``--images DIR`` also writes the plain images (e.g. to try
    ``pph predict`` on them)."""
    if per_category < 1:
        raise UserError(f"--per-category: expected >= 1, got {per_category}")
    if not 1 <= scale <= MAX_SCALE:
        raise UserError(f"--scale: expected an integer in [1, {MAX_SCALE}], got {scale}")
    cfg = config_from(params, set_)
    hulls = build_hulls(cfg.data)
    ds = load_prepared(data, hulls)
    palette = class_palette(hulls.num_classes)
    rows = [
        np.flatnonzero(ds.category_index == index)[:per_category]
        for index in range(len(hulls.category_names))
    ]
    shown = max((len(r) for r in rows), default=0)  # one row per category, at most this wide
    tiles = []
    for category, row in zip(hulls.category_names, rows, strict=True):
        local = hulls.keypoint_slice(category)
        planes = hulls[category].local_planes()
        for n, i in enumerate(row):
            kp, defined = ds.keypoints_2d[i, local], ds.defined[i, local]
            visible = ds.visibility[i, local]
            with_hulls = draw_keypoints(ds.images[i], kp, defined, scale, planes, hollow=~visible)
            seg = overlay_labels(ds.images[i], ds.segmentation[i], palette, 0.6)
            tiles += [
                put_label(with_hulls, category),
                draw_keypoints(seg, kp, defined & visible, scale),
            ]
            if images is not None:
                save_png(images / f"{category}-{n}.png", ds.images[i])
        if len(row) and len(row) < shown:  # blank tiles keep the next category on its own row
            blank = np.full_like(tiles[-1], 255)
            tiles += [blank] * (2 * (shown - len(row)))
    n_samples = sum(len(r) for r in rows)
    save_png(out, grid(tiles, columns=2 * max(shown, 1)))
    typer.echo(f"wrote {out} ({n_samples} samples)" + (f", images in {images}" if images else ""))
