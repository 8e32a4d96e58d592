"""The parts of a sample's label-worthiness, each a float per sample, and the choice of N.

Parts (larger: labeling the sample is expected to help more):

* ``uncertain``: the share of the object's pixels (the MC labels' foreground) that the
  Welch test left uncertain;
* ``rejected``: the share of the object's pixels that were certain but that the visibility
  and agreement rules threw out of the pseudo-labels (255 in ``filtered`` but certain in
  ``mc``): the model's planes and its keypoints disagree there;
* ``disagreement``: the mean distance, as a fraction of the image side, between the search's
  2D targets and the model's 2D keypoints, over the keypoints the search gave a target;
* ``scarcity``: how few labels the sample's category has so far, ``1 - n_c / max_c n_c``;
* ``typical``: how dense the candidates of its category are around its pose
  (:func:`typicality`): at a small label budget the typical samples may teach more than the
  hard ones (Hacohen, Dekel and Weinshall, "Active Learning on a Budget", ICML 2022).

Each part is rank-normalised over the candidates (:func:`rank_normalise`, so parts of any
scale weigh alike), the score is their weighted mean, and :func:`choose` takes the N best
while keeping them apart in pose (maximal marginal relevance within a category), optionally
an equal share per category (:func:`category_quota`).
"""

from __future__ import annotations

from collections import Counter
from typing import NamedTuple

import numpy as np
from scipy.stats import rankdata

PARTS = ("uncertain", "rejected", "disagreement", "scarcity", "typical")
UNCERTAIN = 255  # the pseudo-label maps' "no label" class (pipeline.UNCERTAIN)
ROWS = 256  # rows of a category's pairwise distances computed at once


def uncertain_share(labels: np.ndarray, certain: np.ndarray) -> np.ndarray:
    """``(N,)``: uncertain share of each sample's object pixels (``labels != 0``); 1 where the
    model sees no object at all (nothing it predicts can be trusted).

    Args:
        labels: ``(N, H, W)`` uint8, the most probable class of the MC passes (0 background).
        certain: ``(N, H, W)`` bool, the Welch test's verdict.
    """
    obj = labels != 0
    n_obj = obj.sum(axis=(1, 2))
    n_unc = (obj & ~certain).sum(axis=(1, 2))
    return np.where(n_obj > 0, n_unc / np.maximum(n_obj, 1), 1.0)


def rejected_share(labels: np.ndarray, certain: np.ndarray, pseudo: np.ndarray) -> np.ndarray:
    """``(N,)``: share of each sample's object pixels that were certain but left out of the
    pseudo-labels (``pseudo == 255``) by the visibility and agreement rules; 0 without object.
    """
    obj = labels != 0
    n_obj = obj.sum(axis=(1, 2))
    n_rej = (obj & certain & (pseudo == UNCERTAIN)).sum(axis=(1, 2))
    return np.where(n_obj > 0, n_rej / np.maximum(n_obj, 1), 0.0)


def target_disagreement(
    predicted: list[np.ndarray], targets: list[np.ndarray], has_target: list[np.ndarray],
    image_size: int,
) -> np.ndarray:
    """``(N,)``: mean distance between the search's targets and the predicted 2D keypoints,
    over the keypoints with a target, as a fraction of ``image_size``; 0 without one.

    Args:
        predicted, targets: N arrays ``(k_z, 2)`` pixels (category-local keypoints).
        has_target: N arrays ``(k_z,)`` bool.
    """
    lengths = np.array([len(p) for p in predicted])
    if len(lengths) == 0:
        return np.zeros(0)
    pred = np.concatenate(predicted).astype(np.float64)
    targ = np.concatenate(targets).astype(np.float64)
    mask = np.concatenate(has_target).astype(bool)
    dist = np.where(mask, np.linalg.norm(targ - pred, axis=1), 0.0)
    owner = np.repeat(np.arange(len(lengths)), lengths)
    total = np.bincount(owner, weights=dist, minlength=len(lengths))
    count = np.bincount(owner, weights=mask, minlength=len(lengths))
    return np.where(count > 0, total / np.maximum(count, 1) / image_size, 0.0)


def scarcity(categories: list[str], labeled_counts: dict[str, int]) -> np.ndarray:
    """``(N,)``: ``1 - n_c / max n`` for each sample's category ``c`` (``n``: its labels so
    far); all 0 when every category has as many."""
    most = max(labeled_counts.values(), default=0)
    if most == 0:
        return np.zeros(len(categories))
    return np.array([1.0 - labeled_counts.get(c, 0) / most for c in categories])


def rank_normalise(values: np.ndarray) -> np.ndarray:
    """Ranks scaled to [0, 1] (ties share their mean rank; a constant part gives 0.5 for all,
    so it moves no sample ahead of another)."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) <= 1 or np.all(values == values[0]):
        return np.full(len(values), 0.5)
    return (rankdata(values, method="average") - 1) / (len(values) - 1)


def combine(parts: dict[str, np.ndarray], weights: dict[str, float]) -> np.ndarray:
    """The weighted mean of the rank-normalised parts (weights >= 0, not all 0)."""
    total = sum(weights.values())
    if total <= 0 or any(w < 0 for w in weights.values()):
        raise ValueError(f"score weights: expected values >= 0, not all 0, got {weights}")
    return sum(w * rank_normalise(parts[name]) for name, w in weights.items() if w) / total


def pose_features(keypoints_3d: list[np.ndarray]) -> list[np.ndarray]:
    """Each sample's 3D keypoints, centred and scaled to unit RMS radius, flattened: what
    the diversity compares (pose and shape; the same category has the same length)."""
    out = []
    for points in keypoints_3d:
        centred = points.astype(np.float64) - points.mean(axis=0)
        radius = np.sqrt((centred**2).sum(axis=1).mean())
        out.append((centred / radius if radius > 0 else centred).reshape(-1))
    return out


class CategoryPoses(NamedTuple):
    """The candidates of one category: their indices, stacked pose features, squared
    distances between them and the kernel scale (the median squared distance of a pair; 1
    where there is no pair or it is 0)."""

    index: np.ndarray  # (n_c,) into the candidates
    features: np.ndarray  # (n_c, F)
    d2: np.ndarray  # (n_c, n_c)
    scale: float


def category_poses(features: list[np.ndarray], categories: list[str]) -> dict[str, CategoryPoses]:
    """:class:`CategoryPoses` of each category, in order of first appearance."""
    cats = np.asarray(categories)
    out = {}
    for c in dict.fromkeys(categories):
        index = np.flatnonzero(cats == c)
        x = np.stack([features[i] for i in index])
        d2 = np.empty((len(index), len(index)))
        for start in range(0, len(index), ROWS):  # (rows, n_c, F) at a time, not (n_c, n_c, F)
            d2[start:start + ROWS] = ((x[start:start + ROWS, None, :] - x[None, :, :]) ** 2
                                      ).sum(-1)
        upper = d2[np.triu_indices(len(index), 1)]
        median = float(np.median(upper)) if len(upper) else 0.0
        out[c] = CategoryPoses(index, x, d2, median if median > 0 else 1.0)
    return out


def typicality(features: list[np.ndarray], categories: list[str],
               groups: dict[str, CategoryPoses] | None = None) -> np.ndarray:
    """``(N,)``: the mean of ``exp(-d^2 / (2 s))`` over the other candidates of each sample's
    category (``d`` the pose-feature distance, ``s`` the category's scale, as in
    :func:`choose`): near 1 in the densest part of the category's poses, near 0 for an
    outlier; 0 for a category's only candidate. ``groups``: :func:`category_poses` of the
    same features, when the caller has them."""
    out = np.zeros(len(categories))
    for group in (groups or category_poses(features, categories)).values():
        n = len(group.index)
        if n > 1:
            kernel = np.exp(-group.d2 / (2 * group.scale))
            out[group.index] = (kernel.sum(axis=1) - 1.0) / (n - 1)  # without itself
    return out


def category_quota(categories: list[str], count: int) -> dict[str, int]:
    """How many of ``count`` picks each category gets: shares as equal as the candidates
    allow (a category with fewer candidates than its share gives all of them, the others
    split the rest); the remainder of a split goes to the categories in sorted order."""
    available = Counter(categories)
    if not 0 < count <= sum(available.values()):
        raise ValueError(f"category_quota: expected 0 < count <= {sum(available.values())}, "
                         f"got {count}")
    quota: dict[str, int] = {}
    left, open_ = count, sorted(available)
    while open_:
        share, extra = divmod(left, len(open_))
        small = [c for i, c in enumerate(open_) if available[c] < share + (i < extra)]
        if not small:
            quota |= {c: share + (i < extra) for i, c in enumerate(open_)}
            break
        for c in small:
            quota[c] = available[c]
            left -= available[c]
        open_ = [c for c in open_ if c not in quota]
    return {c: quota.get(c, 0) for c in dict.fromkeys(categories)}


def choose(
    score: np.ndarray, features: list[np.ndarray], categories: list[str], count: int,
    diversity: float, per_category: bool = False,
    groups: dict[str, CategoryPoses] | None = None,
) -> np.ndarray:
    """Indices of ``count`` samples, best first: each step takes the sample of highest
    ``score - diversity * similarity`` to those already taken of its category, where
    similarity is ``exp(-d^2 / (2 s^2))`` of the feature distance ``d`` and ``s`` the median
    distance between two samples of that category. With ``per_category`` a category stops
    once it has its :func:`category_quota`. Ties go to the earlier sample. ``groups``:
    :func:`category_poses` of the same features, when the caller has them."""
    n = len(score)
    if not 0 < count <= n:
        raise ValueError(f"choose: expected 0 < count <= {n}, got {count}")
    score = np.asarray(score, dtype=np.float64)
    penalty = np.zeros(n)
    closed = np.zeros(n, dtype=bool)  # taken, or of a category that has its quota
    groups = groups or category_poses(features, categories)
    quota = category_quota(categories, count) if per_category else None
    taken_of = dict.fromkeys(groups, 0)
    order = []
    for _ in range(count):
        gain = np.where(closed, -np.inf, score - diversity * penalty)
        best = int(np.argmax(gain))
        order.append(best)
        closed[best] = True
        group = groups[categories[best]]
        taken_of[categories[best]] += 1
        if quota is not None and taken_of[categories[best]] == quota[categories[best]]:
            closed[group.index] = True
        d2 = group.d2[np.searchsorted(group.index, best)]  # best's row (index is sorted)
        penalty[group.index] = np.maximum(penalty[group.index],
                                          np.exp(-d2 / (2 * group.scale)))
    return np.asarray(order, dtype=np.int64)
