"""``filter.oracle_labels``: the ground-truth segmentation replaces the search's labels or both
label maps (a diagnostic ceiling of the filter), in the library and through the real
``pph filter``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_reliability_inputs import assert_refused, no_outputs, prepared, run_filter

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


@pytest.mark.parametrize("maps", ["search", "all"])
def test_oracle_replaces_the_named_label_maps_and_keeps_the_rest(maps):
    filtered = rows()
    truth = np.random.default_rng(1).integers(0, 3, (3, 8, 8)).astype(np.uint8)
    out = with_oracle_labels(filtered, truth, maps)
    np.testing.assert_array_equal(out.search_labels, truth)
    if maps == "all":
        np.testing.assert_array_equal(out.pseudo_labels, truth)
    else:  # the segmentation branch keeps the filter's labels, uncertain pixels and all
        np.testing.assert_array_equal(out.pseudo_labels, filtered.pseudo_labels)
        assert np.any(out.pseudo_labels == UNCERTAIN)
    assert not np.any(out.search_labels == UNCERTAIN)
    np.testing.assert_array_equal(out.direction, filtered.direction)
    np.testing.assert_array_equal(out.agreement, filtered.agreement)
    assert out.sample_ids == filtered.sample_ids
    before = truth.copy()
    truth[:] = 1  # the result is no view of the input
    np.testing.assert_array_equal(out.search_labels, before)


@pytest.mark.parametrize("shape", [(2, 8, 8), (3, 8, 9)])
def test_oracle_refuses_maps_of_another_shape(shape):
    with pytest.raises(DataError, match=r"train.parquet: field segmentation_png: expected 3 "):
        with_oracle_labels(rows(), np.zeros(shape, np.uint8), where="train.parquet")


def test_oracle_refuses_an_unknown_choice_of_maps():
    with pytest.raises(ValueError, match="maps must be 'search' or 'all', got 'none'"):
        with_oracle_labels(rows(), np.zeros((3, 8, 8), np.uint8), "none")


def test_oracle_refuses_the_uncertain_value_as_a_class():
    truth = np.zeros((3, 8, 8), np.uint8)
    truth[1, 2, 3] = UNCERTAIN
    with pytest.raises(DataError, match="uncertain class"):
        with_oracle_labels(rows(), truth)


@pytest.mark.parametrize("maps", ["search", "all"])
def test_filter_stage_writes_the_ground_truth_with_oracle_labels(tiny_pipeline, tmp_path, maps):
    res = run_filter(tiny_pipeline, tmp_path, sets=(f"filter.oracle_labels={maps}",))
    assert res.returncode == 0, res.stderr[-3000:]
    unlabeled = load_unlabeled(prepared(tiny_pipeline), load_hulls("synthetic"))
    filtered = read_filtered(tmp_path / "filtered", unlabeled)
    default = read_filtered(tiny_pipeline.root / "data/r1/filtered", unlabeled)
    np.testing.assert_array_equal(filtered.search_labels, unlabeled.segmentation)
    expected = unlabeled.segmentation if maps == "all" else default.pseudo_labels
    np.testing.assert_array_equal(filtered.pseudo_labels, expected)
    np.testing.assert_array_equal(filtered.direction, default.direction)
    metrics = json.loads((tmp_path / "filter.json").read_text())
    default_metrics = json.loads((tiny_pipeline.root / "reports/r1/filter.json").read_text())
    if maps == "all":  # the metrics describe the labels the segmentation branch trains on
        assert metrics["certain_fraction"]["mean"] == 1.0
        assert metrics["certain_accuracy"]["mean"] == 1.0
        assert "certain-pixel accuracy 100.0%" in res.stdout
    else:
        assert metrics == default_metrics


def test_filter_stage_refuses_an_unknown_oracle_choice(tiny_pipeline, tmp_path):
    res = run_filter(tiny_pipeline, tmp_path, sets=("filter.oracle_labels=true",))
    assert_refused(res, "filter.oracle_labels")
    assert no_outputs(tmp_path, "filtered", "filter.json")
