"""The trivial baseline evaluated like a model: per-category mean shapes of the labeled
training samples (:func:`pipeline.eval.evaluation.trivial_baseline`), no segmentation."""

from __future__ import annotations

from pipeline.data.prepared import PreparedData
from pipeline.eval.evaluation import trivial_baseline
from pipeline.eval.splits import Evaluation, evaluate_splits
from pipeline.hulls import HullSet


def evaluate_baseline(train: PreparedData, test: PreparedData, hulls: HullSet) -> Evaluation:
    """Evaluate the trivial baseline (:func:`trivial_baseline`: per-category mean shapes of
    ``train``'s labeled samples; no segmentation) like a model
    (:func:`pipeline.eval.run.evaluate_model`)."""

    def predict_split(name: str, data: PreparedData):
        return *trivial_baseline(train, data, hulls), None

    return evaluate_splits(train, test, hulls, predict_split)
