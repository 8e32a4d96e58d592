"""MC-dropout inference of the unlabeled samples: the rows of the ``mc`` artifact.

:func:`mc_predict` runs a model over a set of images with MC dropout in its segmentation branch
(:func:`pipeline.nets.inference.forward_batches`, the loop every prediction shares) and scores
each pixel's certainty (:func:`pipeline.pseudo.mc.mc_certainty`). :func:`mc_inference` runs it
on shard ``I`` of ``N`` of the samples and converts its global, normalised predictions to the
artifact's category-local pixel keypoints (:class:`pipeline.pseudo.io.MCRows`). The samples
sorted by ``sample_id`` form fixed batches of ``batch_size``; batch ``g`` belongs to shard
``g mod N`` and its dropout masks are seeded from ``(seed, g)`` (:func:`mc_batch_seed`), so a
sample's rows do not depend on the shard count. One process is shard 0 of 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch

from pipeline.data.prepared import PreparedData, class_masks
from pipeline.hulls import HullSet
from pipeline.nets import PPHNet
from pipeline.nets.inference import forward_batches
from pipeline.ops.coords import points3d_to_pixels, to_pixels
from pipeline.pseudo.io import MCRows
from pipeline.pseudo.mc import mc_certainty, mean_softmax
from pipeline.runtime.distributed import shard_positions


class MCPredictions(NamedTuple):
    """One deterministic pass of T_B, T_R, T_Y, T_X and N_D dropout passes of T_S."""

    keypoints_2d: np.ndarray  # (N, K, 2) normalised
    keypoints_3d: np.ndarray  # (N, K, 3) normalised units
    labels: np.ndarray  # (N, H, W) uint8, most probable class by mean softmax
    certain: np.ndarray  # (N, H, W) bool, Welch p < alpha
    p_value: np.ndarray  # (N, H, W) float32
    mean_prob: np.ndarray  # (N, H, W) float32


@torch.no_grad()
def mc_predict(
    model: PPHNet,
    images: np.ndarray,
    class_mask: np.ndarray,
    n_dropout: int,
    alpha: float,
    batch_size: int,
    device: str = "cpu",
    progress: bool = True,
    seed: int | None = None,
    batch_index: Sequence[int] | None = None,
) -> MCPredictions:
    """MC-dropout inference (paper sec. 4.1): backbone, transformer and lifter run **once**
    per image in eval mode; the segmentation branch runs ``n_dropout`` times with dropout on,
    all passes sharing one batched tensor (:meth:`PPHNet.segment_mc`).

    Batches are ``images[j * batch_size : (j + 1) * batch_size]``. Seeding: with ``seed``
    None the dropout masks come from torch's global generator as it stands; with a ``seed``
    the generator is re-seeded before batch ``j`` from :func:`mc_batch_seed` ``(seed,
    batch_index[j])`` (default ``batch_index[j] = j``), so a batch's masks depend on the seed
    and its global number only. A shard that runs global batches ``g0, g1, ...`` (whole, see
    :func:`pipeline.runtime.distributed.shard_positions`) passes their images and ``batch_index=[g0,
    g1, ...]`` and gets exactly the rows a single process computes for them.

    Resolution: T_S predicts at stride 4 and its full-resolution logits are a bilinear x4
    interpolation of those, so the per-pixel Welch test runs on the native stride-4 logits of
    the N_D passes (16x fewer pixels than the interpolated maps). The results are brought to
    image resolution by bilinear interpolation of the mean softmax (labels = its argmax) and of
    the p-values; a pixel is certain when its interpolated p-value is below ``alpha`` and its
    label equals the native label it lies in (so a certainty never refers to another class).
    """
    if len(images) == 0:  # e.g. a shard without batches
        n_keypoints, size = class_mask.shape[1], images.shape[1]
        empty = np.zeros((0, size, size), np.float32)
        return MCPredictions(
            np.zeros((0, n_keypoints, 2), np.float32),
            np.zeros((0, n_keypoints, 3), np.float32),
            empty.astype(np.uint8),
            empty.astype(bool),
            empty,
            empty,
        )
    model.eval()
    model.set_mc_dropout(True)
    chunks: dict[str, list] = {k: [] for k in MCPredictions._fields}
    size = images.shape[1]
    n_batches = -(-len(images) // batch_size)
    if batch_index is not None and len(batch_index) != n_batches:
        raise ValueError(
            f"mc_predict: batch_index has {len(batch_index)} entries for {n_batches} batches"
        )
    try:
        for batch in forward_batches(images, class_mask, batch_size, device, progress,
                                     "mc-dropout"):
            j = batch.index
            if seed is not None:
                torch.manual_seed(
                    mc_batch_seed(seed, j if batch_index is None else int(batch_index[j]))
                )
            feats = model.forward_features(batch.images)
            outputs = model.forward_heads(feats, batch.class_mask, with_segmentation=False)
            logits = model.segment_mc(feats, n_dropout, full_resolution=False)  # (N_D,B,S,h,w)
            passes = logits.transpose(0, 1).float().cpu()  # (B, N_D, S, h, w): native stride 4
            mean_prob = mean_softmax(passes)  # (B, S, h, w), for the test and the full maps
            mc = mc_certainty(passes, alpha, mean_prob=mean_prob)
            full_prob = torch.nn.functional.interpolate(
                mean_prob.float(), size=(size, size), mode="bilinear", align_corners=False
            )
            best, labels = full_prob.max(dim=1)  # (B, H, W)
            p_full = torch.nn.functional.interpolate(
                torch.from_numpy(mc.p_value)[:, None],
                size=(size, size),
                mode="bilinear",
                align_corners=False,
            )[:, 0]
            native = torch.from_numpy(mc.labels.astype(np.int64))[:, None].float()
            native = torch.nn.functional.interpolate(native, size=(size, size), mode="nearest")
            same = labels.cpu() == native[:, 0].long()
            chunks["keypoints_2d"].append(outputs.keypoints_2d.float().cpu().numpy())
            chunks["keypoints_3d"].append(outputs.keypoints_3d.float().cpu().numpy())
            chunks["labels"].append(labels.to(torch.uint8).cpu().numpy())
            chunks["certain"].append(((p_full < alpha) & same).numpy())
            chunks["p_value"].append(p_full.numpy().astype(np.float32))
            chunks["mean_prob"].append(best.cpu().numpy().astype(np.float32))
    finally:
        model.set_mc_dropout(False)
    return MCPredictions(*(np.concatenate(chunks[k]) for k in MCPredictions._fields))


def mc_batch_seed(seed: int, batch: int) -> int:
    """The torch seed of MC batch number ``batch`` (a 63-bit mix of ``(seed, batch)``)."""
    state = np.random.SeedSequence([int(seed), int(batch), 0x4D43]).generate_state(2, np.uint64)
    return int(state[0] >> np.uint64(1))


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
