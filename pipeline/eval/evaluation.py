"""The five reported metrics on a set of predictions (C3DPO's protocol, paper's Tables 1/3).

The 3D estimate scored is :func:`keypoints_px`'s: the 2D estimate with the lifted depth.

Keypoints scored: every *defined* keypoint of the sample's category (visible or not) for
MPJPE, Stress and ``l2_all``; defined and visible ones for ``l2_vis``. Units: source-image
pixels (network pixels times the sample's ``pixel_scale``). ``miou``: per category, the mean
IoU over that category's classes (its planes and the background) on its own samples' pixels.
Every metric is averaged per category, then unweighted over categories.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from pipeline.data.prepared import PreparedData
from pipeline.errors import DataError
from pipeline.eval import metrics
from pipeline.eval.metrics import SOURCE_PX
from pipeline.hulls import HullSet
from pipeline.ops.coords import points3d_to_pixels, to_pixels

METRICS = ("mpjpe", "stress", "l2_all", "l2_vis", "miou")
UNITS = {  # every report names its units (SOURCE_PX: pipeline.eval.metrics)
    "mpjpe": SOURCE_PX,
    "stress": SOURCE_PX,
    "l2_all": SOURCE_PX,
    "l2_vis": SOURCE_PX,
    "miou": "fraction (0-1)",
}


def keypoints_px(
    keypoints_2d: np.ndarray, keypoints_3d: np.ndarray, size: int
) -> tuple[np.ndarray, np.ndarray]:
    """The network's normalised ``(N, K, 2)`` 2D and ``(N, K, 3)`` lifted keypoints -> the
    estimates scored, in network pixels: the 2D estimate, and C3DPO's 3D estimate, the 2D
    estimate with the lifted depth (float64)."""
    keypoints_2d_px = to_pixels(keypoints_2d, size)
    keypoints_3d_px = points3d_to_pixels(
        np.concatenate([keypoints_2d, keypoints_3d[..., 2:]], axis=-1), size
    )
    return keypoints_2d_px, keypoints_3d_px


def _clean(d: dict) -> dict:
    """NaN -> None so the JSON is valid and a missing value is visible."""

    def fix(v: float) -> float | None:
        return None if v is None or np.isnan(v) else round(float(v), 6)

    return {
        "mean": fix(d["mean"]),
        "per_category": {k: fix(v) for k, v in d["per_category"].items()},
    }


def segmentation_miou(pred: np.ndarray, data: PreparedData, hulls: HullSet) -> dict:
    per_cat = {}
    for ci, cat in enumerate(hulls.category_names):
        rows = data.category_index == ci
        if not rows.any():
            continue
        conf = metrics.confusion_matrix(pred[rows], data.segmentation[rows], hulls.num_classes)
        sl = hulls.plane_slice(cat)
        classes = [0, *range(sl.start + 1, sl.stop + 1)]
        per_cat[cat] = metrics.miou_from_confusion(conf, classes)
    vals = [v for v in per_cat.values() if not np.isnan(v)]
    return {"mean": float(np.mean(vals)) if vals else float("nan"), "per_category": per_cat}


def evaluate(
    keypoints_2d_px: np.ndarray,
    keypoints_3d_px: np.ndarray,
    segmentation: np.ndarray | None,
    data: PreparedData,
    hulls: HullSet,
) -> dict:
    """Metrics of predictions ``(N, K, 2)`` / ``(N, K, 3)`` (network pixels) against ``data``.

    Returns ``{metric: {"mean": x, "per_category": {...}}, "n_samples": N}``; ``miou`` is None
    when there is no segmentation (the 100 %-label model).
    """
    scale = data.pixel_scale.astype(np.float64)[:, None, None]
    pred2, gt2 = keypoints_2d_px * scale, data.keypoints_2d * scale
    pred3, gt3 = keypoints_3d_px * scale, data.keypoints_3d * scale
    dfn = data.defined
    per_sample = {
        "mpjpe": metrics.mpjpe(pred3, gt3, dfn, flip=True),
        "stress": metrics.stress(pred3, gt3, dfn),
        "l2_all": metrics.l2_2d(pred2, gt2, dfn),
        "l2_vis": metrics.l2_2d(pred2, gt2, dfn & data.visibility),
    }
    out: dict = {
        k: _clean(metrics.aggregate_per_category(v, data.categories)) for k, v in per_sample.items()
    }
    if segmentation is not None:
        out["miou"] = _clean(segmentation_miou(segmentation, data, hulls))
    else:
        out["miou"] = {
            "mean": None,
            "per_category": {c: None for c in sorted(set(data.categories))},
        }
    out["n_samples"] = len(data)
    out["units"] = dict(UNITS)
    return out


def check_metrics(result: dict, n_expected: int, where: str) -> None:
    """Every metric of :func:`evaluate`'s ``result`` present with mean and per-category
    entries, and ``n_expected`` samples; :class:`DataError` starting with ``where`` if not."""
    if result["n_samples"] != n_expected:
        raise DataError(f"{where}: evaluated {result['n_samples']} samples, expected {n_expected}")
    for name in METRICS:
        if name not in result or "mean" not in result[name] or "per_category" not in result[name]:
            raise DataError(f"{where}: metric {name} missing")


def headline(metrics: Mapping[str, dict | None]) -> dict[str, dict[str, float | None]]:
    """The figures a reader compares first: per evaluated split of :func:`evaluate`'s trees,
    each metric's mean over categories (what ``metrics.json``, the DVC metric, holds; the
    per-category detail, sample counts and units stay in the full trees)."""
    return {
        split: {name: result[name]["mean"] for name in METRICS}
        for split, result in metrics.items()
        if result
    }


def summary_line(name: str, result: dict) -> str:
    """One line of ``result``'s test-split means, as ``pph evaluate`` prints it."""
    miou = result["miou"]["mean"]
    return (
        f"{name} test: MPJPE {result['mpjpe']['mean']:.2f}  Stress {result['stress']['mean']:.2f}  "
        f"L2 all {result['l2_all']['mean']:.2f}  vis {result['l2_vis']['mean']:.2f}  "
        f"mIoU {miou if miou is not None else float('nan'):.3f}"
    )


def per_sample_errors(
    keypoints_2d_px: np.ndarray, keypoints_3d_px: np.ndarray, data: PreparedData
) -> dict[str, np.ndarray]:
    """``(N,)`` MPJPE, Stress and 2D L2 (all) per sample, source-image pixels."""
    scale = data.pixel_scale.astype(np.float64)[:, None, None]
    return {
        "mpjpe": metrics.mpjpe(keypoints_3d_px * scale, data.keypoints_3d * scale, data.defined),
        "stress": metrics.stress(keypoints_3d_px * scale, data.keypoints_3d * scale, data.defined),
        "l2_all": metrics.l2_2d(keypoints_2d_px * scale, data.keypoints_2d * scale, data.defined),
    }


def trivial_baseline(
    train: PreparedData, data: PreparedData, hulls: HullSet
) -> tuple[np.ndarray, np.ndarray]:
    """Each category's mean camera-frame 3D shape and mean 2D keypoints over the labeled
    training samples, predicted for every sample of ``data``: ``(N, K, 2)``, ``(N, K, 3)``."""
    lab = train.subset(train.is_labeled)
    mean2 = np.zeros((len(hulls.categories), hulls.num_keypoints, 2))
    mean3 = np.zeros((len(hulls.categories), hulls.num_keypoints, 3))
    for ci in range(len(hulls.categories)):
        rows = lab.category_index == ci
        if rows.any():
            mean2[ci] = lab.keypoints_2d[rows].mean(0)
            mean3[ci] = lab.keypoints_3d[rows].mean(0)
    return mean2[data.category_index], mean3[data.category_index]
