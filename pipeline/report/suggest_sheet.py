"""Contact sheets of chosen images with the model's current prediction drawn on them.

Each tile: the image, the MC labels where the Welch test is certain and green where it is not
(on the object), the predicted keypoints (red) with the outlines of the hull's planes, and a
caption (rank, category, score). :func:`contact_sheet` draws one set under a title bar;
:func:`side_by_side` puts two sets next to each other (suggested against random picks).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pipeline import UNCERTAIN
from pipeline.hulls import HullSet
from pipeline.pseudo.io import MCRows
from pipeline.report.figures import (
    Mark,
    class_palette,
    draw_keypoints,
    grid,
    legend_strip,
    overlay_labels,
    put_label,
)
from pipeline.report.gallery import LEGEND, PREDICTION_COLOUR, header_strip, tile_scale

SHEET_LEGEND = (LEGEND[0], LEGEND[1], LEGEND[2],
                Mark("dot", PREDICTION_COLOUR, "predicted keypoint (the model infer@rK ran)"))


def _tile(image: np.ndarray, mc: MCRows, row: int, hulls: HullSet, caption: str) -> np.ndarray:
    labels = mc.labels[row]
    shown = np.where((labels != 0) & ~mc.certain[row], UNCERTAIN, labels).astype(np.uint8)
    painted = overlay_labels(image, shown, class_palette(hulls.num_classes), alpha=0.45)
    category = mc.categories[row]
    points = mc.keypoints_2d[row]
    tile = draw_keypoints(painted, points, np.ones(len(points), bool), tile_scale(len(image)),
                          planes=hulls[category].local_planes(), colour=PREDICTION_COLOUR)
    return put_label(tile, caption)


def contact_sheet(
    images: np.ndarray, mc: MCRows, hulls: HullSet, captions: Sequence[str], title: str,
    columns: int = 8,
) -> np.ndarray:
    """RGB sheet of ``images`` ``(N, H, W, 3)`` (rows of ``mc`` in the same order), one tile
    each with its caption, ``columns`` per row, under ``title`` and above the legend."""
    if len(images) == 0:
        raise ValueError("contact_sheet: no images")
    tiles = [_tile(images[i], mc, i, hulls, captions[i]) for i in range(len(images))]
    body = grid(tiles, columns=min(columns, len(tiles)))
    head = header_strip(title, body.shape[1])
    return np.concatenate([head, body, legend_strip(body.shape[1], SHEET_LEGEND)], axis=0)


def side_by_side(left: np.ndarray, right: np.ndarray, gap: int = 12) -> np.ndarray:
    """Two sheets next to each other, the shorter one padded below in white."""
    height = max(left.shape[0], right.shape[0])

    def padded(sheet: np.ndarray) -> np.ndarray:
        out = np.full((height, sheet.shape[1], 3), 255, np.uint8)
        out[: sheet.shape[0]] = sheet
        return out

    spacer = np.full((height, gap, 3), 255, np.uint8)
    return np.concatenate([padded(left), spacer, padded(right)], axis=1)
