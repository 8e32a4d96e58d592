"""Quality of a recursion's pseudo-labels where ground truth exists (synthetic data, or any
unlabeled set whose labels were held back): certain-pixel share and accuracy, target error
before and after the search. Per category, then the unweighted mean over categories.

:func:`filter_metrics` and :func:`search_metrics` are the stages' ``reports/<rK>/filter.json``
and ``search.json`` (written by :func:`write_metrics`), from the artifacts' rows.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline import UNCERTAIN
from pipeline.data.prepared import PreparedData
from pipeline.eval.metrics import SOURCE_PX, aggregate_per_category
from pipeline.hulls import HullSet
from pipeline.pseudo.io import FilteredRows, MCRows, TargetRows
from pipeline.runtime.atomic import write_text


def _rounded(value: float | None) -> float | None:
    return None if value is None or np.isnan(value) else round(float(value), 6)


def _agg(values: np.ndarray, categories: list[str]) -> dict:
    aggregated = aggregate_per_category(values, categories)
    return {
        "mean": _rounded(aggregated["mean"]),
        "per_category": {name: _rounded(v) for name, v in aggregated["per_category"].items()},
    }


def label_quality(pseudo: np.ndarray, gt: np.ndarray | None, categories: list[str]) -> dict:
    """``pseudo``/``gt`` ``(N, H, W)`` uint8 -> certain fraction and certain-pixel accuracy.

    With ``gt``, the same two per ground-truth region: ``object_*`` over the pixels whose true
    class is a plane, ``background_*`` over the rest. The pooled accuracy mixes the two at the
    recursion's certain shares (background labels are the many, and the right ones), so it can
    fall while both regions' accuracies rise, as the object's certain share grows.
    """
    certain = pseudo != UNCERTAIN
    n_px = pseudo[0].size  # pixels per sample
    n_cert = _count(certain)
    out = {"certain_fraction": _agg(n_cert / n_px, categories)}
    if gt is None:
        return out
    correct = (pseudo == gt) & certain
    on_object = gt != 0
    # per-sample counts; the background's are the totals less the object's
    n_right = _count(correct)
    n_obj = _count(on_object)
    n_obj_cert, n_obj_right = _count(certain & on_object), _count(correct & on_object)
    n_bg = n_px - n_obj
    n_bg_cert, n_bg_right = n_cert - n_obj_cert, n_right - n_obj_right
    for key, part, whole in (
        ("certain_accuracy", n_right, n_cert),
        ("object_certain_fraction", n_obj_cert, n_obj),
        ("object_certain_accuracy", n_obj_right, n_obj_cert),
        ("background_certain_fraction", n_bg_cert, n_bg),
        ("background_certain_accuracy", n_bg_right, n_bg_cert),
    ):
        share = np.where(whole > 0, part / np.maximum(whole, 1), np.nan)  # NaN: nothing to score
        out[key] = _agg(share, categories)
    return out


def _count(mask: np.ndarray) -> np.ndarray:
    """Per-sample number of set pixels of an ``(N, H, W)`` mask."""
    return mask.reshape(len(mask), -1).sum(1)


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
    pixel_scale: np.ndarray | None = None,
) -> dict:
    """Per-sample means over keypoints: displacement, moved share, errors vs gt. Keypoints are
    network pixels; distances come out times ``pixel_scale`` (per sample), i.e. in source-image
    pixels like every other report (None: network pixels)."""
    scale = np.ones(len(predictions)) if pixel_scale is None else np.asarray(pixel_scale, float)
    disp = scale * np.array(
        [np.linalg.norm(t - p, axis=1).mean() for p, t in zip(predictions, targets, strict=True)]
    )
    frac = np.array([m.mean() for m in moved])
    out = {"moved_fraction": _agg(frac, categories), "mean_displacement_px": _agg(disp, categories)}
    if gt is not None:
        before = scale * np.array(
            [np.linalg.norm(p - g, axis=1).mean() for p, g in zip(predictions, gt, strict=True)]
        )
        after = scale * np.array(
            [np.linalg.norm(t - g, axis=1).mean() for t, g in zip(targets, gt, strict=True)]
        )
        out["error_before_px"] = _agg(before, categories)
        out["error_after_px"] = _agg(after, categories)
    return out


def filter_metrics(filtered: FilteredRows, mc: MCRows, data: PreparedData, hulls: HullSet) -> dict:
    """``filter.json``: pseudo-label quality (:func:`label_quality`), MC certain share,
    reversed share and :func:`direction_accuracy`, from the ``filtered`` and ``mc`` rows of
    every sample of ``data`` (in its order)."""
    quality = label_quality(filtered.pseudo_labels, data.segmentation, data.categories)
    quality["mc_certain_fraction"] = round(float(mc.certain.mean()), 6)
    quality["reversed_fraction"] = round(float((filtered.direction < 0).mean()), 6)
    gt_3d = [data.keypoints_3d[i, hulls.keypoint_slice(c)] for i, c in enumerate(data.categories)]
    quality["direction_accuracy"] = direction_accuracy(filtered.direction, mc.keypoints_3d, gt_3d,
                                                       data.categories)
    quality["units"] = {
        "certain_fraction": "fraction of pixels (0-1)",
        "certain_accuracy": "fraction of certain pixels (0-1)",
        "object_certain_fraction": "fraction of the true object's pixels (0-1)",
        "object_certain_accuracy": "fraction of certain pixels on the true object (0-1)",
        "background_certain_fraction": "fraction of the true background's pixels (0-1)",
        "background_certain_accuracy": "fraction of certain pixels on the true background (0-1)",
        "mc_certain_fraction": "fraction of pixels (0-1)",
        "reversed_fraction": "fraction of samples (0-1)",
        "direction_accuracy": "fraction of samples (0-1)",
    }
    return quality


def search_metrics(targets: TargetRows, mc: MCRows, data: PreparedData, hulls: HullSet) -> dict:
    """``search.json``: :func:`target_quality` of the ``targets`` rows against the predictions
    (``mc`` rows) and the ground truth of every sample of ``data`` (in its order)."""
    gt = [data.keypoints_2d[i, hulls.keypoint_slice(c)] for i, c in enumerate(data.categories)]
    quality = target_quality(
        mc.keypoints_2d, targets.targets, targets.moved, gt, data.categories, data.pixel_scale
    )
    quality["units"] = {
        "mean_displacement_px": SOURCE_PX,
        "error_before_px": SOURCE_PX,
        "error_after_px": SOURCE_PX,
        "moved_fraction": "fraction of keypoints (0-1)",
    }
    return quality


def write_metrics(path: Path, metrics: dict) -> None:
    """Write ``metrics`` as indented JSON with sorted keys (atomically)."""
    write_text(path, json.dumps(metrics, indent=2, sort_keys=True) + "\n")
