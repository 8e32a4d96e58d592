"""``filter.oracle_labels``: the ground-truth segmentation replaces the pseudo-labels (a
diagnostic ceiling of the filter), in the library and through the real ``pph filter``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline import UNCERTAIN
from pipeline.data.prepared import load_unlabeled
from pipeline.errors import DataError
from pipeline.hulls import load_hulls
from pipeline.pseudo.io import FilteredRows, read_filtered
from pipeline.pseudo.labelling import with_oracle_labels


def rows(n: int = 3, size: int = 8) -> FilteredRows:
    rng = np.random.default_rng(0)
    labels = rng.choice([0, 1, 2, UNCERTAIN], size=(n, size, size)).astype(np.uint8)
    return FilteredRows([f"s{i}" for i in range(n)], ["a"] * n, labels, labels.copy(),
                        np.array([1, -1, 1], np.int8)[:n], [np.ones(2, bool)] * n,
                        rng.random((n, 2)).astype(np.float32))


def test_oracle_replaces_both_label_maps_and_keeps_the_rest():
    filtered = rows()
    truth = np.random.default_rng(1).integers(0, 3, (3, 8, 8)).astype(np.uint8)
    out = with_oracle_labels(filtered, truth)
    np.testing.assert_array_equal(out.pseudo_labels, truth)
    np.testing.assert_array_equal(out.search_labels, truth)
    assert not np.any(out.pseudo_labels == UNCERTAIN)
    np.testing.assert_array_equal(out.direction, filtered.direction)
    np.testing.assert_array_equal(out.agreement, filtered.agreement)
    assert out.sample_ids == filtered.sample_ids
    before = truth.copy()
    truth[:] = 1  # the result is no view of the input
    np.testing.assert_array_equal(out.pseudo_labels, before)


@pytest.mark.parametrize("shape", [(2, 8, 8), (3, 8, 9)])
def test_oracle_refuses_maps_of_another_shape(shape):
    with pytest.raises(DataError, match=r"train.parquet: field segmentation_png: expected 3 "):
        with_oracle_labels(rows(), np.zeros(shape, np.uint8), where="train.parquet")


def test_oracle_refuses_the_uncertain_value_as_a_class():
    truth = np.zeros((3, 8, 8), np.uint8)
    truth[1, 2, 3] = UNCERTAIN
    with pytest.raises(DataError, match="uncertain class"):
        with_oracle_labels(rows(), truth)


def test_filter_stage_writes_the_ground_truth_with_oracle_labels(tiny_pipeline, tmp_path):
    data = tiny_pipeline.root / "data/prepared/train.parquet"
    res = tiny_pipeline.run(
        "filter", "-r", "r1", "--no-progress", "--mc", str(tiny_pipeline.root / "data/r1/mc"),
        "--data", str(data), "--out", "filtered", "--metrics-out", "filter.json",
        cwd=tmp_path, sets=(*tiny_pipeline.sets, "filter.oracle_labels=true"))
    assert res.returncode == 0, res.stderr[-3000:]
    hulls = load_hulls("synthetic")
    unlabeled = load_unlabeled(data, hulls)
    filtered = read_filtered(tmp_path / "filtered", unlabeled)
    np.testing.assert_array_equal(filtered.pseudo_labels, unlabeled.segmentation)
    np.testing.assert_array_equal(filtered.search_labels, unlabeled.segmentation)
    metrics = json.loads((tmp_path / "filter.json").read_text())
    assert metrics["certain_fraction"]["mean"] == 1.0
    assert metrics["certain_accuracy"]["mean"] == 1.0
    assert "certain-pixel accuracy 100.0%" in res.stdout
