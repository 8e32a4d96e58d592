"""Segmentation pseudo-labels: MC dropout, visibility and plane-estimation agreement.

One call handles one category (local ``planes`` ``(P, V)``; local plane ``p`` is class
``class_offset + p + 1``; background 0). Pseudo-labels are uint8 ``(B, H, W)`` class ids with
``255 = uncertain`` (:data:`UNCERTAIN`). Starting from the MC labels ``M`` the steps are, in
order (each can be switched off for ablations; the counts of pixels each step newly turned
uncertain are returned):

1. ``use_mc``: pixels that are not MC-certain become uncertain.
2. ``use_visibility``: pixels labelled as an occluded plane of this category
   (``plane_visible`` False, from :func:`pipeline.pseudo.visibility.estimate_visibility`)
   become uncertain.
3. ``use_agreement`` (paper: "Plane Estimation Agreement"): the planar map is rendered from the
   predicted **2D** keypoints with the chosen-direction depths (all planes; the front-most map
   is the visibility); pixels where its class ids (background 0) differ from the label become
   uncertain.

Always, whatever the switches: labels of planes that do not belong to this category (class ids
outside ``{0} ∪ [class_offset + 1, class_offset + P]``) become uncertain, since the caller knows
each sample's category and such a label cannot be right (with ``use_agreement`` they would
disagree with the planar map anyway). They are counted under ``removed_agreement``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pipeline import UNCERTAIN
from pipeline.ops.raster import render_planar_maps
from pipeline.pseudo.mc import MCResult
from pipeline.pseudo.visibility import check_category_planes, class_map

__all__ = ["UNCERTAIN", "PseudoLabels", "make_pseudo_labels"]



class PseudoLabels(NamedTuple):
    """Segmentation pseudo-labels of a batch (B images, H x W pixels)."""

    labels: np.ndarray  # (B, H, W) uint8: class ids, 255 = uncertain
    planar_map: np.ndarray  # (B, H, W) int32: local plane of the 2D prediction, -1 background
    removed_mc: np.ndarray  # (B,) int64: pixels made uncertain by the MC test
    removed_visibility: np.ndarray  # (B,) int64: ... then by plane occlusion
    removed_agreement: np.ndarray  # (B,) int64: ... then by disagreement / foreign classes


def make_pseudo_labels(
    mc: MCResult,
    keypoints_2d: np.ndarray,
    depths_chosen: np.ndarray,
    plane_visible: np.ndarray,
    planes: np.ndarray,
    class_offset: int,
    height: int,
    width: int,
    use_mc: bool = True,
    use_visibility: bool = True,
    use_agreement: bool = True,
) -> PseudoLabels:
    """Segmentation pseudo-labels of one category's batch.

    Args:
        mc: MCResult with labels / certain (B, H, W).
        keypoints_2d: (B, K, 2) float predicted 2D keypoints, pixels.
        depths_chosen: (B, K) float depths in the chosen direction (``VisibilityResult.depths``).
        plane_visible: (B, P) bool (``VisibilityResult.plane_visible``).
        planes: (P, V) int local keypoint indices per plane, -1 padded.
        class_offset: number of global planes before this category.
        height, width: H, W of the maps (must match ``mc``).
        use_mc, use_visibility, use_agreement: ablation switches (module docstring).

    Returns:
        PseudoLabels: labels (B, H, W) uint8, planar_map (B, H, W) int32 and the per-sample
        counts removed_mc, removed_visibility, removed_agreement (B,) int64.
    """
    name = "make_pseudo_labels"
    keypoints_2d = np.asarray(keypoints_2d, dtype=np.float64)
    if keypoints_2d.ndim != 3 or keypoints_2d.shape[2] != 2:
        raise ValueError(f"{name}: keypoints_2d must have shape (B, K, 2), got "
                         f"{keypoints_2d.shape}")
    n_batch, n_kp, _ = keypoints_2d.shape
    planes = check_category_planes(planes, class_offset, n_kp, name)
    n_planes = planes.shape[0]
    shape = (n_batch, height, width)
    labels_in = np.asarray(mc.labels)
    certain = np.asarray(mc.certain)
    if labels_in.shape != shape or labels_in.dtype != np.uint8:
        raise ValueError(f"{name}: mc.labels must be uint8 {shape}, got dtype "
                         f"{labels_in.dtype} and shape {labels_in.shape}")
    if certain.shape != shape or certain.dtype != np.bool_:
        raise ValueError(f"{name}: mc.certain must be bool {shape}, got dtype "
                         f"{certain.dtype} and shape {certain.shape}")
    plane_visible = np.asarray(plane_visible)
    if plane_visible.shape != (n_batch, n_planes) or plane_visible.dtype != np.bool_:
        raise ValueError(f"{name}: plane_visible must be bool (B, P) = {(n_batch, n_planes)}, "
                         f"got dtype {plane_visible.dtype} and shape {plane_visible.shape}")

    labels = labels_in.copy()  # (B, H, W)
    uncertain = labels == UNCERTAIN

    def _apply(drop: np.ndarray) -> np.ndarray:
        new = drop & ~uncertain
        uncertain[...] |= new
        return new.sum(axis=(1, 2)).astype(np.int64)

    zeros = np.zeros(n_batch, dtype=np.int64)
    removed_mc = _apply(~certain) if use_mc else zeros.copy()

    local = labels.astype(np.int64) - (class_offset + 1)  # (B, H, W) local plane, if in range
    ours = (local >= 0) & (local < n_planes)
    if use_visibility:
        # Padded lookup: column n_planes is "not a plane of ours" (never occluded).
        occluded = np.concatenate([~plane_visible, np.zeros((n_batch, 1), bool)], axis=1)
        idx = np.where(ours, local, n_planes)
        removed_visibility = _apply(np.take_along_axis(
            occluded, idx.reshape(n_batch, -1), axis=1).reshape(shape))
    else:
        removed_visibility = zeros.copy()

    planar_map = render_planar_maps(keypoints_2d, depths_chosen, planes, height, width,
                                    return_masks=False).planar_map
    foreign = ~ours & (labels != 0)
    if use_agreement:
        disagree = class_map(planar_map, class_offset) != labels
        removed_agreement = _apply(disagree | foreign)
    else:
        removed_agreement = _apply(foreign)
    labels[uncertain] = UNCERTAIN
    return PseudoLabels(
        labels=labels,
        planar_map=planar_map,
        removed_mc=removed_mc,
        removed_visibility=removed_visibility,
        removed_agreement=removed_agreement,
    )
