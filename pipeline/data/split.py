"""The labeled subset, chosen per category by ``labeled_fraction`` and a seed.

Each category's samples are ranked by a random permutation drawn from ``(seed, category)``;
the first ``ceil(fraction * n)`` of them are labeled. The permutation does not depend on the
fraction, so the labeled subset of a smaller fraction is contained in that of a larger one.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

from pipeline.errors import UserError


def category_rng(seed: int, *names: str) -> np.random.Generator:
    """A generator seeded by ``seed`` and stable hashes of ``names`` (not Python's hash())."""
    return np.random.default_rng([seed, *(zlib.crc32(n.encode()) for n in names)])


def choose_labeled(n: int, fraction: float, seed: int, category: str) -> np.ndarray:
    """``(n,)`` bool: which of a category's ``n`` training samples carry labels."""
    if not 0.0 < fraction <= 1.0:
        raise UserError(f"data.labeled_fraction: expected a value in (0, 1], got {fraction}")
    order = category_rng(seed, "labeled", category).permutation(n)
    n_labeled = min(n, math.ceil(fraction * n - 1e-9))
    mask = np.zeros(n, dtype=bool)
    mask[order[:n_labeled]] = True
    return mask


def _category_rows(categories: list[str]) -> dict[str, np.ndarray]:
    """Each category's row indices, in order of appearance."""
    rows: dict[str, list[int]] = {}
    for i, name in enumerate(categories):
        rows.setdefault(name, []).append(i)
    return {name: np.asarray(index, dtype=np.int64) for name, index in rows.items()}


def relabel(categories: list[str], fraction: float, seed: int) -> np.ndarray:
    """``(N,)`` bool: the labeled subset at ``fraction`` of a training split whose samples
    have these ``categories``, each category's samples in the order prepare generated them.

    It is the mask that preparing with ``data.labeled_fraction = fraction`` gives, so one
    prepared split serves every fraction (the subsets are nested, :func:`choose_labeled`).
    """
    mask = np.zeros(len(categories), dtype=bool)
    for name, index in _category_rows(categories).items():
        mask[index] = choose_labeled(len(index), fraction, seed, name)
    return mask


def choose_validation(
    categories: list[str], is_labeled: np.ndarray, fraction: float, seed: int
) -> np.ndarray:
    """``(N,)`` bool: the labeled samples held out as a validation split.

    Per category, ``ceil(fraction * n_labeled)`` of its labeled samples, drawn from
    ``(seed, "validation", category)``; at least one is held out and at least one is left to
    train on. A category with a single labeled sample cannot be split:
    :class:`UserError`.
    """
    if not 0.0 < fraction < 1.0:
        raise UserError(f"validation fraction: expected a value in (0, 1), got {fraction}")
    is_labeled = np.asarray(is_labeled, dtype=bool)
    held = np.zeros(len(categories), dtype=bool)
    for name, index in _category_rows(categories).items():
        labeled = index[is_labeled[index]]
        if len(labeled) < 2:
            raise UserError(
                f"validation split: category {name!r} has {len(labeled)} labeled sample(s), "
                "expected at least 2 (one to train on, one to validate)"
            )
        n_val = min(len(labeled) - 1, max(1, math.ceil(fraction * len(labeled) - 1e-9)))
        order = category_rng(seed, "validation", name).permutation(len(labeled))
        held[labeled[order[:n_val]]] = True
    return held
