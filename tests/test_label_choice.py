"""The label-choice measurement of the benchmark: arms paired by seed, the goal's verdict."""

from __future__ import annotations

import pytest

from pipeline.report.label_choice import label_choice, label_choice_markdown
from pipeline.report.study import RunSpec


def _run(mpjpe: float) -> dict:
    return {"test": {"mpjpe": [mpjpe + 5, mpjpe], "l2_all": [9.0, 8.0], "miou": [0.4, 0.5]}}


SPECS = [
    RunSpec("bench-f05", "fraction", "full method", 0.05),
    *[RunSpec(f"base{k}", "label-base", "base", 0.05, seed=k) for k in (1, 2)],
    *[RunSpec(f"sugg{k}", "label-suggested", "suggested", 0.05, seed=k) for k in (0, 1, 2)],
    *[RunSpec(f"rand{k}", "label-random", "random", 0.05, seed=k) for k in (0, 1, 2)],
]
REFERENCE = {0: "bench-f10", 1: "bench-seed1", 2: "bench-seed2"}


def test_arms_are_paired_by_seed_and_the_goal_needs_every_seed():
    found = {"bench-f05": _run(16.0), "bench-f10": _run(13.0),
             **{f"sugg{k}": _run(10.0 + k) for k in range(3)},
             **{f"rand{k}": _run(12.0 + k) for k in range(3)}}
    lc = label_choice(SPECS, found, REFERENCE, {"sugg0": 600.0})
    assert [p["diff"] for p in lc["pairs"]] == [-2.0, -2.0, -2.0]
    assert lc["rel"] == pytest.approx((13.0 - 11.0) / 13.0)  # 15.4 %: met
    assert lc["every_seed"] is True and lc["met"] is True and lc["complete"]
    base0 = next(r for r in lc["rows"] if r["seed"] == 0 and r["arm"] == "base 5 %")
    assert base0["name"] == "bench-f05" and base0["mpjpe"] == 16.0
    assert next(r for r in lc["rows"] if r["name"] == "sugg0")["minutes"] == 10.0
    text = label_choice_markdown(lc)
    assert "| 0 | 12.00 | 10.00 | -2.00 | 16.7% |" in text  # random, suggested, diff, relative
    assert ": met (relative 15.4%; better on every seed: yes)" in text


def test_one_seed_against_the_suggestion_fails_the_goal():
    found = {**{f"sugg{k}": _run(10.0) for k in range(3)},
             **{f"rand{k}": _run(14.0) for k in range(2)}, "rand2": _run(9.0)}
    lc = label_choice(SPECS, found, REFERENCE, {})
    assert lc["every_seed"] is False and lc["met"] is False


def test_missing_runs_leave_the_goal_unmeasured():
    lc = label_choice(SPECS, {"sugg0": _run(10.0), "rand0": _run(12.0)}, REFERENCE, {})
    assert lc["met"] is None and len(lc["pairs"]) == 1
    text = label_choice_markdown(lc)
    assert "not measured (1 of 3 seeds paired; three needed)" in text
    assert "sugg1 (not run)" in text


def test_an_ablation_is_set_beside_its_seeds_suggested_and_random_arms():
    specs = [*SPECS, RunSpec("no-u", "label-ablation", "without uncertain", 0.05),
             RunSpec("no-s", "label-ablation", "without scarcity", 0.05)]
    found = {"sugg0": _run(15.0), "rand0": _run(14.0), "no-u": _run(13.5)}
    lc = label_choice(specs, found, REFERENCE, {"no-u": 1800.0})
    no_u, no_s = lc["ablations"]
    assert no_u["vs_suggested"] == pytest.approx(-1.5) and no_u["vs_random"] == pytest.approx(-0.5)
    assert no_s["found"] is False and no_s["vs_suggested"] is None
    text = label_choice_markdown(lc)
    assert "score part dropped in turn" in text
    assert "| 0 | no-u | without uncertain | 13.50 | 8.00 | 0.500 | -1.50 | -0.50 | 30 min |" in (
        text)
    assert "| 0 | no-s (not run) | without scarcity | – | – | – | – | – | – |" in text
    assert lc["met"] is None  # the ablations are no arm of the goal
    assert "score part dropped in turn" not in label_choice_markdown(label_choice(
        SPECS, found, REFERENCE, {}))
