"""Quality of a recursion's pseudo-labels where ground truth exists (synthetic data, or any
unlabeled set whose labels were held back): certain-pixel share and accuracy, target error
before and after the search. Per category, then the unweighted mean over categories."""

from __future__ import annotations

import numpy as np

from pipeline.eval.metrics import aggregate_per_category

UNCERTAIN = 255


def _agg(values: np.ndarray, categories: list[str]) -> dict:
    d = aggregate_per_category(values, categories)
    fix = lambda v: None if v is None or np.isnan(v) else round(float(v), 6)  # noqa: E731
    return {
        "mean": fix(d["mean"]),
        "per_category": {k: fix(v) for k, v in d["per_category"].items()},
    }


def label_quality(pseudo: np.ndarray, gt: np.ndarray | None, categories: list[str]) -> dict:
    """``pseudo``/``gt`` ``(N, H, W)`` uint8 -> certain fraction and certain-pixel accuracy."""
    certain = pseudo != UNCERTAIN
    out = {"certain_fraction": _agg(certain.reshape(len(pseudo), -1).mean(1), categories)}
    if gt is not None:
        correct = (pseudo == gt) & certain
        n_cert = certain.reshape(len(pseudo), -1).sum(1)
        acc = np.where(
            n_cert > 0, correct.reshape(len(pseudo), -1).sum(1) / np.maximum(n_cert, 1), np.nan
        )
        out["certain_accuracy"] = _agg(acc, categories)
    return out


def true_direction(keypoints_3d: list[np.ndarray], gt_3d: list[np.ndarray]) -> np.ndarray:
    """Per sample, the depth direction (``+1``/``-1``) under which the predicted keypoints'
    centred depths have a positive inner product with the ground truth's; ``0`` when the
    product is zero (degenerate: neither direction is right)."""
    out = np.zeros(len(keypoints_3d), np.int8)
    for i, (p, g) in enumerate(zip(keypoints_3d, gt_3d, strict=True)):
        dot = float(np.dot(p[:, 2] - p[:, 2].mean(), g[:, 2] - g[:, 2].mean()))
        out[i] = np.sign(dot)
    return out


def direction_accuracy(
    direction: np.ndarray,
    keypoints_3d: list[np.ndarray],
    gt_3d: list[np.ndarray],
    categories: list[str],
) -> dict:
    """Share of samples whose chosen depth direction (visibility reasoning, ``+1``/``-1``)
    orders the keypoints' depths like the ground truth (:func:`true_direction`); degenerate
    samples count as wrong."""
    ok = (np.asarray(direction) == true_direction(keypoints_3d, gt_3d)).astype(np.float64)
    return _agg(ok, categories)


def target_quality(
    predictions: list[np.ndarray],
    targets: list[np.ndarray],
    moved: list[np.ndarray],
    gt: list[np.ndarray] | None,
    categories: list[str],
) -> dict:
    """Per-sample means over keypoints (pixels): displacement, moved share, errors vs gt."""
    disp = np.array(
        [np.linalg.norm(t - p, axis=1).mean() for p, t in zip(predictions, targets, strict=True)]
    )
    frac = np.array([m.mean() for m in moved])
    out = {"moved_fraction": _agg(frac, categories), "mean_displacement_px": _agg(disp, categories)}
    if gt is not None:
        before = np.array(
            [np.linalg.norm(p - g, axis=1).mean() for p, g in zip(predictions, gt, strict=True)]
        )
        after = np.array(
            [np.linalg.norm(t - g, axis=1).mean() for t, g in zip(targets, gt, strict=True)]
        )
        out["error_before_px"] = _agg(before, categories)
        out["error_after_px"] = _agg(after, categories)
    return out
