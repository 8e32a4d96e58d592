"""MC-dropout inference of the unlabeled samples: the rows of the ``mc`` artifact.

:func:`mc_inference` runs :func:`pipeline.train.engine.mc_predict` on shard ``I`` of ``N`` of
the samples and converts its global, normalised predictions to the artifact's category-local
pixel keypoints (:class:`pipeline.pseudo.io.MCRows`). The samples sorted by ``sample_id`` form
fixed batches of ``batch_size``; batch ``g`` belongs to shard ``g mod N`` and its dropout masks
are seeded from ``(seed, g)`` (:func:`pipeline.train.engine.mc_batch_seed`), so a sample's rows
do not depend on the shard count. One process is shard 0 of 1.
"""

from __future__ import annotations

import numpy as np

from pipeline.data.prepared import PreparedData
from pipeline.hulls import HullSet
from pipeline.nets import PPHNet
from pipeline.ops.coords import points3d_to_pixels, to_pixels
from pipeline.pseudo.io import MCRows
from pipeline.runtime.distributed import shard_positions
from pipeline.train.engine import mc_predict
from pipeline.train.trainset import class_masks


def recursion_alpha(alpha: float, decay: float, depth: int) -> float:
    """The Welch level of the ``depth``-th recursion (1 for the first): ``alpha * decay **
    (depth - 1)``, so a ``decay`` below 1 asks for more evidence as the models grow confident
    (1 keeps the paper's fixed level). Raises ``ValueError`` naming the bad argument."""
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"infer.alpha: expected a level in (0, 1), got {alpha!r}")
    if not 0.0 < decay <= 1.0:
        raise ValueError(f"infer.alpha_decay: expected a factor in (0, 1], got {decay!r}")
    if depth < 1:
        raise ValueError(f"recursion depth: expected 1 or more, got {depth!r}")
    return alpha * decay ** (depth - 1)


def mc_inference(
    model: PPHNet,
    data: PreparedData,
    hulls: HullSet,
    n_dropout: int,
    alpha: float,
    batch_size: int,
    seed: int,
    device: str = "cpu",
    progress: bool = True,
    shard_index: int = 0,
    shard_count: int = 1,
) -> MCRows:
    """The ``mc`` rows of shard ``shard_index`` of ``shard_count`` of ``data`` (in sample_id
    order): ``n_dropout`` segmentation passes per image, certain where Welch ``p < alpha``."""
    mine = data.subset(shard_positions(data.sample_ids, shard_index, shard_count, batch_size))
    n_batches = -(-len(mine) // batch_size)
    predictions = mc_predict(
        model,
        mine.images,
        class_masks(mine, hulls),
        n_dropout,
        alpha,
        batch_size,
        device,
        progress,
        seed=seed,
        batch_index=list(range(shard_index, shard_index + shard_count * n_batches, shard_count)),
    )
    size = data.images.shape[1]
    keypoints_2d = to_pixels(predictions.keypoints_2d, size)
    keypoints_3d = points3d_to_pixels(predictions.keypoints_3d, size)
    slices = [hulls.keypoint_slice(category) for category in mine.categories]
    return MCRows(
        mine.sample_ids,
        mine.categories,
        [keypoints_2d[i, own].astype(np.float32) for i, own in enumerate(slices)],
        [keypoints_3d[i, own].astype(np.float32) for i, own in enumerate(slices)],
        predictions.labels,
        predictions.certain,
        predictions.p_value,
        predictions.mean_prob,
    )
