"""Eval-mode forward passes of a :class:`~pipeline.nets.PPHNet` over uint8 images.

:func:`forward_batches` is the one batched loop: ``evaluate`` (:func:`predict`), ``infer``
(:func:`pipeline.pseudo.inference.mc_predict`) and ``pph predict`` (:mod:`pipeline.predict`) run
their images through it, batch ``j`` being ``images[j * batch_size : (j + 1) * batch_size]``.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import NamedTuple

import numpy as np
import torch
from tqdm import tqdm

from pipeline.nets.model import PPHNet


def image_tensor(images: np.ndarray, device: torch.device) -> torch.Tensor:
    """``(B, H, W, 3)`` uint8 images as a ``(B, 3, H, W)`` float tensor in [0, 1] on ``device``."""
    return torch.from_numpy(images).to(device).permute(0, 3, 1, 2).float() / 255.0


class Batch(NamedTuple):
    """Batch number ``index`` of :func:`forward_batches`: its rows and tensors on the device."""

    index: int
    rows: slice
    images: torch.Tensor  # (B, 3, H, W) float in [0, 1]
    class_mask: torch.Tensor  # (B, K) bool


def forward_batches(
    images: np.ndarray,
    class_mask: np.ndarray,
    batch_size: int,
    device: str | torch.device = "cpu",
    progress: bool = True,
    desc: str = "predict",
) -> Iterator[Batch]:
    """The batches of ``images (N, H, W, 3)`` uint8 and their ``class_mask (N, K)``, in order,
    as tensors on ``device`` (a progress bar over batches unless ``progress`` is False)."""
    torch_device = torch.device(device)
    starts = range(0, len(images), batch_size)
    for j, start in enumerate(tqdm(starts, desc=desc, disable=not progress, leave=False)):
        rows = slice(start, start + batch_size)
        yield Batch(j, rows, image_tensor(images[rows], torch_device),
                    torch.from_numpy(class_mask[rows]).to(torch_device))


class Predictions(NamedTuple):
    """Model outputs on a set of images, numpy, normalised units (see :mod:`pipeline.nets`)."""

    keypoints_2d: np.ndarray  # (N, K, 2)
    keypoints_3d: np.ndarray  # (N, K, 3) camera frame
    canonical_3d: np.ndarray  # (N, K, 3) the lifter's canonical shape
    segmentation: np.ndarray | None  # (N, H, W) uint8 argmax labels, or None without T_S


@torch.no_grad()
def predict(
    model: PPHNet,
    images: np.ndarray,
    class_mask: np.ndarray,
    batch_size: int,
    device: str = "cpu",
    progress: bool = True,
    desc: str = "predict",
) -> Predictions:
    """Deterministic (eval-mode) predictions for ``images (N, H, W, 3)`` uint8; ``model`` is on
    ``device`` already."""
    model.eval()
    parts: dict[str, list[np.ndarray]] = {k: [] for k in Predictions._fields}
    for batch in forward_batches(images, class_mask, batch_size, device, progress, desc):
        outputs = model(batch.images, batch.class_mask)
        parts["keypoints_2d"].append(outputs.keypoints_2d.float().cpu().numpy())
        parts["keypoints_3d"].append(outputs.keypoints_3d.float().cpu().numpy())
        parts["canonical_3d"].append(outputs.canonical_shape.float().cpu().numpy())
        if outputs.segmentation_logits is not None:
            labels = outputs.segmentation_logits.argmax(1).to(torch.uint8)
            parts["segmentation"].append(labels.cpu().numpy())
    k, size = class_mask.shape[1], images.shape[1]

    def joined(name: str, empty: tuple[int, ...], dtype: type) -> np.ndarray:
        return np.concatenate(parts[name]) if parts[name] else np.zeros(empty, dtype)

    return Predictions(
        joined("keypoints_2d", (0, k, 2), np.float32),
        joined("keypoints_3d", (0, k, 3), np.float32),
        joined("canonical_3d", (0, k, 3), np.float32),
        joined("segmentation", (0, size, size), np.uint8) if model.segmentation is not None
        else None,
    )
