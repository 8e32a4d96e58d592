"""A recursion's artifacts -> which of its unlabeled samples to label next (:func:`suggest`),
and the random choice the benchmark compares it with (:func:`random_choice`)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import NamedTuple

import numpy as np

from pipeline.data.prepared import PreparedData
from pipeline.errors import UserError
from pipeline.hulls import HullSet
from pipeline.pseudo.io import MCRows, read_filtered, read_mc, read_targets
from pipeline.suggest.score import (
    PARTS,
    CategoryPoses,
    category_poses,
    choose,
    combine,
    pose_features,
    rejected_share,
    scarcity,
    target_disagreement,
    typicality,
    uncertain_share,
)

# uncertain: 0 since the benchmark measured it hurting (reports/benchmark_notes.md, "Which
# images to label next": without it seeds 0 and 2 ended 1.91 and 0.54 lower in MPJPE);
# typical: 0 until a measurement says it helps. ``--weight PART=1`` turns either on.
DEFAULT_WEIGHTS = {"uncertain": 0.0, "rejected": 1.0, "disagreement": 1.0, "scarcity": 1.0,
                   "typical": 0.0}


class Suggestion(NamedTuple):
    """The chosen samples, best first (``index`` into the unlabeled samples it ranked)."""

    index: np.ndarray  # (N,) int64
    sample_ids: list[str]
    categories: list[str]
    score: np.ndarray  # (N,) the weighted mean of the rank-normalised parts
    parts: dict[str, np.ndarray]  # part -> (N,) raw values (score.PARTS)
    mc: MCRows  # the mc artifact's rows of the chosen samples (their picture)


def take_rows(mc: MCRows, index: np.ndarray) -> MCRows:
    """The rows ``index`` of decoded ``mc`` rows, in that order."""
    pick = np.asarray(index, dtype=np.int64)
    return MCRows(*(None if f is None else [f[i] for i in pick] if isinstance(f, list)
                    else f[pick] for f in mc))


def check_count(count: int, available: int, what: str) -> None:
    """``count`` must be in ``[1, available]``: one line naming the option otherwise."""
    if count <= 0:
        raise UserError(f"--count {count}: expected a positive number of images")
    if count > available:
        raise UserError(f"--count {count}: expected at most {available}, the {what}")


def score_parts(
    unlabeled: PreparedData, all_train: PreparedData, hulls: HullSet, mc: Path,
    filtered: Path, targets: Path,
) -> tuple[dict[str, np.ndarray], list[np.ndarray], dict[str, CategoryPoses], MCRows]:
    """Every part of :mod:`pipeline.suggest.score` for each sample of ``unlabeled`` (in its
    order), their pose features, their :func:`~pipeline.suggest.score.category_poses` and the
    decoded ``mc`` rows, from one recursion's three
    artifacts (each read once)."""
    mc_rows = read_mc(mc, unlabeled, hulls)
    kept = read_filtered(filtered, unlabeled, maps=("pseudo_labels",))
    searched = read_targets(targets, unlabeled, hulls)
    has_target = [c >= 0 for c in searched.chosen_candidate]
    labeled = Counter(c for c, lab in zip(all_train.categories, all_train.is_labeled,
                                          strict=True) if lab)
    counts = {c: labeled.get(c, 0) for c in dict.fromkeys(all_train.categories)}
    features = pose_features(mc_rows.keypoints_3d)
    groups = category_poses(features, unlabeled.categories)
    parts = {
        "uncertain": uncertain_share(mc_rows.labels, mc_rows.certain),
        "rejected": rejected_share(mc_rows.labels, mc_rows.certain, kept.pseudo_labels),
        "disagreement": target_disagreement(mc_rows.keypoints_2d, searched.targets, has_target,
                                            unlabeled.images.shape[1]),
        "scarcity": scarcity(unlabeled.categories, counts),
        "typical": typicality(features, unlabeled.categories, groups),
    }
    return parts, features, groups, mc_rows


def suggest(
    train: PreparedData, hulls: HullSet, mc: Path, filtered: Path, targets: Path, count: int,
    weights: dict[str, float] | None = None, diversity: float = 0.5, per_category: bool = False,
) -> Suggestion:
    """The ``count`` unlabeled samples of ``train`` most worth labeling by one recursion's
    ``mc``, ``filtered`` and ``targets`` artifacts, best first, diverse in pose (see
    :mod:`pipeline.suggest.score`). ``weights`` (part -> weight, default
    :data:`DEFAULT_WEIGHTS`) picks the parts: 0 drops one; ``per_category`` gives each category
    an equal share of the ``count``. Deterministic: the same artifacts give the same choice."""
    weights = dict(DEFAULT_WEIGHTS if weights is None else weights)
    unknown = sorted(set(weights) - set(PARTS))
    if unknown:
        raise UserError(f"score weights: unknown part {', '.join(unknown)} (known: "
                        f"{', '.join(PARTS)})")
    unlabeled = train.subset(~train.is_labeled)
    check_count(count, len(unlabeled), "unlabeled samples of the training split")
    parts, features, groups, mc_rows = score_parts(unlabeled, train, hulls, mc, filtered,
                                                   targets)
    score = combine(parts, weights)
    index = choose(score, features, unlabeled.categories, count, diversity, per_category,
                   groups)
    return Suggestion(
        index, [unlabeled.sample_ids[i] for i in index],
        [unlabeled.categories[i] for i in index], score[index],
        {name: values[index] for name, values in parts.items()}, take_rows(mc_rows, index),
    )


def random_choice(train: PreparedData, count: int, seed: int) -> list[str]:
    """``count`` of ``train``'s unlabeled sample ids drawn uniformly without replacement
    (the benchmark's "more labels, not better chosen" arm), in the order drawn."""
    unlabeled = [s for s, lab in zip(train.sample_ids, train.is_labeled, strict=True) if not lab]
    check_count(count, len(unlabeled), "unlabeled samples of the training split")
    picks = np.random.default_rng([seed, 4391]).choice(len(unlabeled), count, replace=False)
    return [unlabeled[i] for i in picks]
