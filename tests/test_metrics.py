"""Metrics against naive Python loops and hand-made cases (C3DPO's PASCAL3D+ protocol), and
the evaluation around them: the scored 3D estimate, the trivial baseline's evaluation and the
predictions table."""

import math

import numpy as np
import pyarrow as pa
import pytest

from pipeline.data.parquet import write_table
from pipeline.data.prepared import PreparedData, load_prepared, write_prepared
from pipeline.data.synthetic import synthetic_records
from pipeline.errors import DataError
from pipeline.eval.baseline import evaluate_baseline
from pipeline.eval.evaluation import (
    METRICS,
    check_metrics,
    keypoints_px,
    per_sample_errors,
    summary_line,
    trivial_baseline,
)
from pipeline.eval.metrics import (
    aggregate_per_category,
    confusion_matrix,
    iou_per_class,
    l2_2d,
    masked_mean,
    miou_from_confusion,
    mpjpe,
    stress,
)
from pipeline.eval.predictions import (
    PREDICTIONS_SCHEMA,
    read_predictions,
    write_predictions,
)
from pipeline.hulls import load_hulls
from pipeline.synth import SynthConfig


def random_case(seed=0, b=7, k=9, dim=3):
    rng = np.random.default_rng(seed)
    pred = rng.normal(size=(b, k, dim))
    gt = rng.normal(size=(b, k, dim))
    mask = rng.random((b, k)) < 0.7
    mask[0] = True
    mask[1, :] = False
    mask[1, 2] = mask[1, 5] = True
    return pred, gt, mask


def naive_mpjpe(pred, gt, mask, flip):
    out = []
    for p, g, m in zip(pred, gt, mask, strict=True):
        idx = [i for i in range(len(m)) if m[i]]
        if not idx:
            out.append(math.nan)
            continue
        errs = []
        for sign in (1.0, -1.0) if flip else (1.0,):
            pz = [sign * p[i][2] for i in idx]
            pm, gm = sum(pz) / len(idx), sum(g[i][2] for i in idx) / len(idx)
            total = 0.0
            for j, i in enumerate(idx):
                d = [p[i][0] - g[i][0], p[i][1] - g[i][1], (pz[j] - pm) - (g[i][2] - gm)]
                total += math.sqrt(sum(v * v for v in d))
            errs.append(total / len(idx))
        out.append(min(errs))
    return np.array(out)


def naive_stress(pred, gt, mask):
    out = []
    for p, g, m in zip(pred, gt, mask, strict=True):
        vals = []
        for i in range(len(m)):
            for j in range(i + 1, len(m)):
                if m[i] and m[j]:
                    vals.append(abs(math.dist(p[i], p[j]) - math.dist(g[i], g[j])))
        out.append(sum(vals) / len(vals) if vals else math.nan)
    return np.array(out)


@pytest.mark.parametrize("flip", [True, False])
def test_mpjpe_matches_naive(flip):
    pred, gt, mask = random_case()
    mask[2] = False  # empty -> NaN
    np.testing.assert_allclose(
        mpjpe(pred, gt, mask, flip=flip),
        naive_mpjpe(pred, gt, mask, flip),
        rtol=1e-12,
        equal_nan=True,
    )
    assert np.isnan(mpjpe(pred, gt, mask)[2])


def test_mpjpe_depth_flip_and_depth_offset():
    rng = np.random.default_rng(1)
    gt = rng.normal(size=(3, 8, 3))
    mask = np.ones((3, 8), dtype=bool)
    flipped = gt * np.array([1.0, 1.0, -1.0]) + np.array([0.0, 0.0, 5.0])  # z-flip + depth shift
    np.testing.assert_allclose(mpjpe(flipped, gt, mask, flip=True), 0.0, atol=1e-12)
    assert (mpjpe(flipped, gt, mask, flip=False) > 0.1).all()
    shifted = gt + np.array([0.0, 0.0, -3.0])
    np.testing.assert_allclose(mpjpe(shifted, gt, mask, flip=False), 0.0, atol=1e-12)
    # no x-y alignment: an x shift counts fully
    np.testing.assert_allclose(mpjpe(gt + np.array([0.5, 0, 0]), gt, mask), 0.5, rtol=1e-12)


def test_masked_out_values_are_never_read():
    pred, gt, mask = random_case()
    pred_nan, gt_nan = pred.copy(), gt.copy()
    pred_nan[~mask] = np.nan
    gt_nan[~mask] = np.inf
    for fn in (mpjpe, stress):
        np.testing.assert_allclose(fn(pred_nan, gt_nan, mask), fn(pred, gt, mask), rtol=1e-12)


def test_stress_matches_naive_and_invariances():
    pred, gt, mask = random_case(b=70, k=6)  # more than one vectorised chunk
    mask[3] = False
    mask[4] = False
    mask[4, 1] = True  # a single keypoint: no pair -> NaN
    expected = naive_stress(pred, gt, mask)
    np.testing.assert_allclose(stress(pred, gt, mask), expected, rtol=1e-12, equal_nan=True)
    assert np.isnan(stress(pred, gt, mask)[[3, 4]]).all()
    moved = pred + np.array([1.0, -2.0, 3.0])
    np.testing.assert_allclose(stress(moved, gt, mask), expected, rtol=1e-10, equal_nan=True)
    mirrored = pred * np.array([1.0, 1.0, -1.0])
    np.testing.assert_allclose(stress(mirrored, gt, mask), expected, rtol=1e-10, equal_nan=True)
    assert np.nanmax(np.abs(stress(gt, gt, mask))) == 0.0


def test_l2_2d_matches_naive():
    pred, gt, mask = random_case(dim=2)
    expected = []
    for p, g, m in zip(pred, gt, mask, strict=True):
        d = [math.dist(p[i], g[i]) for i in range(len(m)) if m[i]]
        expected.append(sum(d) / len(d))
    np.testing.assert_allclose(l2_2d(pred, gt, mask), expected, rtol=1e-12)


def test_masked_mean_and_input_checks():
    values = np.array([[1.0, 2.0, np.nan], [4.0, 5.0, 6.0]])
    mask = np.array([[True, True, False], [False, False, False]])
    out = masked_mean(values, mask)
    assert out[0] == 1.5 and np.isnan(out[1])
    with pytest.raises(ValueError, match="bool mask"):
        mpjpe(np.zeros((2, 3, 3)), np.zeros((2, 3, 3)), np.ones((2, 3)))
    with pytest.raises(ValueError, match=r"\(B, K, 2\)"):
        l2_2d(np.zeros((2, 3, 3)), np.zeros((2, 3, 3)), np.ones((2, 3), dtype=bool))


def test_aggregate_per_category():
    values = np.array([1.0, 3.0, 10.0, np.nan, 4.0, np.nan])
    cats = np.array(["car", "car", "bus", "bus", "chair", "boat"])
    out = aggregate_per_category(values, cats)
    assert out["per_category"]["car"] == 2.0
    assert out["per_category"]["bus"] == 10.0  # NaN sample ignored
    assert out["per_category"]["chair"] == 4.0
    assert math.isnan(out["per_category"]["boat"])  # all NaN
    assert out["mean"] == pytest.approx((2.0 + 10.0 + 4.0) / 3)  # unweighted over categories
    assert list(out["per_category"]) == ["boat", "bus", "car", "chair"]
    assert math.isnan(aggregate_per_category(np.array([np.nan]), ["car"])["mean"])


def test_confusion_and_miou_hand_made():
    gt = np.array([[0, 0, 1, 1], [2, 2, 255, 1]])
    pred = np.array([[0, 1, 1, 1], [2, 0, 3, 1]])
    conf = confusion_matrix(pred, gt, num_classes=4)
    expected = np.array([[1, 1, 0, 0], [0, 3, 0, 0], [1, 0, 1, 0], [0, 0, 0, 0]])
    np.testing.assert_array_equal(conf, expected)
    iou = iou_per_class(conf)
    np.testing.assert_allclose(iou[:3], [1 / 3, 3 / 4, 1 / 2])
    assert np.isnan(iou[3])  # class 3 only predicted at an ignored pixel: absent
    assert miou_from_confusion(conf) == pytest.approx((1 / 3 + 3 / 4 + 1 / 2) / 3)
    assert miou_from_confusion(conf, classes=[1, 2]) == pytest.approx((3 / 4 + 1 / 2) / 2)
    assert math.isnan(miou_from_confusion(conf, classes=[3]))
    # a class only in the prediction counts with IoU 0
    conf2 = confusion_matrix(np.array([3, 1]), np.array([1, 1]), num_classes=4)
    assert miou_from_confusion(conf2) == pytest.approx((0.5 + 0.0) / 2)
    with pytest.raises(ValueError, match="pred labels"):
        confusion_matrix(np.array([5]), np.array([1]), num_classes=4)


def test_confusion_matches_naive_loop():
    rng = np.random.default_rng(3)
    gt = rng.integers(0, 5, size=(3, 8, 8))
    gt[rng.random(gt.shape) < 0.2] = 255
    pred = rng.integers(0, 5, size=(3, 8, 8))
    naive = np.zeros((5, 5), dtype=np.int64)
    for g, p in zip(gt.ravel(), pred.ravel(), strict=True):
        if g != 255:
            naive[g, p] += 1
    np.testing.assert_array_equal(confusion_matrix(pred, gt, 5), naive)


# ---------------------------------------------------------------------------------------------
# the evaluation of a set of predictions

HULLS = load_hulls("synthetic", ["car", "chair"])
SIZE = 32


@pytest.fixture(scope="module")
def splits(tmp_path_factory) -> tuple[PreparedData, PreparedData]:
    """A few generated train samples (half labeled) and test samples of two categories."""
    folder = tmp_path_factory.mktemp("prepared")
    config = SynthConfig(image_size=SIZE)
    loaded = []
    for split, n, fraction in (("train", 4, 0.5), ("test", 2, None)):
        records = synthetic_records(HULLS, split, n, 0, config, fraction, progress=False)
        write_prepared(folder / f"{split}.parquet", records, HULLS, SIZE, "synthetic")
        loaded.append(load_prepared(folder / f"{split}.parquet", HULLS))
    return loaded[0], loaded[1]


def test_scored_3d_is_the_2d_estimate_with_the_lifted_depth():
    rng = np.random.default_rng(2)
    normalised_2d = rng.random((3, 5, 2)).astype(np.float32)
    normalised_3d = rng.normal(size=(3, 5, 3)).astype(np.float32)
    pixels_2d, pixels_3d = keypoints_px(normalised_2d, normalised_3d, SIZE)
    np.testing.assert_allclose(pixels_2d, normalised_2d * SIZE - 0.5, rtol=1e-6)
    assert pixels_3d.dtype == np.float64 and pixels_3d.shape == (3, 5, 3)
    np.testing.assert_allclose(pixels_3d[..., :2], pixels_2d, rtol=1e-6)
    np.testing.assert_array_equal(pixels_3d[..., 2], normalised_3d[..., 2].astype(float) * SIZE)


def test_baseline_evaluation_and_its_predictions_table(splits, tmp_path):
    train, test = splits
    evaluation = evaluate_baseline(train, test, HULLS)
    unlabeled = train.subset(~train.is_labeled)
    assert len(test) == 4 and len(unlabeled) == 4
    assert evaluation.metrics["test"]["n_samples"] == 4
    assert evaluation.metrics["unlabeled"]["n_samples"] == 4
    assert evaluation.metrics["test"]["miou"]["mean"] is None  # no segmentation
    table = evaluation.predictions
    assert table.schema == PREDICTIONS_SCHEMA
    assert table.column("split").to_pylist() == ["test"] * 4 + ["unlabeled"] * 4
    assert table.column("sample_id").to_pylist() == test.sample_ids + unlabeled.sample_ids
    # rows hold the category's local keypoints; errors are the per-sample ones
    pixels_2d, pixels_3d = trivial_baseline(train, test, HULLS)
    first = HULLS.keypoint_slice(test.categories[0])
    np.testing.assert_array_equal(
        table.column("keypoints_3d")[0].as_py(), pixels_3d[0, first].reshape(-1).astype(np.float32)
    )
    errors = per_sample_errors(pixels_2d, pixels_3d, test)
    for name in ("mpjpe", "stress", "l2_all"):
        assert table.column(name).to_pylist()[:4] == errors[name].tolist()
    assert summary_line("baseline", evaluation.metrics["test"]).startswith("baseline test: MPJPE ")
    write_predictions(tmp_path / "p.parquet", table, "baseline", True)
    read_back, extra = read_predictions(tmp_path / "p.parquet")
    assert read_back.equals(table) and extra == {"recursion": "baseline", "baseline": True}
    write_table(tmp_path / "other.parquet", pa.table({"a": [1]}), "filtered", 1, {})
    with pytest.raises(DataError, match=r"field pph\.schema: expected 'predictions'"):
        read_predictions(tmp_path / "other.parquet")


def test_an_empty_split_has_no_metrics_and_no_rows(splits):
    train, test = splits
    evaluation = evaluate_baseline(train.subset(train.is_labeled), test, HULLS)
    assert evaluation.metrics["unlabeled"] is None
    assert evaluation.predictions.num_rows == len(test)


def test_check_metrics(splits):
    train, test = splits
    result = evaluate_baseline(train, test, HULLS).metrics["test"]
    check_metrics(result, 4, "here")
    with pytest.raises(DataError, match="here: evaluated 4 samples, expected 5"):
        check_metrics(result, 5, "here")
    partial = {k: v for k, v in result.items() if k != METRICS[-1]}
    with pytest.raises(DataError, match=f"here: metric {METRICS[-1]} missing"):
        check_metrics(partial, 4, "here")
