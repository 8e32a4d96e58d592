"""Assemble :class:`pipeline.train.engine.TrainSet` from prepared data and pseudo-labels."""

from __future__ import annotations

import numpy as np

from pipeline.data.prepared import PreparedData
from pipeline.hulls import HullSet
from pipeline.ops.coords import to_normalised
from pipeline.train.engine import TrainSet


def class_masks(data: PreparedData, hulls: HullSet) -> np.ndarray:
    """``(N, K)`` bool category membership of every sample."""
    return hulls.keypoint_category()[None, :] == data.category_index[:, None]


def labeled_trainset(data: PreparedData, hulls: HullSet) -> TrainSet:
    """The labeled samples with their ground truth (2D targets on defined keypoints)."""
    lab = data.subset(data.is_labeled)
    size = lab.images.shape[1]
    return TrainSet(
        images=lab.images,
        class_mask=class_masks(lab, hulls),
        target_2d=to_normalised(lab.keypoints_2d, size).astype(np.float32),
        target_mask=lab.defined.copy(),
        is_labeled=np.ones(len(lab), bool),
        segmentation=lab.segmentation,
    )


def unlabeled_trainset(
    data: PreparedData,
    hulls: HullSet,
    targets_px: np.ndarray,
    pseudo_labels: np.ndarray,
) -> TrainSet:
    """The unlabeled samples (``~data.is_labeled``, in order) with pseudo-targets and labels.

    ``targets_px`` ``(N_U, K, 2)`` global pseudo-targets in pixels (every keypoint of the
    sample's category has one, eq. 8); ``pseudo_labels`` ``(N_U, H, W)`` uint8, 255 uncertain.
    """
    unl = data.subset(~data.is_labeled)
    size = unl.images.shape[1]
    cm = class_masks(unl, hulls)
    return TrainSet(
        images=unl.images,
        class_mask=cm,
        target_2d=to_normalised(targets_px, size).astype(np.float32),
        target_mask=cm & np.isfinite(targets_px).all(-1),
        is_labeled=np.zeros(len(unl), bool),
        segmentation=pseudo_labels.astype(np.uint8),
    )


def concat(a: TrainSet, b: TrainSet) -> TrainSet:
    return TrainSet(*(np.concatenate([x, y]) for x, y in zip(a, b, strict=True)))


__all__ = ["class_masks", "concat", "labeled_trainset", "unlabeled_trainset"]
