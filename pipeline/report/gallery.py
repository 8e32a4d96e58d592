"""Galleries of the pseudo-labelling, step by step, for a fixed set of unlabeled samples.

:func:`gallery_indices` picks evenly spaced unlabeled training samples; the unlabeled set is
the same in every recursion, so every gallery shows the same samples and a person can flip
between recursions. Per recursion (:func:`recursion_gallery`) one row per sample, one column
per step of paper sec. 4.1-4.2, a header row naming them and a legend of the marks below:

1. the image (category in the corner);
2. MC certainty: the MC labels ``M`` where the Welch test is certain, green where not;
3. after visibility: ``L_E`` before plane agreement (what the search scores against);
4. after agreement: ``L_E``, the segmentation pseudo-label that trains ``T_S``;
5. the planar map of the predicted keypoints (depth in the chosen direction);
6. the search: predicted keypoints (red) and searched targets (blue), an arrow where one moved;
7. the ground truth of the prepared data (segmentation, keypoints) for comparison.

:func:`samples_strip` shows a few of the same samples across recursions (pseudo-label and
search per recursion). Uncertain pixels are green everywhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from pipeline import UNCERTAIN
from pipeline.data.prepared import PreparedData
from pipeline.hulls import HullSet
from pipeline.ops.raster import planar_map_to_labels, render_planar_maps
from pipeline.pseudo.io import (
    FilteredRows,
    MCRows,
    TargetRows,
    read_filtered,
    read_mc,
    read_targets,
)
from pipeline.report.figures import (
    FONT,
    TEXT_COLOUR,
    TEXT_SCALE,
    Mark,
    class_palette,
    draw_keypoints,
    grid,
    legend_strip,
    overlay_labels,
    put_label,
)

STEPS = (
    "image",
    "MC certain",
    "after visibility",
    "after agreement",
    "predicted planes",
    "search",
    "ground truth",
)
PREDICTION_COLOUR = (255, 60, 60)
TARGET_COLOUR = (60, 120, 255)
TRUTH_COLOUR = (60, 220, 60)
ARROW_COLOUR = (255, 255, 0)
STRIP_SAMPLES = 4
TILE = 192  # display side of a tile: images are upscaled by TILE // size (at least 1)
LEGEND = (
    Mark("swatch", (40, 255, 40), "uncertain pixel (MC-dropout Welch test)"),
    Mark("swatch", (200, 120, 60), "plane label (a colour per hull plane)"),
    Mark("outline", (255, 255, 255), "hull plane of the keypoints"),
    Mark("dot", PREDICTION_COLOUR, "predicted keypoint"),
    Mark("dot", TARGET_COLOUR, "search target"),
    Mark("arrow", ARROW_COLOUR, "moved by the search"),
    Mark("dot", TRUTH_COLOUR, "true keypoint"),
    Mark("ring", TRUTH_COLOUR, "true keypoint, hidden"),
)


class StepArtifacts(NamedTuple):
    """A recursion's three pseudo-label artifacts, rows of the shown samples."""

    mc: MCRows
    filtered: FilteredRows
    targets: TargetRows


def gallery_indices(n_unlabeled: int, n: int) -> np.ndarray:
    """``min(n, n_unlabeled)`` evenly spaced indices into the unlabeled samples."""
    return np.linspace(0, n_unlabeled - 1, min(n, n_unlabeled)).round().astype(int)


def read_step_artifacts(recursion_dir: Path, shown: PreparedData, hulls: HullSet) -> StepArtifacts:
    """``mc``, ``filtered`` and ``targets`` of ``recursion_dir`` (``data/rK``) for ``shown``."""
    return StepArtifacts(
        read_mc(recursion_dir / "mc", shown, hulls),
        read_filtered(recursion_dir / "filtered", shown),
        read_targets(recursion_dir / "targets", shown, hulls),
    )


def tile_scale(size: int) -> int:
    """Upscaling of a ``size`` px image to about :data:`TILE` px (1 for large images)."""
    return max(1, TILE // size)


def header_strip(text: str, width: int, height: int = 24) -> np.ndarray:
    """A dark strip ``width`` wide with ``text`` in white: a header above tiles."""
    tile = np.full((height, width, 3), 40, np.uint8)
    cv2.putText(tile, text, (5, height - 7), FONT, TEXT_SCALE, TEXT_COLOUR, 1, cv2.LINE_AA)
    return tile


def _rows(tiles: list[list[np.ndarray]], headers: Sequence[str]) -> np.ndarray:
    """A header strip above a grid of equally sized tiles, ``len(headers)`` per row, and the
    :data:`LEGEND` of their marks below."""
    width = tiles[0][0].shape[1]
    heads = grid([header_strip(h, width) for h in headers], columns=len(headers))
    body = grid([t for row in tiles for t in row], columns=len(headers))
    return np.concatenate([heads[:-2], body, legend_strip(body.shape[1], LEGEND)], axis=0)


def _predicted_planes(
    hulls: HullSet, category: str, keypoints: np.ndarray, depth: np.ndarray, size: int
) -> np.ndarray:
    """Global-class labels ``(H, W)`` of the planar map of one sample's local keypoints."""
    planes = hulls[category].local_planes()
    maps = render_planar_maps(keypoints[None], depth[None], planes, size, size, return_masks=False)
    local = planar_map_to_labels(maps.planar_map[0])
    offset = hulls.class_offset(category)
    return np.where(local > 0, local + offset, 0).astype(np.uint8)


def _search_tile(
    image: np.ndarray,
    before: np.ndarray,
    after: np.ndarray,
    moved: np.ndarray,
    planes: np.ndarray,
    scale: int,
) -> np.ndarray:
    every = np.ones(len(before), bool)
    big = draw_keypoints(image, after, every, scale, planes, colour=TARGET_COLOUR)
    for i in range(len(before)):
        p0 = np.round((before[i] + 0.5) * scale - 0.5).astype(int)
        p1 = np.round((after[i] + 0.5) * scale - 0.5).astype(int)
        cv2.circle(
            big, (int(p0[0]), int(p0[1])), max(2, scale // 2), PREDICTION_COLOUR, -1, cv2.LINE_AA
        )
        if moved[i]:
            cv2.arrowedLine(
                big,
                (int(p0[0]), int(p0[1])),
                (int(p1[0]), int(p1[1])),
                ARROW_COLOUR,
                1,
                cv2.LINE_AA,
                tipLength=0.3,
            )
    return big


def step_tiles(
    hulls: HullSet,
    shown: PreparedData,
    steps: StepArtifacts,
    j: int,
    scale: int,
    columns: Sequence[str] = STEPS,
) -> list[np.ndarray]:
    """The tiles of sample ``j`` of ``shown``, upscaled by ``scale``, for ``columns`` (names of
    :data:`STEPS`); only those are drawn."""
    category = shown.categories[j]
    image = shown.images[j]
    palette = class_palette(hulls.num_classes)
    planes = hulls[category].local_planes()
    local = hulls.keypoint_slice(category)
    mc, filtered, targets = steps
    every = np.ones(local.stop - local.start, bool)

    def upscaled(labels: np.ndarray | None = None) -> np.ndarray:
        shown_image = image if labels is None else overlay_labels(image, labels, palette, 0.7)
        big = cv2.resize(shown_image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        return np.ascontiguousarray(big)

    def predicted_planes() -> np.ndarray:
        depth = mc.keypoints_3d[j][:, 2] * float(filtered.direction[j])
        labels = _predicted_planes(hulls, category, mc.keypoints_2d[j], depth, image.shape[0])
        return draw_keypoints(
            overlay_labels(image, labels, palette, 0.7),
            mc.keypoints_2d[j],
            every,
            scale,
            planes,
            PREDICTION_COLOUR,
        )

    def truth() -> np.ndarray:
        return draw_keypoints(
            overlay_labels(image, shown.segmentation[j], palette, 0.7),
            shown.keypoints_2d[j, local],
            shown.defined[j, local],
            scale,
            planes,
            TRUTH_COLOUR,
            hollow=~shown.visibility[j, local],
        )

    draw = {
        "image": lambda: put_label(upscaled(), category),
        "MC certain": lambda: upscaled(
            np.where(mc.certain[j], mc.labels[j], UNCERTAIN).astype(np.uint8)
        ),
        "after visibility": lambda: upscaled(filtered.search_labels[j]),
        "after agreement": lambda: upscaled(filtered.pseudo_labels[j]),
        "predicted planes": predicted_planes,
        "search": lambda: _search_tile(
            image, mc.keypoints_2d[j], targets.targets[j], targets.moved[j], planes, scale
        ),
        "ground truth": truth,
    }
    return [draw[name]() for name in columns]


def recursion_gallery(hulls: HullSet, shown: PreparedData, steps: StepArtifacts) -> np.ndarray:
    """RGB ``uint8`` picture: :data:`STEPS` for every sample of ``shown`` (the
    :func:`gallery_indices` subset of the unlabeled samples) from its ``steps``."""
    scale = tile_scale(shown.images.shape[1])
    rows = [step_tiles(hulls, shown, steps, j, scale) for j in range(len(shown))]
    return _rows(rows, STEPS)


def samples_strip(
    hulls: HullSet, shown: PreparedData, steps: dict[str, StepArtifacts]
) -> np.ndarray:
    """The first :data:`STRIP_SAMPLES` samples of ``shown`` across recursions (``steps`` by
    recursion name): the ground truth, then per recursion its pseudo-label (after agreement)
    and its search."""
    headers = ["ground truth"] + [
        f"{name} {step}" for name in steps for step in ("after agreement", "search")
    ]
    rows, scale = [], tile_scale(shown.images.shape[1])
    for j in range(min(STRIP_SAMPLES, len(shown))):
        first = next(iter(steps.values()))
        (truth,) = step_tiles(hulls, shown, first, j, scale, ("ground truth",))
        row = [put_label(truth, shown.categories[j])]
        for recursion in steps.values():
            row += step_tiles(hulls, shown, recursion, j, scale, ("after agreement", "search"))
        rows.append(row)
    return _rows(rows, headers)
