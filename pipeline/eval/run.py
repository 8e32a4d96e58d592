"""What ``pph evaluate`` computes, from a notebook too: a model's (or the trivial baseline's)
metrics on the test split and on the unlabeled training samples, and the predictions table.

:func:`evaluate_model` and :func:`evaluate_baseline` return an :class:`Evaluation`: ``metrics``
``{"test": ..., "unlabeled": ...}``, each :func:`pipeline.eval.evaluation.evaluate`'s dict
(None for an empty split), and ``predictions``, :mod:`pipeline.eval.predictions`' table (test
rows first). Nothing is written.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import pyarrow as pa

from pipeline.data.prepared import PreparedData
from pipeline.errors import DataError
from pipeline.eval.evaluation import (
    check_metrics,
    evaluate,
    keypoints_px,
    per_sample_errors,
    trivial_baseline,
)
from pipeline.eval.predictions import SplitPredictions, predictions_table
from pipeline.hulls import HullSet
from pipeline.nets import PPHNet
from pipeline.train.engine import predict
from pipeline.train.trainset import class_masks

# (split name, its samples) -> (N, K, 2) and (N, K, 3) network pixels, (N, H, W) labels or None
SplitPredictor = Callable[[str, PreparedData], tuple[np.ndarray, np.ndarray, np.ndarray | None]]


class Evaluation(NamedTuple):
    """Metrics per split (None when the split is empty) and the predictions table."""

    metrics: dict[str, dict | None]
    predictions: pa.Table


def evaluate_model(
    net: PPHNet,
    train: PreparedData,
    test: PreparedData,
    hulls: HullSet,
    batch_size: int,
    device: str,
    progress: bool = True,
) -> Evaluation:
    """Evaluate ``net`` (moved to ``device``) on ``test`` and on ``train``'s unlabeled samples;
    its 3D estimate is the 2D estimate with the lifted depth (:func:`keypoints_px`)."""
    net.to(device)

    def predict_split(name: str, data: PreparedData):
        return predict_px(net, data, hulls, batch_size, device, progress, f"evaluate {name}")

    return _evaluate_splits(train, test, hulls, predict_split)


def predict_px(
    net: PPHNet,
    data: PreparedData,
    hulls: HullSet,
    batch_size: int,
    device: str,
    progress: bool = True,
    desc: str = "predict",
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``net``'s eval-mode keypoints on ``data`` in network pixels, ``(N, K, 2)`` and
    ``(N, K, 3)`` (:func:`keypoints_px`), and its ``(N, H, W)`` labels (None without a
    segmentation branch); ``net`` is on ``device`` already."""
    pred = predict(net, data.images, class_masks(data, hulls), batch_size, device, progress, desc)
    points_2d, points_3d = keypoints_px(pred.keypoints_2d, pred.keypoints_3d, net.args.image_size)
    return points_2d, points_3d, pred.segmentation


def evaluate_baseline(train: PreparedData, test: PreparedData, hulls: HullSet) -> Evaluation:
    """Evaluate the trivial baseline (:func:`trivial_baseline`: per-category mean shapes of
    ``train``'s labeled samples; no segmentation) like :func:`evaluate_model`."""

    def predict_split(name: str, data: PreparedData):
        return *trivial_baseline(train, data, hulls), None

    return _evaluate_splits(train, test, hulls, predict_split)


def _evaluate_splits(
    train: PreparedData, test: PreparedData, hulls: HullSet, predict_split: SplitPredictor
) -> Evaluation:
    unlabeled = train.subset(~train.is_labeled)
    metrics: dict[str, dict | None] = {}
    splits = []
    for name, data in {"test": test, "unlabeled": unlabeled}.items():
        if len(data) == 0:
            metrics[name] = None
            continue
        keypoints_2d, keypoints_3d, segmentation = predict_split(name, data)
        metrics[name] = evaluate(keypoints_2d, keypoints_3d, segmentation, data, hulls)
        check_metrics(metrics[name], len(data), f"evaluate {name}")
        errors = per_sample_errors(keypoints_2d, keypoints_3d, data)
        splits.append(SplitPredictions(name, data, keypoints_2d, keypoints_3d, errors))
    table = predictions_table(splits, hulls)
    expected = len(test) + len(unlabeled)
    if table.num_rows != expected:
        raise DataError(
            f"evaluate: predictions table has {table.num_rows} rows, expected {expected}"
        )
    return Evaluation(metrics, table)
