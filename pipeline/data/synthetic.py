"""Prepared records from the procedural generator (the embedded default dataset)."""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from pipeline.data.prepared import CategoryRecords
from pipeline.data.split import category_rng, choose_labeled
from pipeline.hulls import HullSet
from pipeline.synth import SynthConfig, generate


def synthetic_records(
    hulls: HullSet,
    split: str,
    n_per_category: int,
    seed: int,
    config: SynthConfig,
    labeled_fraction: float | None = None,
    progress: bool = True,
) -> list[CategoryRecords]:
    """Generate ``n_per_category`` samples of every category of ``hulls`` for ``split``.

    Train samples get ``is_labeled`` from :func:`choose_labeled`; test samples are all
    labeled (their labels are used for evaluation only). Each (split, category) draws from its
    own seeded stream, so adding a category does not change the others.
    """
    records = []
    with tqdm(hulls.category_names, desc=f"generate {split}", disable=not progress) as bar:
        for category in bar:
            records.append(
                _category(hulls, category, split, n_per_category, seed, config, labeled_fraction)
            )
    return records


def _category(
    hulls: HullSet,
    category: str,
    split: str,
    n: int,
    seed: int,
    config: SynthConfig,
    labeled_fraction: float | None,
) -> CategoryRecords:
    rng = category_rng(seed, "synthetic", split, category)
    samples = generate(hulls, category, n, rng, config)
    labeled = (
        choose_labeled(n, labeled_fraction, seed, category)
        if labeled_fraction is not None
        else np.ones(n, dtype=bool)
    )
    return CategoryRecords(
        sample_ids=[f"{split}/{category}/{i:05d}" for i in range(n)],
        category=category,
        split=split,
        is_labeled=labeled,
        images=samples.images,
        keypoints_2d=samples.keypoints_2d,
        visibility=samples.visibility,
        defined=np.ones(samples.visibility.shape, dtype=bool),
        keypoints_3d=samples.keypoints_3d,
        segmentation=samples.segmentation,
        pixel_scale=np.ones(n, dtype=np.float32),
    )
