"""What ``pph evaluate`` computes, from a notebook too: a model's metrics on the test split and
on the unlabeled training samples, and the predictions table (:mod:`pipeline.eval.splits`;
the baseline's: :mod:`pipeline.eval.baseline`). Nothing is written.
"""

from __future__ import annotations

import numpy as np

from pipeline.data.prepared import PreparedData, class_masks
from pipeline.eval.evaluation import keypoints_px
from pipeline.eval.splits import Evaluation, evaluate_splits
from pipeline.hulls import HullSet
from pipeline.nets import PPHNet
from pipeline.nets.inference import predict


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

    return evaluate_splits(train, test, hulls, predict_split)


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
