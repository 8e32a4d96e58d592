"""The parts of a sample's label-worthiness, each a float per sample, and the choice of N.

Parts (larger: labeling the sample is expected to help more):

* ``uncertain``: the share of the object's pixels (the MC labels' foreground) that the
  Welch test left uncertain;
* ``rejected``: the share of the object's pixels that were certain but that the visibility
  and agreement rules threw out of the pseudo-labels (255 in ``filtered`` but certain in
  ``mc``): the model's planes and its keypoints disagree there;
* ``disagreement``: the mean distance, as a fraction of the image side, between the search's
  2D targets and the model's 2D keypoints, over the keypoints the search gave a target;
* ``scarcity``: how few labels the sample's category has so far, ``1 - n_c / max_c n_c``.

Each part is rank-normalised over the candidates (:func:`rank_normalise`, so parts of any
scale weigh alike), the score is their weighted mean, and :func:`choose` takes the N best
while keeping them apart in pose (maximal marginal relevance within a category).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import rankdata

PARTS = ("uncertain", "rejected", "disagreement", "scarcity")
UNCERTAIN = 255  # the pseudo-label maps' "no label" class (pipeline.UNCERTAIN)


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


def choose(
    score: np.ndarray, features: list[np.ndarray], categories: list[str], count: int,
    diversity: float,
) -> np.ndarray:
    """Indices of ``count`` samples, best first: each step takes the sample of highest
    ``score - diversity * similarity`` to those already taken of its category, where
    similarity is ``exp(-d^2 / (2 s^2))`` of the feature distance ``d`` and ``s`` the median
    distance between two samples of that category. Ties go to the earlier sample."""
    n = len(score)
    if not 0 < count <= n:
        raise ValueError(f"choose: expected 0 < count <= {n}, got {count}")
    score = np.asarray(score, dtype=np.float64)
    penalty = np.zeros(n)
    taken = np.zeros(n, dtype=bool)
    groups: dict[str, np.ndarray] = {}
    for c in dict.fromkeys(categories):
        groups[c] = np.flatnonzero(np.asarray(categories) == c)
    scale = {}
    stacked = {}
    for c, index in groups.items():
        x = np.stack([features[i] for i in index])
        stacked[c] = x
        d2 = ((x[:, None, :] - x[None, :, :]) ** 2).sum(-1)
        upper = d2[np.triu_indices(len(index), 1)]
        scale[c] = float(np.median(upper)) if len(upper) and np.median(upper) > 0 else 1.0
    order = []
    for _ in range(count):
        gain = np.where(taken, -np.inf, score - diversity * penalty)
        best = int(np.argmax(gain))
        order.append(best)
        taken[best] = True
        c = categories[best]
        index = groups[c]
        d2 = ((stacked[c] - features[best]) ** 2).sum(-1)
        penalty[index] = np.maximum(penalty[index], np.exp(-d2 / (2 * scale[c])))
    return np.asarray(order, dtype=np.int64)
