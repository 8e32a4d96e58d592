"""Plane visibility from predicted 3D keypoints, with depth reversal (paper: "Visibility").

One call handles one category: ``planes`` ``(P, V)`` are its local keypoint indices (-1 padded)
and local plane ``p`` is segmentation class ``class_offset + p + 1`` (background 0).

The predicted 3D keypoints ``(B, K, 3)`` must already be in the image's pixel frame: x, y their
orthographic projection in pixels (OpenCV centres, see ``pipeline.ops.raster``) and z a depth
(smaller = closer; any unit). For each of the two depth directions ``d = +1`` (as predicted)
and ``d = -1`` (reversed, ``z -> -z``) the hull is rendered with depths ``d * z``:

* a plane is *occluded* when ``hidden_fraction > threshold`` (default 0.5: more than half of
  its projected area is behind other planes); a plane that covers no pixel is occluded;
* the direction's *agreement* is the pixel accuracy of its front-most planar map, as class ids
  (background 0), against the segmentation labels, over the pixels marked certain (MC-certain
  pixels; all pixels when ``certain`` is None). Occlusion does not enter the score: the
  front-most map already shows who is in front. Labels of other categories' planes and 255
  never match.

The chosen direction is the one with the higher agreement; ties (including NaN agreement, which
occurs when a sample has no certain pixel) keep the predicted direction ``+1``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pipeline.ops.raster import render_planar_maps

__all__ = ["VisibilityResult", "check_category_planes", "class_map", "estimate_visibility"]


class VisibilityResult(NamedTuple):
    """Depth direction and plane visibility of a batch (B samples, P planes, K keypoints)."""

    direction: np.ndarray  # (B,) int8: +1 predicted depth, -1 reversed
    plane_visible: np.ndarray  # (B, P) bool: not occluded, in the chosen direction
    agreement: np.ndarray  # (B, 2) float64: [predicted, reversed] certain-pixel accuracy
    depths: np.ndarray  # (B, K) float64: direction * z


def check_category_planes(planes, class_offset: int, n_keypoints: int, name: str) -> np.ndarray:
    """Validates one category's planes and class offset; returns planes as int64 (P, V)."""
    planes = np.asarray(planes)
    if planes.ndim != 2 or not np.issubdtype(planes.dtype, np.integer) or planes.shape[0] < 1:
        raise ValueError(
            f"{name}: planes must be an integer array (P, V) with P >= 1, "
            f"got dtype {planes.dtype} and shape {planes.shape}")
    if (planes >= n_keypoints).any() or (planes < -1).any():
        raise ValueError(
            f"{name}: planes must hold local keypoint indices in [0, K={n_keypoints}) or -1")
    if not isinstance(class_offset, int | np.integer) or class_offset < 0:
        raise ValueError(f"{name}: class_offset must be a non-negative int, got {class_offset!r}")
    if class_offset + planes.shape[0] > 254:
        raise ValueError(
            f"{name}: class ids class_offset + P = {class_offset + planes.shape[0]} must be "
            f"<= 254 (uint8 labels, 255 is 'uncertain')")
    return planes.astype(np.int64)


def class_map(planar_map: np.ndarray, class_offset: int) -> np.ndarray:
    """(..., H, W) int planar map (-1 background) -> int32 class ids (background 0)."""
    return np.where(planar_map >= 0, planar_map + (class_offset + 1), 0).astype(np.int32)


def estimate_visibility(
    keypoints_3d: np.ndarray,
    planes: np.ndarray,
    class_offset: int,
    seg_labels: np.ndarray,
    certain: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    threshold: float = 0.5,
) -> VisibilityResult:
    """Chooses the depth direction that agrees best with the segmentation; plane visibility.

    Args:
        keypoints_3d: (B, K, 3) float predicted keypoints, x-y in pixels, z depth.
        planes: (P, V) int local keypoint indices per plane, -1 padded.
        class_offset: number of global planes before this category (plane p is class
            class_offset + p + 1).
        seg_labels: (B, H, W) uint8 segmentation labels (e.g. ``MCResult.labels``); H, W are
            the rendering size.
        certain: (B, H, W) bool pixels that count for the agreement (e.g. ``MCResult.certain``);
            None means all.
        valid: (B, K) bool keypoints that are defined; None means all.
        threshold: occluded when hidden_fraction > threshold, in [0, 1].

    Returns:
        VisibilityResult: direction (B,) int8, plane_visible (B, P) bool, agreement (B, 2)
        float64, depths (B, K) float64.
    """
    name = "estimate_visibility"
    keypoints_3d = np.asarray(keypoints_3d, dtype=np.float64)
    if keypoints_3d.ndim != 3 or keypoints_3d.shape[2] != 3:
        raise ValueError(f"{name}: keypoints_3d must have shape (B, K, 3), got "
                         f"{keypoints_3d.shape}")
    n_batch, n_kp, _ = keypoints_3d.shape
    planes = check_category_planes(planes, class_offset, n_kp, name)
    seg_labels = np.asarray(seg_labels)
    if seg_labels.ndim != 3 or seg_labels.shape[0] != n_batch or seg_labels.dtype != np.uint8:
        raise ValueError(f"{name}: seg_labels must be uint8 (B={n_batch}, H, W), got dtype "
                         f"{seg_labels.dtype} and shape {seg_labels.shape}")
    _, height, width = seg_labels.shape
    if certain is None:
        certain = np.ones(seg_labels.shape, dtype=bool)
    certain = np.asarray(certain)
    if certain.dtype != np.bool_ or certain.shape != seg_labels.shape:
        raise ValueError(f"{name}: certain must be bool {seg_labels.shape}, got dtype "
                         f"{certain.dtype} and shape {certain.shape}")
    if valid is not None:
        valid = np.asarray(valid)
        if valid.dtype != np.bool_ or valid.shape != (n_batch, n_kp):
            raise ValueError(f"{name}: valid must be bool (B, K) = {(n_batch, n_kp)}, got dtype "
                             f"{valid.dtype} and shape {valid.shape}")
    if not 0.0 <= float(threshold) <= 1.0:
        raise ValueError(f"{name}: threshold must be in [0, 1], got {threshold}")

    xy = keypoints_3d[..., :2]  # (B, K, 2)
    z = keypoints_3d[..., 2]  # (B, K)
    # Both directions in one render call: rows [0, B) predicted, [B, 2B) reversed.
    both_xy = np.concatenate([xy, xy])  # (2B, K, 2)
    both_z = np.concatenate([z, -z])  # (2B, K)
    both_valid = None if valid is None else np.concatenate([valid, valid])
    maps = render_planar_maps(both_xy, both_z, planes, height, width, valid=both_valid,
                              return_masks=False)
    visible = (maps.area > 0) & (maps.hidden_fraction <= threshold)  # (2B, P)
    classes = class_map(maps.planar_map, class_offset).reshape(2, n_batch, height, width)
    hits = ((classes == seg_labels[None]) & certain[None]).sum(axis=(2, 3))  # (2, B)
    n_certain = certain.sum(axis=(1, 2))  # (B,)
    with np.errstate(invalid="ignore", divide="ignore"):
        agreement = (hits / n_certain).T  # (B, 2), NaN where no certain pixel
    reversed_wins = agreement[:, 1] > agreement[:, 0]  # False on ties and NaN
    direction = np.where(reversed_wins, -1, 1).astype(np.int8)
    visible = visible.reshape(2, n_batch, -1)
    plane_visible = np.where(reversed_wins[:, None], visible[1], visible[0])
    return VisibilityResult(
        direction=direction,
        plane_visible=plane_visible,
        agreement=agreement,
        depths=z * direction[:, None],
    )
