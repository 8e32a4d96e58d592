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
