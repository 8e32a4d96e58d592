"""Evaluation metrics, following C3DPO's PASCAL3D+ protocol (``dataset/eval_zoo.py``), in numpy.

Conventions: keypoints are row vectors ``(B, K, 2)`` / ``(B, K, 3)`` with a ``(B, K)`` bool mask
of the keypoints to score (for PASCAL3D+: the sample's class mask AND ``kp_defined``; for 2D
"vis" scores also AND visible). Values outside the mask are never read (they may be NaN). All
computation is in float64; per-sample results are ``(B,)`` arrays, NaN for an empty mask (or,
for stress, fewer than two keypoints). Every per-sample reduction goes through :func:`masked_mean`.

* :func:`mpjpe`: subtract each shape's masked mean depth (z only) from prediction and ground
  truth, mean over keypoints of the 3D L2 distance; with ``flip`` the per-sample minimum over the
  prediction and the prediction with z negated (orthographic depth ambiguity). No Procrustes, no
  scale.
* :func:`stress`: mean over keypoint pairs i < j of ``| |X_i - X_j| - |Y_i - Y_j| |``.
* :func:`l2_2d`: mean 2D L2 distance.
* :func:`aggregate_per_category`: per-category means, then the unweighted mean over categories.
* :func:`confusion_matrix`, :func:`iou_per_class`, :func:`miou_from_confusion`: segmentation.
"""

from __future__ import annotations

import numpy as np

from pipeline import UNCERTAIN

# Distances in every report: source-image pixels, i.e. network pixels times the sample's
# pixel_scale (as C3DPO reports them on PASCAL3D+; pixel_scale is 1 on the synthetic data).
SOURCE_PX = "source-image pixels"

_STRESS_CHUNK = 64  # samples per vectorised chunk: (chunk, K, K, 3) floats


def masked_mean(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Mean over the last axis of ``values`` where ``mask`` is True; NaN where the mask is empty.

    Args:
        values: ``(B, N)`` (any leading shape).
        mask: bool, same shape.

    Returns:
        ``(B,)`` float64.
    """
    mask = np.asarray(mask, dtype=bool)
    values = np.asarray(values, dtype=np.float64)
    total = np.where(mask, values, 0.0).sum(-1)
    count = mask.sum(-1)
    out = np.full(total.shape, np.nan)
    np.divide(total, count, out=out, where=count > 0)
    return out


def _check_points(pred, gt, mask, dim: int, name: str) -> tuple[np.ndarray, ...]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    mask = np.asarray(mask)
    if pred.ndim != 3 or pred.shape[-1] != dim or gt.shape != pred.shape:
        raise ValueError(
            f"{name}: expected pred and gt of shape (B, K, {dim}), got {pred.shape} and {gt.shape}"
        )
    if mask.shape != pred.shape[:2] or mask.dtype != bool:
        raise ValueError(
            f"{name}: expected a bool mask of shape {pred.shape[:2]}, got {mask.dtype} {mask.shape}"
        )
    # Zero what is outside the mask so that NaN / inf there cannot reach the arithmetic.
    pred = np.where(mask[..., None], pred, 0.0)
    gt = np.where(mask[..., None], gt, 0.0)
    return pred, gt, mask


def _centre_depth(points: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Subtract the masked mean of z from z: ``(B, K, 3) -> (B, K, 3)``."""
    mean_z = masked_mean(points[..., 2], mask)  # (B,)
    out = points.copy()
    out[..., 2] -= mean_z[:, None]
    return out


def mpjpe(pred, gt, mask, flip: bool = True) -> np.ndarray:
    """Mean per-joint position error after depth centring (C3DPO's ``EVAL_MPJPE_best``).

    Args:
        pred: ``(B, K, 3)`` predicted camera-frame keypoints.
        gt: ``(B, K, 3)`` ground truth, same units.
        mask: ``(B, K)`` bool, keypoints to score.
        flip: take the per-sample minimum with the depth-flipped prediction (``EVAL_MPJPE_orig``
            if False).

    Returns:
        ``(B,)`` errors (NaN for an empty mask).
    """
    pred, gt, mask = _check_points(pred, gt, mask, 3, "mpjpe")
    pred, gt = _centre_depth(pred, mask), _centre_depth(gt, mask)
    err = masked_mean(np.linalg.norm(pred - gt, axis=-1), mask)
    if flip:
        flipped = pred * np.array([1.0, 1.0, -1.0])  # depth-centred already: centring commutes
        err = np.minimum(err, masked_mean(np.linalg.norm(flipped - gt, axis=-1), mask))
    return err


def stress(pred, gt, mask) -> np.ndarray:
    """Mean over masked pairs i < j of ``| |pred_i - pred_j| - |gt_i - gt_j| |``.

    Invariant to translations and reflections of either shape.

    Args:
        pred, gt: ``(B, K, 3)``.
        mask: ``(B, K)`` bool.

    Returns:
        ``(B,)`` stress (NaN with fewer than two masked keypoints).
    """
    pred, gt, mask = _check_points(pred, gt, mask, 3, "stress")
    b, k, _ = pred.shape
    upper = np.triu(np.ones((k, k), dtype=bool), k=1)
    out = np.empty(b)
    for start in range(0, b, _STRESS_CHUNK):
        sl = slice(start, start + _STRESS_CHUNK)
        d_pred = np.linalg.norm(pred[sl, :, None] - pred[sl, None], axis=-1)  # (c, K, K)
        d_gt = np.linalg.norm(gt[sl, :, None] - gt[sl, None], axis=-1)
        pairs = mask[sl, :, None] & mask[sl, None, :] & upper  # (c, K, K)
        n = pairs.shape[0]
        out[sl] = masked_mean(np.abs(d_pred - d_gt).reshape(n, k * k), pairs.reshape(n, k * k))
    return out


def l2_2d(pred, gt, mask) -> np.ndarray:
    """Mean 2D L2 distance over masked keypoints.

    Args:
        pred, gt: ``(B, K, 2)`` 2D keypoints (any common units, e.g. pixels).
        mask: ``(B, K)`` bool (defined keypoints for "all", defined and visible for "vis").

    Returns:
        ``(B,)`` errors (NaN for an empty mask).
    """
    pred, gt, mask = _check_points(pred, gt, mask, 2, "l2_2d")
    return masked_mean(np.linalg.norm(pred - gt, axis=-1), mask)


def aggregate_per_category(values, categories) -> dict:
    """Per-category means, then their unweighted mean (C3DPO: per class first, then classes).

    NaN samples are ignored; a category whose samples are all NaN gets NaN and is left out of
    the mean over categories.

    Args:
        values: ``(B,)`` per-sample values.
        categories: ``(B,)`` category names.

    Returns:
        ``{"mean": float, "per_category": {name: float}}`` (categories in sorted order).
    """
    values = np.asarray(values, dtype=np.float64)
    categories = np.asarray(categories, dtype=str)
    if values.ndim != 1 or categories.shape != values.shape:
        raise ValueError(
            f"aggregate_per_category: expected values (B,) and categories (B,), got "
            f"{values.shape} and {categories.shape}"
        )
    names, index = np.unique(categories, return_inverse=True)
    ok = ~np.isnan(values)
    # One masked mean per category: rows = categories, columns = samples.
    member = (index[None, :] == np.arange(len(names))[:, None]) & ok[None, :]  # (C, B)
    per_category = masked_mean(np.broadcast_to(values, member.shape), member)  # (C,)
    present = ~np.isnan(per_category)
    mean = float(per_category[present].mean()) if present.any() else float("nan")
    return {
        "mean": mean,
        "per_category": {str(n): float(v) for n, v in zip(names, per_category, strict=True)},
    }


def confusion_matrix(
    pred_labels, gt_labels, num_classes: int, ignore_index: int = UNCERTAIN
) -> np.ndarray:
    """Pixel confusion matrix, rows = ground truth, columns = prediction.

    Args:
        pred_labels: integer labels, any shape (e.g. ``(B, H, W)``).
        gt_labels: same shape; pixels equal to ``ignore_index`` are skipped.
        num_classes: S.
        ignore_index: label of uncertain / unlabeled pixels.

    Returns:
        ``(S, S)`` int64 counts.
    """
    pred_labels = np.asarray(pred_labels)
    gt_labels = np.asarray(gt_labels)
    if pred_labels.shape != gt_labels.shape:
        raise ValueError(
            f"confusion_matrix: pred {pred_labels.shape} and gt {gt_labels.shape} differ in shape"
        )
    valid = gt_labels != ignore_index
    gt = gt_labels[valid].astype(np.int64)
    pred = pred_labels[valid].astype(np.int64)
    for name, labels in (("gt", gt), ("pred", pred)):
        if labels.size and (labels.min() < 0 or labels.max() >= num_classes):
            raise ValueError(
                f"confusion_matrix: {name} labels must be in [0, {num_classes}) "
                f"(or {ignore_index} for gt), got range [{labels.min()}, {labels.max()}]"
            )
    counts = np.bincount(gt * num_classes + pred, minlength=num_classes * num_classes)
    return counts.reshape(num_classes, num_classes)


def iou_per_class(conf: np.ndarray) -> np.ndarray:
    """``TP / (TP + FP + FN)`` per class from a confusion matrix; NaN for absent classes.

    Args:
        conf: ``(S, S)`` confusion matrix (rows gt, columns pred).

    Returns:
        ``(S,)`` float64.
    """
    conf = np.asarray(conf, dtype=np.float64)
    if conf.ndim != 2 or conf.shape[0] != conf.shape[1]:
        raise ValueError(f"iou_per_class: expected a square matrix, got shape {conf.shape}")
    tp = np.diag(conf)
    union = conf.sum(0) + conf.sum(1) - tp
    out = np.full(tp.shape, np.nan)
    np.divide(tp, union, out=out, where=union > 0)
    return out


def miou_from_confusion(conf: np.ndarray, classes=None) -> float:
    """Mean IoU over the classes present in ground truth or prediction.

    Args:
        conf: ``(S, S)`` confusion matrix.
        classes: optional class indices to restrict the mean to (e.g. one category's planes).

    Returns:
        mean IoU, NaN if no selected class is present.
    """
    iou = iou_per_class(conf)
    if classes is not None:
        iou = iou[np.asarray(classes, dtype=np.int64)]
    present = ~np.isnan(iou)
    return float(iou[present].mean()) if present.any() else float("nan")
