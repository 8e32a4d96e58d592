"""Pseudo-label quality per true region (pipeline.pseudo.quality.label_quality)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline import UNCERTAIN
from pipeline.pseudo.quality import label_quality
from pipeline.report.tables import pseudo_table


def _slow(pseudo: np.ndarray, gt: np.ndarray, categories: list[str]) -> dict[str, float]:
    """Pixel by pixel: per-sample shares, per-category means, then their mean (NaN skipped)."""
    per_sample: dict[str, list[float]] = {}
    for b in range(len(pseudo)):
        counts = dict.fromkeys(
            ["pix", "cert", "right", "obj", "obj_cert", "obj_right", "bg", "bg_cert", "bg_right"],
            0,
        )
        for y in range(pseudo.shape[1]):
            for x in range(pseudo.shape[2]):
                label, truth = int(pseudo[b, y, x]), int(gt[b, y, x])
                certain = label != UNCERTAIN
                right = certain and label == truth
                region = "obj" if truth != 0 else "bg"
                counts["pix"] += 1
                counts["cert"] += certain
                counts["right"] += right
                counts[region] += 1
                counts[region + "_cert"] += certain
                counts[region + "_right"] += right

        def share(a: str, b: str, counts: dict[str, int] = counts) -> float:
            return counts[a] / counts[b] if counts[b] else math.nan

        values = {
            "certain_fraction": share("cert", "pix"),
            "certain_accuracy": share("right", "cert"),
            "object_certain_fraction": share("obj_cert", "obj"),
            "object_certain_accuracy": share("obj_right", "obj_cert"),
            "background_certain_fraction": share("bg_cert", "bg"),
            "background_certain_accuracy": share("bg_right", "bg_cert"),
        }
        for key, v in values.items():
            per_sample.setdefault(key, []).append(v)
    out = {}
    for key, values in per_sample.items():
        means = []
        for name in sorted(set(categories)):
            mine = [v for v, c in zip(values, categories, strict=True) if c == name]
            mine = [v for v in mine if not math.isnan(v)]
            if mine:
                means.append(sum(mine) / len(mine))
        out[key] = sum(means) / len(means) if means else math.nan
    return out


def test_region_shares_match_a_pixel_by_pixel_count():
    rng = np.random.default_rng(3)
    n, h, w = 7, 9, 11
    gt = rng.integers(0, 4, size=(n, h, w)).astype(np.uint8)
    gt[1] = 0  # no object: its object shares are NaN and left out
    pseudo = np.where(rng.random((n, h, w)) < 0.7, gt, rng.integers(0, 4, size=(n, h, w)))
    pseudo = np.where(rng.random((n, h, w)) < 0.3, UNCERTAIN, pseudo).astype(np.uint8)
    pseudo[2] = UNCERTAIN  # nothing certain: its accuracies are NaN and left out
    categories = ["car", "car", "sofa", "sofa", "chair", "car", "sofa"]
    got = label_quality(pseudo, gt, categories)
    want = _slow(pseudo, gt, categories)
    assert set(got) == set(want)
    for key, value in want.items():
        assert got[key]["mean"] == pytest.approx(value, abs=1e-6), key


def test_pooled_accuracy_falls_while_the_object_s_rises_and_the_background_s_holds():
    """The mix the pseudo-label table shows: a recursion that labels more of the object."""
    gt = np.zeros((1, 10, 10), np.uint8)
    gt[0, :, :2] = 1  # 20 object pixels, 80 background
    before = np.full_like(gt, UNCERTAIN)
    before[0, :, 2:] = 0  # every background pixel certain and right
    before[0, :2, :2] = 1  # 4 object pixels certain, 2 of them right
    before[0, 0, :2] = 2
    after = before.copy()
    after[0, 2:, :2] = 1  # 16 more object pixels certain, 10 of them right
    after[0, 2:8, 0] = 2
    q0, q1 = (label_quality(p, gt, ["car"]) for p in (before, after))
    assert q0["object_certain_accuracy"]["mean"] == pytest.approx(2 / 4, abs=1e-6)
    assert q1["object_certain_accuracy"]["mean"] == pytest.approx(12 / 20, abs=1e-6)
    assert q0["background_certain_accuracy"]["mean"] == q1["background_certain_accuracy"]["mean"]
    assert q1["object_certain_fraction"]["mean"] == 1.0
    assert q0["certain_accuracy"]["mean"] == pytest.approx(82 / 84, abs=1e-6)
    assert q1["certain_accuracy"]["mean"] == pytest.approx(92 / 100, abs=1e-6)  # pooled falls


def test_no_ground_truth_gives_only_the_certain_share():
    pseudo = np.full((2, 3, 3), UNCERTAIN, np.uint8)
    pseudo[0, 0, 0] = 1
    got = label_quality(pseudo, None, ["car", "car"])
    assert set(got) == {"certain_fraction"}
    assert got["certain_fraction"]["mean"] == pytest.approx(1 / 18, abs=1e-6)


def test_pseudo_table_shows_the_regions_and_a_dash_for_reports_without_them():
    new = label_quality(np.zeros((1, 2, 2), np.uint8), np.zeros((1, 2, 2), np.uint8), ["car"])
    old = {k: v for k, v in new.items() if not k.startswith(("object", "background"))}
    table = pseudo_table({"r1": {"filter": new}, "r2": {"filter": old}})
    header, _, row1, row2 = table.splitlines()
    assert "object acc." in header and "background acc." in header
    cells = [dict(zip(header.split("|"), r.split("|"), strict=True)) for r in (row1, row2)]
    assert cells[0][" background acc. "].strip() == "100.0%"
    assert cells[0][" object acc. "].strip() == "–"  # no object pixel certain
    assert cells[1][" background acc. "].strip() == "–"  # a filter.json written before
