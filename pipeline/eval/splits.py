"""What evaluating a predictor (a model or the trivial baseline) means, whatever it is: its
metrics on the test split and on the unlabeled training samples, the predictions table, and
their files.

:func:`evaluate_splits` returns an :class:`Evaluation`: ``metrics`` ``{"test": ...,
"unlabeled": ...}``, each :func:`pipeline.eval.evaluation.evaluate`'s dict (None for an empty
split), and ``predictions``, :mod:`pipeline.eval.predictions`' table (test rows first);
:func:`write_evaluation` writes the headline ``metrics.json``, its per-category detail and the
table. Torch-free: the baseline stage depends on no network code.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pyarrow as pa

from pipeline.data.prepared import PreparedData
from pipeline.errors import DataError
from pipeline.eval.evaluation import check_metrics, evaluate, headline, per_sample_errors
from pipeline.eval.predictions import SplitPredictions, predictions_table, write_predictions
from pipeline.hulls import HullSet
from pipeline.runtime.atomic import write_text

# (split name, its samples) -> (N, K, 2) and (N, K, 3) network pixels, (N, H, W) labels or None
SplitPredictor = Callable[[str, PreparedData], tuple[np.ndarray, np.ndarray, np.ndarray | None]]


class Evaluation(NamedTuple):
    """Metrics per split (None when the split is empty) and the predictions table."""

    metrics: dict[str, dict | None]
    predictions: pa.Table


def evaluate_splits(
    train: PreparedData, test: PreparedData, hulls: HullSet, predict_split: SplitPredictor
) -> Evaluation:
    """``predict_split``'s predictions of ``test`` and of ``train``'s unlabeled samples,
    scored."""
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


def write_evaluation(
    evaluation: Evaluation,
    metrics_out: str | Path,
    detail_out: str | Path,
    predictions_out: str | Path,
    name: str,
    baseline: bool = False,
) -> None:
    """Write ``evaluation``: the predictions table of ``name`` (``baseline``: the trivial
    baseline's), the full metric trees (``detail_out``) and their headline
    (``metrics_out``, :func:`pipeline.eval.evaluation.headline`), each file atomically."""
    write_predictions(predictions_out, evaluation.predictions, name, baseline)
    trees = {detail_out: evaluation.metrics, metrics_out: headline(evaluation.metrics)}
    for path, tree in trees.items():
        write_text(path, json.dumps(tree, indent=2, sort_keys=True) + "\n")
