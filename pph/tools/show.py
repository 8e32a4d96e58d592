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
    images: Annotated[
        Path | None,
        typer.Option(help="also write each shown sample's image here as <category>-<n>.png"),
    ] = None,
) -> None:
    """Each sample twice: image with keypoints (hollow = invisible) and hull polygons, and the
    segmentation overlaid. ``--images DIR`` also writes the plain images (e.g. to try
    ``pph predict`` on them)."""
    cfg = config_from(params, set_)
    hulls = build_hulls(cfg.data)
    ds = load_prepared(data, hulls)
    palette = class_palette(hulls.num_classes)
    tiles = []
    for index, category in enumerate(hulls.category_names):
        local = hulls.keypoint_slice(category)
        planes = hulls[category].local_planes()
        for n, i in enumerate(np.flatnonzero(ds.category_index == index)[:per_category]):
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
    save_png(out, grid(tiles, columns=2 * per_category))
    typer.echo(
        f"wrote {out} ({len(tiles) // 2} samples)" + (f", images in {images}" if images else "")
    )
