"""A recursion's pseudo-label gallery: evenly spaced unlabeled training samples, two tiles each.

Left: the image with the predicted 2D keypoints (red dots, hull outlines; the ``mc``
artifact) and the searched 2D targets (blue crosses; ``targets``). Right: the segmentation
pseudo-label (``filtered``, uncertain pixels green) with the targets and hull outlines in blue.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.data.prepared import PreparedData
from pipeline.hulls import HullSet
from pipeline.pseudo.io import align, decode_maps, local_to_global, read_artifact, read_mc
from pipeline.report.figures import (
    class_palette,
    draw_crosses,
    draw_keypoints,
    grid,
    overlay_labels,
    put_label,
)

TARGET_COLOUR = (60, 120, 255)
COLUMNS = 8


def pseudo_label_gallery(
    hulls: HullSet, unlabeled: PreparedData, recursion_dir: Path, n: int, scale: int = 3
) -> np.ndarray:
    """RGB ``uint8`` grid of ``min(n, len(unlabeled))`` samples of ``unlabeled`` (the prepared
    unlabeled training samples), from the ``mc``, ``filtered`` and ``targets`` artifacts in
    ``recursion_dir`` (``data/rK``), images upscaled by ``scale``."""
    mc = read_mc(recursion_dir / "mc", unlabeled, hulls)
    # decoded here until pipeline.pseudo.io has typed filtered / targets readers
    filtered, _ = read_artifact(recursion_dir / "filtered", "filtered")
    targets_table, _ = read_artifact(recursion_dir / "targets", "targets")
    filtered_rows, targets_rows = (
        align(filtered, unlabeled, recursion_dir / "filtered"),
        align(targets_table, unlabeled, recursion_dir / "targets"),
    )
    picked = np.linspace(0, len(unlabeled) - 1, min(n, len(unlabeled))).round().astype(int)
    shown = unlabeled.subset(picked)
    pseudo_labels = decode_maps(
        [filtered.column("pseudo_label_png")[int(filtered_rows[i])].as_py() for i in picked],
        shown,
        "pseudo_label_png",
        recursion_dir / "filtered",
    )
    targets = local_to_global(
        [targets_table.column("targets_2d")[int(targets_rows[i])].as_py() for i in picked],
        shown,
        hulls,
        2,
    )
    palette = class_palette(hulls.num_classes)
    tiles = []
    for j, i in enumerate(picked):
        category = unlabeled.categories[i]
        keypoints = hulls.keypoint_slice(category)
        every = np.ones(keypoints.stop - keypoints.start, bool)
        planes = hulls[category].local_planes()
        image_tile = draw_keypoints(unlabeled.images[i], mc.keypoints_2d[i], every, scale, planes)
        image_tile = draw_crosses(image_tile, targets[j, keypoints], scale, TARGET_COLOUR)
        label_tile = draw_keypoints(
            overlay_labels(unlabeled.images[i], pseudo_labels[j], palette, 0.7),
            targets[j, keypoints],
            every,
            scale,
            planes,
            colour=TARGET_COLOUR,
        )
        tiles += [put_label(image_tile, category), label_tile]
    return grid(tiles, columns=COLUMNS)
