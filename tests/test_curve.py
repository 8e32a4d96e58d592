"""Learning curves for choosing a budget (pipeline.train.curve, pipeline.data.split)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from pipeline.data.split import choose_labeled, choose_validation, relabel
from pipeline.errors import UserError
from pipeline.train.curve import (
    best_budget,
    converged_budget,
    curve_split,
    doubling_changes,
    labeled_epoch_steps,
    learning_curve,
)
from tests.test_engine import HULLS, MODEL_ARGS, prepared, train_args

CATEGORIES = ["car"] * 30 + ["chair"] * 20 + ["car"] * 10  # a category need not be contiguous


def test_relabel_is_prepare_s_choice_per_category_and_nested():
    mask = relabel(CATEGORIES, 0.3, 4)
    cats = np.array(CATEGORIES)
    for name, n in (("car", 40), ("chair", 20)):
        assert np.array_equal(mask[cats == name], choose_labeled(n, 0.3, 4, name))
    assert np.all(relabel(CATEGORIES, 0.1, 4) <= mask)  # a smaller fraction is a subset
    assert relabel(CATEGORIES, 1.0, 4).all()


def test_validation_is_drawn_from_each_category_s_labeled_samples():
    labeled = relabel(CATEGORIES, 0.5, 0)
    held = choose_validation(CATEGORIES, labeled, 0.25, 7)
    cats = np.array(CATEGORIES)
    assert not (held & ~labeled).any()
    for name in ("car", "chair"):
        n_lab = int(labeled[cats == name].sum())
        assert held[cats == name].sum() == math.ceil(0.25 * n_lab)
    assert np.array_equal(held, choose_validation(CATEGORIES, labeled, 0.25, 7))
    assert not np.array_equal(held, choose_validation(CATEGORIES, labeled, 0.25, 8))
    # one to train on is always left, and one is always held out
    two = np.array([True, True, False, False])
    assert choose_validation(["car"] * 4, two, 0.9, 0).sum() == 1
    assert choose_validation(["car"] * 4, two, 0.01, 0).sum() == 1


def test_validation_needs_two_labeled_samples_per_category_and_a_fraction_below_one():
    with pytest.raises(UserError, match="'chair' has 1 labeled"):
        choose_validation(["car", "car", "chair"], np.array([True, True, True]), 0.5, 0)
    with pytest.raises(UserError, match="validation fraction"):
        choose_validation(["car"] * 4, np.ones(4, bool), 1.0, 0)


def _points(values: dict[int, float]) -> list[dict]:
    return [{"steps": s, "val": {"l2_all": v}, "test": {"l2_all": v + 1.0}}
            for s, v in values.items()]


def test_budget_choices_on_a_curve():
    points = _points({400: 10.0, 800: 8.0, 1600: 7.8, 3200: 7.9})
    assert best_budget(points) == 1600
    assert best_budget(_points({400: 5.0, 800: 5.0})) == 400  # ties: the smaller budget
    changes = doubling_changes(points)
    assert set(changes) == {400, 800, 1600}
    assert changes[400] == pytest.approx(-0.2) and changes[800] == pytest.approx(-0.025)
    assert converged_budget(points, 0.05) == 800
    assert converged_budget(points, 0.01) is None
    assert converged_budget(points, 0.05, split="test") == 800


DATA = prepared(np.ones(12, bool), [0, 0, 0, 1, 1, 1] * 2)
ARGS = train_args(epochs=1, steps_per_epoch=2, seed=3, batch_size=4)


def _curve(budgets: list[int], args=ARGS) -> list[dict]:
    torch.set_num_threads(1)
    train_data, validation = curve_split(DATA, 1.0, 0.3, 0)
    return learning_curve(train_data, DATA, validation, HULLS, MODEL_ARGS, args, budgets,
                          eval_batch_size=5, progress=False)


def test_curve_split_holds_out_validation_samples_from_training():
    train_data, validation = curve_split(DATA, 1.0, 0.3, 0)
    assert train_data.is_labeled.sum() + len(validation) == len(DATA)
    assert len(validation) == 4  # ceil(0.3 * 6) of each category's six
    held = set(validation.sample_ids)
    assert not held & {s for s, lab in zip(train_data.sample_ids, train_data.is_labeled,
                                           strict=True) if lab}


def test_each_point_is_the_run_of_that_budget():
    points = _curve([2, 6])
    assert [p["steps"] for p in points] == [2, 6] and [p["epoch"] for p in points] == [1, 3]
    for p in points:
        assert set(p["val"]) == {"l2_all", "mpjpe", "miou"}
        assert all(np.isfinite(v) for v in p["val"].values())
    alone = _curve([2])
    assert alone[0]["val"] == points[0]["val"] and alone[0]["test"] == points[0]["test"]
    assert points[1]["val"] != points[0]["val"]


def test_a_full_pass_epoch_counts_the_labeled_training_samples_only():
    # 12 samples, 4 held out for validation: 8 train at batch 4, a pass of 2 steps; the
    # validation samples (unlabeled in the training split) are not part of the pass
    passes = dataclasses.replace(ARGS, steps_per_epoch=0)
    train_data, _ = curve_split(DATA, 1.0, 0.3, 0)
    assert len(train_data) == 12 and train_data.is_labeled.sum() == 8
    assert labeled_epoch_steps(train_data, passes) == 2
    assert labeled_epoch_steps(train_data, ARGS) == 2  # steps_per_epoch as given
    assert labeled_epoch_steps(train_data, dataclasses.replace(ARGS, steps_per_epoch=5)) == 5
    points = _curve([2, 4], passes)
    assert [(p["steps"], p["epoch"]) for p in points] == [(2, 1), (4, 2)]
    with pytest.raises(UserError, match="multiples of the 2 steps"):
        _curve([3], passes)


def test_budgets_must_be_whole_epochs():
    with pytest.raises(UserError, match="multiples of the 2 steps"):
        _curve([3])


def test_a_schedule_over_the_run_s_length_takes_a_run_per_budget():
    cosine = dataclasses.replace(ARGS, lr_schedule="cosine")
    points = _curve([2, 4], cosine)
    # each budget's model is its own run: the 2-step model equals a 2-step run alone
    alone = _curve([2], cosine)
    assert points[0]["val"] == alone[0]["val"] and points[0]["lr"] == pytest.approx(1e-3)
    # the last epoch of the 4-step (2-epoch) run has lr * (1 + cos(pi / 2)) / 2
    assert points[1]["lr"] == pytest.approx(0.5e-3)
    # at a constant rate one run serves both, and its first point differs from cosine's run
    # only through the schedule's later epochs: the 1-epoch models are the same
    assert _curve([2, 4])[0]["val"] == points[0]["val"]


def test_a_model_without_segmentation_reports_no_miou():
    torch.set_num_threads(1)
    train_data, validation = curve_split(DATA, 1.0, 0.3, 0)
    args = MODEL_ARGS.model_copy(update={"with_segmentation": False})
    (point,) = learning_curve(train_data, DATA, validation, HULLS, args, ARGS, [2],
                              eval_batch_size=5, progress=False)
    assert point["val"]["miou"] is None and point["test"]["miou"] is None
    assert np.isfinite(point["test"]["l2_all"])


def _record(name: str, fraction: float, complete: bool = True) -> dict:
    from pph.tools.benchmark import curve_record

    points = [{"steps": s, "epoch": s // 20, "loss_total": 1.0, "wall_s": 1.0,
               "val": {"l2_all": v, "mpjpe": 2 * v, "miou": None},
               "test": {"l2_all": v + 1, "mpjpe": 2 * v + 1, "miou": None}}
              for s, v in ((400, 10.0), (800, 8.0), (1600, 7.9))]
    settings = {"n_train_labeled": 80, "n_val": 20, "batch_size": 32, "lr": 0.001}
    return curve_record(name, fraction, 0.2, 0, settings, points, complete)


def test_report_section_and_figure_of_the_curves():
    import cv2

    from pipeline.report.curves import curves_markdown, plot_learning_curves

    records = [_record("f100", 1.0), _record("f10", 0.1, complete=False)]
    text = curves_markdown(records)
    assert text.index("**f10**") < text.index("**f100**")  # by fraction
    assert "| 800 | 8.00 | 16.00 | 9.00 | 17.00 | - | -1.2 % | -1.1 % |" in text
    assert "Lowest validation 2D L2 at 1600 steps" in text and "at 800 steps." in text
    assert "(incomplete" in text
    png = cv2.imdecode(np.frombuffer(plot_learning_curves(records), np.uint8), cv2.IMREAD_COLOR)
    assert png is not None and png.shape[1] > 500


def test_read_curves_names_the_file_it_cannot_use(tmp_path):
    import json

    from pph.tools.benchmark import read_curves

    (tmp_path / "a.json").write_text(json.dumps(_record("a", 0.1)))
    assert [r["name"] for r in read_curves(tmp_path)] == ["a"]
    (tmp_path / "b.json").write_text("{")
    with pytest.raises(UserError, match=r"b\.json: not JSON"):
        read_curves(tmp_path)
    (tmp_path / "b.json").write_text('{"name": "b"}')
    with pytest.raises(UserError, match=r"b\.json: not a learning curve"):
        read_curves(tmp_path)
