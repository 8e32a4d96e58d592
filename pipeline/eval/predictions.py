"""The per-sample predictions table that ``pph evaluate`` writes (schema ``predictions`` v1).

One row per evaluated sample, split by split in :func:`predictions_table`'s order, each split in
its sample order: ``sample_id``, ``category``, ``split``; ``keypoints_2d`` / ``keypoints_3d``
the category's local keypoints flattened (network pixels; 3D as
:func:`pipeline.eval.evaluation.keypoints_px`); ``mpjpe``, ``stress``, ``l2_all`` per sample
(source-image pixels, :func:`pipeline.eval.evaluation.per_sample_errors`). File metadata:
``recursion`` and ``baseline``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pyarrow as pa

from pipeline.data.parquet import read_table, write_table
from pipeline.data.prepared import PreparedData
from pipeline.hulls import HullSet

SCHEMA_NAME = "predictions"
SCHEMA_VERSION = 1
PER_SAMPLE_ERRORS = ("mpjpe", "stress", "l2_all")

PREDICTIONS_SCHEMA = pa.schema(
    [
        ("sample_id", pa.string()),
        ("category", pa.string()),
        ("split", pa.string()),
        ("keypoints_2d", pa.list_(pa.float32())),
        ("keypoints_3d", pa.list_(pa.float32())),
        ("mpjpe", pa.float64()),
        ("stress", pa.float64()),
        ("l2_all", pa.float64()),
    ]
)


class SplitPredictions(NamedTuple):
    """One evaluated split: its samples, their keypoints and per-sample errors."""

    split: str
    data: PreparedData
    keypoints_2d_px: np.ndarray  # (N, K, 2) network pixels
    keypoints_3d_px: np.ndarray  # (N, K, 3) network pixel units
    errors: dict[str, np.ndarray]  # PER_SAMPLE_ERRORS -> (N,)


def local_rows(values: np.ndarray, data: PreparedData, hulls: HullSet) -> list[np.ndarray]:
    """``(N, K, D)`` global keypoint values -> per sample its category's ``k_z * D`` float32."""
    return [
        values[i, hulls.keypoint_slice(category)].reshape(-1).astype(np.float32)
        for i, category in enumerate(data.categories)
    ]


def predictions_table(splits: Sequence[SplitPredictions], hulls: HullSet) -> pa.Table:
    """The table of ``splits``' samples, in order (:data:`PREDICTIONS_SCHEMA`)."""
    columns: dict[str, list] = {column.name: [] for column in PREDICTIONS_SCHEMA}
    for split in splits:
        data = split.data
        columns["sample_id"] += data.sample_ids
        columns["category"] += data.categories
        columns["split"] += [split.split] * len(data)
        columns["keypoints_2d"] += local_rows(split.keypoints_2d_px, data, hulls)
        columns["keypoints_3d"] += local_rows(split.keypoints_3d_px, data, hulls)
        for name in PER_SAMPLE_ERRORS:
            columns[name] += split.errors[name].tolist()
    return pa.Table.from_arrays(
        [pa.array(columns[column.name], type=column.type) for column in PREDICTIONS_SCHEMA],
        schema=PREDICTIONS_SCHEMA,
    )


def write_predictions(path: str | Path, table: pa.Table, recursion: str, baseline: bool) -> None:
    """Atomically write :func:`predictions_table`'s ``table`` of ``recursion``'s model (or of
    the trivial baseline)."""
    write_table(
        path, table, SCHEMA_NAME, SCHEMA_VERSION, {"recursion": recursion, "baseline": baseline}
    )


def read_predictions(path: str | Path) -> tuple[pa.Table, dict[str, Any]]:
    """A table written by :func:`write_predictions`, checked, and its metadata
    (``recursion``, ``baseline``); :class:`pipeline.errors.DataError` naming the file if not."""
    return read_table(path, SCHEMA_NAME, SCHEMA_VERSION, PREDICTIONS_SCHEMA)
