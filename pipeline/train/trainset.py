"""Assemble :class:`pipeline.train.engine.TrainSet` from prepared data and pseudo-labels."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.data.prepared import PreparedData, class_masks
from pipeline.errors import DataError
from pipeline.hulls import HullSet
from pipeline.ops.coords import to_normalised
from pipeline.train.engine import TrainSet


def labeled_trainset(data: PreparedData, hulls: HullSet) -> TrainSet:
    """The labeled samples with their ground truth (2D targets on defined keypoints)."""
    labeled = data.subset(data.is_labeled)
    size = labeled.images.shape[1]
    return TrainSet(
        images=labeled.images,
        class_mask=class_masks(labeled, hulls),
        target_2d=to_normalised(labeled.keypoints_2d, size).astype(np.float32),
        target_mask=labeled.defined.copy(),
        is_labeled=np.ones(len(labeled), bool),
        segmentation=labeled.segmentation,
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
    unlabeled = data.subset(~data.is_labeled)
    size = unlabeled.images.shape[1]
    masks = class_masks(unlabeled, hulls)
    return TrainSet(
        images=unlabeled.images,
        class_mask=masks,
        target_2d=to_normalised(targets_px, size).astype(np.float32),
        target_mask=masks & np.isfinite(targets_px).all(-1),
        is_labeled=np.zeros(len(unlabeled), bool),
        segmentation=pseudo_labels.astype(np.uint8),
    )


def concat(first: TrainSet, second: TrainSet) -> TrainSet:
    """The samples of ``first`` followed by those of ``second``."""
    return TrainSet(*(np.concatenate(pair) for pair in zip(first, second, strict=True)))


def recursion_trainset(
    data: PreparedData,
    hulls: HullSet,
    pseudo: tuple[np.ndarray, np.ndarray] | None,
    source: str | Path,
) -> TrainSet:
    """A recursion's training set: the labeled samples, then with ``pseudo`` (``(targets_px,
    pseudo_labels)`` of :func:`unlabeled_trainset`) the unlabeled ones.

    Raises :class:`DataError` naming ``source`` (the prepared data's file) when no sample is
    labeled or a category of ``hulls`` has none: its keypoints and segmentation classes would
    never be taught.
    """
    trainset = labeled_trainset(data, hulls)
    if len(trainset) == 0:
        raise DataError(f"{source}: no labeled sample (data.labeled_fraction too small?)")
    per_category = np.bincount(
        data.category_index[data.is_labeled], minlength=len(hulls.category_names)
    )
    if not per_category.all():
        category = hulls.category_names[int(np.argmin(per_category))]
        raise DataError(
            f"{source}: field is_labeled: category {category} has no labeled sample; "
            "expected at least one per category of the hull set"
        )
    if pseudo is None:
        return trainset
    return concat(trainset, unlabeled_trainset(data, hulls, *pseudo))


__all__ = [
    "concat",
    "labeled_trainset",
    "recursion_trainset",
    "unlabeled_trainset",
]
