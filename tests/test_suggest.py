"""``pph suggest``: the score parts against slow references, the pose-diverse choice, and the
command on the tiny pipeline (deterministic ranking, table and picture, its errors)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.suggest.score import (
    category_quota,
    choose,
    combine,
    pose_features,
    rank_normalise,
    rejected_share,
    scarcity,
    target_disagreement,
    typicality,
    uncertain_share,
)

RNG = np.random.default_rng(3)


def _maps(n: int = 6, size: int = 9):
    labels = RNG.integers(0, 4, (n, size, size)).astype(np.uint8)
    labels[0] = 0  # a sample where the model sees no object
    certain = RNG.random((n, size, size)) < 0.6
    pseudo = np.where(RNG.random((n, size, size)) < 0.3, 255, labels).astype(np.uint8)
    return labels, certain, pseudo


def test_pixel_shares_match_a_loop():
    labels, certain, pseudo = _maps()
    unc, rej = uncertain_share(labels, certain), rejected_share(labels, certain, pseudo)
    for i in range(len(labels)):
        obj = [(y, x) for y in range(labels.shape[1]) for x in range(labels.shape[2])
               if labels[i, y, x] != 0]
        if not obj:
            assert unc[i] == 1.0 and rej[i] == 0.0
            continue
        assert unc[i] == pytest.approx(sum(not certain[i][p] for p in obj) / len(obj))
        assert rej[i] == pytest.approx(
            sum(bool(certain[i][p]) and pseudo[i][p] == 255 for p in obj) / len(obj))


def test_target_disagreement_matches_a_loop():
    lengths = [3, 5, 4]
    pred = [RNG.random((k, 2)).astype(np.float32) * 30 for k in lengths]
    targ = [p + RNG.normal(0, 2, p.shape).astype(np.float32) for p in pred]
    has = [RNG.random(k) < 0.6 for k in lengths]
    has[2][:] = False
    got = target_disagreement(pred, targ, has, image_size=32)
    for i in range(3):
        d = [np.hypot(*(targ[i][k] - pred[i][k])) for k in range(lengths[i]) if has[i][k]]
        assert got[i] == pytest.approx(np.mean(d) / 32 if d else 0.0, rel=1e-6)


def test_scarcity_and_rank_normalisation():
    assert scarcity(["a", "b", "a"], {"a": 4, "b": 1}).tolist() == [0.0, 0.75, 0.0]
    assert scarcity(["a"], {"a": 3, "b": 3}).tolist() == [0.0]
    assert rank_normalise(np.array([5.0, 1.0, 3.0])).tolist() == [1.0, 0.0, 0.5]
    assert rank_normalise(np.array([2.0, 2.0])).tolist() == [0.5, 0.5]  # moves nobody
    parts = {"x": np.array([1.0, 2.0, 3.0]), "y": np.array([3.0, 2.0, 1.0])}
    assert combine(parts, {"x": 1.0, "y": 0.0}).tolist() == [0.0, 0.5, 1.0]
    with pytest.raises(ValueError, match="not all 0"):
        combine(parts, {"x": 0.0})


def _scales(features, categories):
    """Each category's median squared distance of a pair, one pair at a time."""
    n = len(features)
    scale = {}
    for c in set(categories):
        idx = [i for i in range(n) if categories[i] == c]
        d2 = [float(((features[i] - features[j]) ** 2).sum())
              for a, i in enumerate(idx) for j in idx[a + 1:]]
        scale[c] = float(np.median(d2)) if d2 and np.median(d2) > 0 else 1.0
    return scale


def _choose_reference(score, features, categories, count, diversity, quota=None):
    """The greedy rule, one sample and one pair at a time (``quota``: category -> most picks)."""
    n = len(score)
    scale = _scales(features, categories)
    taken: list[int] = []
    for _ in range(count):
        best, best_gain = None, -np.inf
        for i in range(n):
            if i in taken:
                continue
            if quota and sum(categories[j] == categories[i] for j in taken) >= quota[categories[i]]:
                continue
            sims = [np.exp(-((features[i] - features[j]) ** 2).sum() / (2 * scale[categories[i]]))
                    for j in taken if categories[j] == categories[i]]
            gain = score[i] - diversity * max(sims, default=0.0)
            if gain > best_gain:
                best, best_gain = i, gain
        taken.append(best)
    return taken


def test_choice_matches_the_reference_and_spreads_over_poses():
    cats = ["a"] * 6 + ["b"] * 4
    base = RNG.normal(size=(3, 3))
    points = [base + RNG.normal(0, 0.05 if i < 3 else 1.0, (3, 3)) for i in range(10)]
    feats = pose_features(points)
    score = np.linspace(1.0, 0.5, 10)
    for diversity in (0.0, 0.5, 2.0):
        got = choose(score, feats, cats, 5, diversity)
        assert got.tolist() == _choose_reference(score, feats, cats, 5, diversity)
    assert choose(score, feats, cats, 3, 0.0).tolist() == [0, 1, 2]  # by score alone
    held_back = choose(score, feats, cats, 3, 2.0).tolist()
    assert held_back[0] == 0 and 1 not in held_back  # 1 is a near-copy of 0's pose
    with pytest.raises(ValueError, match="count"):
        choose(score, feats, cats, 11, 0.5)


def test_typicality_matches_a_loop_and_ranks_the_crowd_first():
    cats = ["a"] * 7 + ["b"] * 3 + ["c"]
    centre = RNG.normal(size=(4, 3))
    points = [centre + RNG.normal(0, 0.1, (4, 3)) for _ in range(6)]  # a's crowd
    points.append(RNG.normal(size=(4, 3)) * 3)  # a's outlier
    points += [RNG.normal(size=(4, 3)) for _ in range(4)]
    feats = pose_features(points)
    got = typicality(feats, cats)
    scale = _scales(feats, cats)
    for i, c in enumerate(cats):
        others = [j for j, d in enumerate(cats) if d == c and j != i]
        kernel = [np.exp(-((feats[i] - feats[j]) ** 2).sum() / (2 * scale[c])) for j in others]
        assert got[i] == pytest.approx(np.mean(kernel) if kernel else 0.0, rel=1e-12)
    assert got[6] < got[:6].min() and got[10] == 0.0  # the outlier; c's only sample


@pytest.mark.parametrize("count, expected", [
    (5, {"a": 2, "b": 2, "c": 1}),  # the remainder of 5 / 3 to the first in sorted order
    (7, {"a": 3, "b": 2, "c": 2}),
    (10, {"a": 5, "b": 3, "c": 2}),  # c has 2 images only, then b 3: a takes what they cannot
    (12, {"a": 7, "b": 3, "c": 2}),
])
def test_category_quota_is_as_equal_as_the_images_allow(count, expected):
    cats = ["b", "c", "a"] * 2 + ["a"] * 6 + ["b"]
    quota = category_quota(cats, count)
    assert quota == expected and list(quota) == ["b", "c", "a"] and sum(quota.values()) == count
    with pytest.raises(ValueError, match="count"):
        category_quota(cats, len(cats) + 1)


def test_choice_per_category_matches_the_reference():
    cats = ["a"] * 8 + ["b"] * 4 + ["c"] * 2
    feats = pose_features([RNG.normal(size=(3, 3)) for _ in cats])
    score = RNG.random(len(cats))
    score[:8] += 1.0  # every a ahead of every other: without a quota a takes all 6
    assert sorted(set(np.asarray(cats)[choose(score, feats, cats, 6, 0.0)])) == ["a"]
    for count, diversity in ((6, 0.0), (6, 0.5), (11, 2.0)):
        got = choose(score, feats, cats, count, diversity, per_category=True)
        quota = category_quota(cats, count)
        assert got.tolist() == _choose_reference(score, feats, cats, count, diversity, quota)
        picked = np.asarray(cats)[got].tolist()
        assert {c: picked.count(c) for c in quota} == quota


def test_pose_features_ignore_position_and_size():
    pts = RNG.normal(size=(5, 3))
    (a, b) = pose_features([pts, 3.0 * pts + 7.0])
    assert np.allclose(a, b)


@pytest.fixture(scope="module")
def suggested(tiny_pipeline):
    out = tiny_pipeline.root / "suggest-a"
    res = tiny_pipeline.run("suggest", "-r", "r1", "--count", "6", "--out", str(out))
    assert res.returncode == 0, res.stderr
    return out, res


def test_suggest_writes_a_deterministic_table_and_a_picture(tiny_pipeline, suggested):
    out, res = suggested
    assert sorted(p.name for p in out.iterdir()) == [
        "suggested.csv", "suggested.parquet", "suggested.png"]
    table = pd.read_parquet(out / "suggested.parquet")
    assert table.columns.tolist() == ["rank", "sample_id", "category", "image", "score",
                                      "uncertain", "rejected", "disagreement", "scarcity",
                                      "typical"]
    assert table["rank"].tolist() == list(range(1, 7)) and table["sample_id"].is_unique
    assert all(s.startswith("train/") for s in table["sample_id"])
    csv = pd.read_csv(out / "suggested.csv")
    assert csv["sample_id"].tolist() == table["sample_id"].tolist()
    prepared = pd.read_parquet(tiny_pipeline.root / "data/prepared/train.parquet",
                               columns=["sample_id", "is_labeled"])
    unlabeled = set(prepared.loc[~prepared["is_labeled"], "sample_id"])
    assert set(table["sample_id"]) <= unlabeled
    assert (out / "suggested.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in res.stdout and "6 of 30 unlabeled samples" in res.stdout
    again = tiny_pipeline.root / "suggest-b"
    assert tiny_pipeline.run("suggest", "-r", "r1", "--count", "6", "--out",
                             str(again)).returncode == 0
    for name in ("suggested.csv", "suggested.parquet", "suggested.png"):
        assert (again / name).read_bytes() == (out / name).read_bytes(), name
    rand = tiny_pipeline.root / "suggest-random"
    assert tiny_pipeline.run("suggest", "-r", "r1", "--count", "6", "--strategy", "random",
                             "--out", str(rand)).returncode == 0
    drawn = pd.read_csv(rand / "suggested.csv")
    assert set(drawn["sample_id"]) <= unlabeled and len(drawn) == 6


def test_suggest_per_category_gives_each_category_its_share(tiny_pipeline):
    out = tiny_pipeline.root / "suggest-typical"
    res = tiny_pipeline.run("suggest", "-r", "r1", "--count", "7", "--weight", "typical=1",
                            "--weight", "uncertain=0", "--per-category", "--out", str(out))
    assert res.returncode == 0, res.stderr
    table = pd.read_csv(out / "suggested.csv")
    prepared = pd.read_parquet(tiny_pipeline.root / "data/prepared/train.parquet",
                               columns=["category", "is_labeled"])
    quota = category_quota(prepared.loc[~prepared["is_labeled"], "category"].tolist(), 7)
    assert table["category"].value_counts().to_dict() == {c: n for c, n in quota.items() if n}
    assert table["typical"].between(0, 1).all() and len(table) == 7


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("-r", "r0", "--count", "3"), "recursion 0 has no pseudo-label artifacts"),
        (("-r", "r2", "--count", "3"), "data/r2/mc: no mc artifact; run `dvc repro infer@r2`"),
        (("-r", "r1", "--count", "31"), "--count 31: expected at most 30, the unlabeled"),
        (("-r", "r1", "--count", "0"), "--count 0: expected a positive number"),
        (("-r", "r1", "--count", "2", "--weight", "uncertain=-1"), "expected a weight >= 0"),
        (("-r", "r1", "--count", "2", "--strategy", "best"), "expected score or random"),
        (("-r", "r1", "--count", "2", "--strategy", "random", "--per-category"),
         "--per-category: expected --strategy score"),
        (("-r", "r1", "--count", "2", "--rev", "no-such-rev"),
         "--rev no-such-rev: neither a git revision nor a DVC experiment"),
    ],
)
def test_suggest_errors_are_one_line(tiny_pipeline, args, message):
    out = tiny_pipeline.root / "suggest-bad"
    res = tiny_pipeline.run("suggest", *args, "--out", str(out))
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], res.stderr
    assert not out.exists()  # nothing half-written


def test_suggest_never_replaces_a_folder_of_other_files(tiny_pipeline, suggested):
    other = tiny_pipeline.root / "mine"
    other.mkdir(exist_ok=True)
    (other / "notes.txt").write_text("keep")
    res = tiny_pipeline.run("suggest", "-r", "r1", "--count", "2", "--out", str(other))
    assert res.returncode == 2 and "holds files other than" in res.stderr
    assert (other / "notes.txt").read_text() == "keep"
