"""Scanned PASCAL3D+ samples converted into prepared records, a chunk of samples at a time.

Per sample (geometry of :mod:`pipeline.ops.crop`, pixel centres as in :mod:`pipeline`): the
image is read (:func:`~pipeline.data.pascal3d.images.read_image`), cropped around the entry's
bbox enlarged by ``bbox_enlarge`` and resized to ``image_size``; a bbox off the image or asking
for too long a crop stops with one line (:func:`~pipeline.ops.crop.checked_window`). Then

- ``pixel_scale = side / image_size`` source pixels per network pixel, so metrics computed on
  network coordinates times ``pixel_scale`` are in source pixels, as C3DPO reports them;
- 2D: ``x_net = (x_src - x0 + 0.5) / pixel_scale - 0.5`` (y alike): exact for the written image;
- 3D: x and y of ``kp_loc_3d`` are mapped like the 2D keypoints; ``z_net = z_src /
  pixel_scale`` (scaled into network pixel units, sign and origin as in the file; the metrics
  centre the depth). So ``(X_net - X'_net) * pixel_scale == X_src - X'_src`` for any two points;
- undefined keypoints get zeros (the prepared schema needs finite values; masks exclude them);
- visibility and segmentation as :mod:`~pipeline.data.pascal3d.segmentation` says.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.data.pascal3d.images import read_image
from pipeline.data.pascal3d.scan import Pascal3DSample, Pascal3DScan, scan_pascal3d
from pipeline.data.pascal3d.segmentation import keypoint_states, segmentation_from_keypoints
from pipeline.data.prepared import CategoryRecords
from pipeline.data.split import choose_labeled
from pipeline.errors import DataError, UserError
from pipeline.hulls import HullSet
from pipeline.ops.crop import checked_window, crop_image, inside_image

__all__ = ["CHUNK", "pascal3d_chunks", "pascal3d_records"]

CHUNK = 64  # samples converted (and held as images) at a time


def _check_arguments(image_size: int, bbox_enlarge: float) -> None:
    if not isinstance(image_size, int) or image_size < 1:
        raise UserError(f"data.image_size: expected a positive integer, got {image_size!r}")
    if not bbox_enlarge >= 1.0:
        raise UserError(f"data.pascal3d.bbox_enlarge: expected a value >= 1, got {bbox_enlarge}")


def pascal3d_chunks(
    hulls: HullSet,
    scan: Pascal3DScan,
    image_size: int,
    bbox_enlarge: float = 1.1,
    labeled_fraction: float | None = None,
    seed: int = 0,
    progress: bool = True,
    chunk: int = CHUNK,
) -> Iterator[CategoryRecords]:
    """Convert a scanned file's samples into prepared records, ``chunk`` samples at a time.

    Yields :class:`CategoryRecords` of at most ``chunk`` samples, class by class in the hull
    set's order: images ``(n, S, S, 3)``, keypoints_2d ``(n, k_z, 2)`` and keypoints_3d
    ``(n, k_z, 3)`` in network pixels, visibility / defined ``(n, k_z)``, segmentation
    ``(n, S, S)``, pixel_scale ``(n,)``. The labeled subset is drawn per class over its samples
    (:func:`choose_labeled`); ``labeled_fraction`` None: all labeled (test split). The progress
    bar is closed before an error propagates.
    """
    _check_arguments(image_size, bbox_enlarge)
    total = scan.num_samples
    with tqdm(total=total, desc=f"pascal3d {scan.split}", disable=not progress) as bar:
        for category, samples in scan.samples.items():
            n = len(samples)
            labeled = (
                choose_labeled(n, labeled_fraction, seed, category)
                if labeled_fraction is not None
                else np.ones(n, dtype=bool)
            )
            for start in range(0, n, chunk):
                part = samples[start : start + chunk]
                yield _class_records(
                    hulls,
                    category,
                    part,
                    labeled[start : start + chunk],
                    scan,
                    image_size,
                    bbox_enlarge,
                    bar,
                )


def pascal3d_records(
    hulls: HullSet,
    json_path: str | Path,
    image_root: str | Path,
    split: str,
    image_size: int,
    bbox_enlarge: float = 1.1,
    missing_images: str = "stop",
    labeled_fraction: float | None = None,
    seed: int = 0,
    progress: bool = True,
) -> list[CategoryRecords]:
    """One file converted whole: :func:`scan_pascal3d` then :func:`pascal3d_chunks`, one
    :class:`CategoryRecords` per class (for notebooks and tests; ``prepare`` streams)."""
    _check_arguments(image_size, bbox_enlarge)
    scan = scan_pascal3d(hulls, json_path, image_root, split, missing_images)
    chunks = pascal3d_chunks(
        hulls,
        scan,
        image_size,
        bbox_enlarge,
        labeled_fraction,
        seed,
        progress,
        chunk=max(1, scan.num_samples),
    )
    return list(chunks)


def _class_records(
    hulls: HullSet,
    category: str,
    samples: list[Pascal3DSample],
    labeled: np.ndarray,
    scan: Pascal3DScan,
    size: int,
    enlarge: float,
    bar: tqdm,
) -> CategoryRecords:
    cat = hulls[category]
    offset = hulls.class_offset(category)
    n, k = len(samples), cat.num_keypoints
    images = np.empty((n, size, size, 3), np.uint8)
    kp2 = np.zeros((n, k, 2), np.float32)
    kp3 = np.zeros((n, k, 3), np.float32)
    vis = np.zeros((n, k), bool)
    dfn = np.zeros((n, k), bool)
    seg = np.empty((n, size, size), np.uint8)
    scale = np.empty(n, np.float32)
    for row, s in enumerate(samples):
        where = f"{scan.path}: entry {s.index}"
        source = read_image(s.image, where, s.rel)
        height, width = source.shape[:2]
        window, problem = checked_window(s.bbox, enlarge, size, height, width)
        if problem:
            raise DataError(f"{where}: field p3d_info.bbox: {s.bbox.tolist()} {problem}")
        images[row] = crop_image(source, window)
        defined = s.kp_defined
        net2 = window.to_network(s.kp_loc)
        net3 = np.concatenate(
            [window.to_network(s.kp_loc_3d[:, :2]), s.kp_loc_3d[:, 2:] / window.scale], axis=1
        )
        states = keypoint_states(
            s.kp_loc, s.kp_vis, defined, s.bbox, enlarge, window, height, width
        )
        net2 = np.where(defined[:, None], net2, 0.0)
        seg[row] = segmentation_from_keypoints(
            cat,
            offset,
            net2,
            defined,
            states.seen,
            states.truncated,
            inside_image(window, height, width),
        )
        kp2[row] = net2
        kp3[row] = np.where(defined[:, None], net3, 0.0)
        vis[row], dfn[row], scale[row] = states.visible, defined, window.scale
        bar.update()
    return CategoryRecords(
        sample_ids=[f"{scan.split}/{category}/{s.index:06d}" for s in samples],
        category=category,
        split=scan.split,
        is_labeled=labeled,
        images=images,
        keypoints_2d=kp2,
        visibility=vis,
        defined=dfn,
        keypoints_3d=kp3,
        segmentation=seg,
        pixel_scale=scale,
    )
