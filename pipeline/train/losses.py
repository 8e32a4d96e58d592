"""Training losses of PPH (paper Sec. 4.3), separate from the model (DETR style).

:class:`Criterion` maps ``(PPHOutputs, Targets)`` to a dict of **unweighted** named terms;
:func:`weighted_total` applies :class:`LossWeights` from the config; :func:`check_finite` stops
training with a message naming the bad term.

Conventions: keypoints are row vectors ``(B, K, 2)`` in normalised image coordinates [0, 1] with
``(B, K)`` bool masks (K global keypoints; ``class_mask`` marks the sample's category).
Segmentation targets are ``(B, H, W)`` long, 0 = background, 1..P planes, 255 = ignore.

Terms (every masked mean divides by the number of selected items in the whole batch, clamped at 1,
so a term over an empty subset is exactly 0 and stays in the graph):

* ``loss_2d_labeled`` / ``loss_2d_unlabeled``: L1 distance ``|dx| + |dy|`` between the predicted
  and target 2D keypoints, averaged over ``target_mask`` keypoints of labeled (ground truth) /
  unlabeled (pseudo-targets) samples.
* ``loss_seg_labeled`` / ``loss_seg_unlabeled``: pixel-wise cross-entropy averaged over the
  non-ignored pixels of labeled / unlabeled samples (for unlabeled samples only "certain" pixels
  carry a label; the rest are 255). Zero when the model has no segmentation branch or the targets
  carry no segmentation. With ``balance_unlabeled_seg`` the unlabeled term is instead the mean of
  two means, over the certain background pixels and over the certain plane pixels (each half
  of the term; a class group with no certain pixel leaves the other's mean alone): certain
  pseudo-labels are mostly background, and their plain mean teaches the segmentation to shrink
  the object (reports/benchmark_notes.md).
* ``loss_reproj``: C3DPO's pseudo-Huber ``(sqrt(1 + d^2 / s^2 + 1e-4) - 1) * s`` of the 2D
  distance between the predicted 2D keypoints and the projection of the predicted 3D keypoints,
  averaged over the class-masked keypoints of all samples (C3DPO's ``kp_total_count``). The
  gradient reaches both sides (paper: ``L_H(Y, Pi X)``).
* ``loss_canon``: C3DPO's canonicalization loss, the same pseudo-Huber between psi's
  reconstructions and the canonical shape, averaged per sample over class-masked keypoints, then
  over samples and rotations (C3DPO's normalisation). Zero if the model returned none (eval mode).

Huber scale ``s``: C3DPO uses s = 0.01 on pixel coordinates multiplied by 0.01, i.e. one pixel of
a PASCAL image; our coordinates are normalised to the object crop (objects span ~100-300 PASCAL
pixels), so the default s = 0.01 of the crop is 1-3 such pixels. The same ``s`` applies to the
canonicalization loss (3D, same normalised units).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from pipeline import UNCERTAIN
from pipeline.nets.model import PPHOutputs
from pipeline.ops import portable

# Which weight of LossWeights multiplies which term.
TERM_WEIGHTS = {
    "loss_2d_labeled": "w_2d",
    "loss_2d_unlabeled": "w_2d",
    "loss_seg_labeled": "w_seg",
    "loss_seg_unlabeled": "w_seg",
    "loss_reproj": "w_reproj",
    "loss_canon": "w_canon",
}


class Targets(NamedTuple):
    """Training targets for a batch.

    Attributes:
        keypoints_2d: ``(B, K, 2)`` normalised targets (ground truth or pseudo-targets); values
            outside ``target_mask`` are ignored (may be NaN).
        target_mask: ``(B, K)`` bool, keypoints with a target.
        is_labeled: ``(B,)`` bool, ground-truth (True) or pseudo-label (False) sample.
        segmentation: ``(B, H, W)`` long labels in ``[0, S)`` or 255 (ignore), or None.
        class_mask: ``(B, K)`` bool, the sample's category keypoints.
    """

    keypoints_2d: Tensor
    target_mask: Tensor
    is_labeled: Tensor
    segmentation: Tensor | None
    class_mask: Tensor


@dataclass(frozen=True)
class LossWeights:
    """Weights of the loss terms (labeled and unlabeled terms share a weight).

    The fields are ``params.yaml``'s ``train.w_*`` of the same names; the defaults (1.0, an
    unweighted sum) are params.yaml's values, and tests/test_config.py keeps them equal.
    """

    w_2d: float = 1.0
    w_seg: float = 1.0
    w_reproj: float = 1.0
    w_canon: float = 1.0


def pseudo_huber(dist_sq: Tensor, scale: float) -> Tensor:
    """C3DPO's robust loss of squared distances: ``(sqrt(1 + d2 / s^2 + 1e-4) - 1) * s``.

    Args:
        dist_sq: ``(...)`` squared distances.
        scale: ``s`` (same units as the distances).

    Returns:
        ``(...)`` losses (~ ``d2 / (2 s)`` for ``d << s``, ~ ``d`` for ``d >> s``).
    """
    inside = (1.0 + dist_sq.clamp_min(0.0) / (scale * scale)).clamp_min(0.0) + 1e-4
    return (portable.sqrt(inside) - 1.0) * scale


def masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Mean of ``values`` over ``mask`` (same shape), 0 for an empty mask; NaN-safe outside it."""
    total = torch.where(mask, values, torch.zeros_like(values)).sum()
    return total / mask.sum().clamp_min(1).to(values.dtype)


def _check_targets(outputs: PPHOutputs, targets: Targets) -> None:
    b, k, _ = outputs.keypoints_2d.shape
    for name in ("keypoints_2d", "target_mask", "class_mask"):
        value = getattr(targets, name)
        expected = (b, k, 2) if name == "keypoints_2d" else (b, k)
        if tuple(value.shape) != expected:
            raise ValueError(f"Targets.{name}: expected shape {expected}, got {tuple(value.shape)}")
    for name in ("target_mask", "class_mask", "is_labeled"):
        if getattr(targets, name).dtype != torch.bool:
            raise ValueError(f"Targets.{name}: expected a bool tensor")
    if tuple(targets.is_labeled.shape) != (b,):
        raise ValueError(f"Targets.is_labeled: expected shape ({b},)")


class Criterion:
    """Computes the named loss terms (see the module docstring).

    Args:
        huber_scale: ``s`` of the pseudo-Huber in normalised units (default 0.01).
        balance_unlabeled_seg: weigh background and planes equally in ``loss_seg_unlabeled``
            (:meth:`loss_seg_balanced`).
    """

    def __init__(self, huber_scale: float = 0.01, balance_unlabeled_seg: bool = False):
        if huber_scale <= 0:
            raise ValueError(f"huber_scale must be > 0, got {huber_scale}")
        self.huber_scale = float(huber_scale)
        self.balance_unlabeled_seg = bool(balance_unlabeled_seg)

    def __call__(self, outputs: PPHOutputs, targets: Targets) -> dict[str, Tensor]:
        """Args:
            outputs: the model's :class:`PPHOutputs`.
            targets: :class:`Targets` for the same batch.

        Returns:
            ``{term name: scalar tensor}``, unweighted.
        """
        _check_targets(outputs, targets)
        terms: dict[str, Tensor] = {}
        labeled = targets.is_labeled[:, None]  # (B, 1)
        terms["loss_2d_labeled"] = self.loss_2d(outputs, targets, targets.target_mask & labeled)
        terms["loss_2d_unlabeled"] = self.loss_2d(outputs, targets, targets.target_mask & ~labeled)
        pixels = self.seg_pixel_losses(outputs, targets)
        for name, samples in (("labeled", targets.is_labeled), ("unlabeled", ~targets.is_labeled)):
            if pixels is None:
                terms[f"loss_seg_{name}"] = outputs.keypoints_2d.new_zeros(())
            elif name == "unlabeled" and self.balance_unlabeled_seg:
                terms[f"loss_seg_{name}"] = self.loss_seg_balanced(
                    pixels, targets.segmentation, samples)
            else:
                terms[f"loss_seg_{name}"] = self.loss_seg(pixels, targets.segmentation, samples)
        terms["loss_reproj"] = self.loss_reproj(outputs, targets)
        terms["loss_canon"] = self.loss_canon(outputs, targets)
        return terms

    def loss_2d(self, outputs: PPHOutputs, targets: Targets, mask: Tensor) -> Tensor:
        """L1 over ``mask (B, K)``, averaged over the selected keypoints."""
        target = torch.where(mask[..., None], targets.keypoints_2d, 0.0)  # NaN-free
        l1 = (outputs.keypoints_2d - target).abs().sum(-1)  # (B, K)
        return masked_mean(l1, mask)

    def seg_pixel_losses(self, outputs: PPHOutputs, targets: Targets) -> Tensor | None:
        """Per-pixel cross-entropy ``(B, H, W)`` of the whole batch (0 where ignored), or None.

        One call for the batch: selecting the labeled or unlabeled samples' full-resolution
        logits first would copy them, and their gradient would be scattered back, per term.
        """
        logits = outputs.segmentation_logits
        if logits is None or targets.segmentation is None:
            return None
        labels = targets.segmentation
        if labels.shape != (logits.shape[0], *logits.shape[2:]):
            raise ValueError(
                f"Targets.segmentation: expected shape {(logits.shape[0], *logits.shape[2:])}, "
                f"got {tuple(labels.shape)}"
            )
        num_classes = logits.shape[1]
        if bool(((labels < 0) | ((labels >= num_classes) & (labels != UNCERTAIN))).any()):
            raise ValueError(
                f"Targets.segmentation: labels must be in [0, {num_classes}) or {UNCERTAIN}"
            )
        # pixels as rows, classes as columns: a view of the decoder's channels-last logits
        rows = logits.permute(0, 2, 3, 1).reshape(-1, num_classes)
        losses = F.cross_entropy(
            rows, labels.reshape(-1).long(), ignore_index=UNCERTAIN, reduction="none"
        )
        return losses.view(labels.shape)

    def loss_seg(self, pixel_losses: Tensor, labels: Tensor, samples: Tensor) -> Tensor:
        """Cross-entropy averaged over the non-ignored pixels of ``samples (B,)``, from
        :meth:`seg_pixel_losses` and the batch's ``labels (B, H, W)``."""
        total = pixel_losses[samples].sum()  # (b, H, W) selected: small, no logits copied
        count = (labels[samples] != UNCERTAIN).sum().clamp_min(1)
        return total / count.to(total.dtype)

    def loss_seg_balanced(self, pixel_losses: Tensor, labels: Tensor, samples: Tensor) -> Tensor:
        """Cross-entropy of ``samples (B,)`` as the mean of its mean over the background
        pixels (label 0) and its mean over the plane pixels (labels 1..P), ignored pixels
        left out; a group without pixels drops out (then the other group's mean; 0 for none)."""
        losses, chosen = pixel_losses[samples], labels[samples]
        background = chosen == 0
        planes = ~background & (chosen != UNCERTAIN)
        # ignored pixels carry a zero loss, so the plane sum is the total minus the background's
        total, bg_total = losses.sum(), torch.where(background, losses, 0.0).sum()
        counts = torch.stack((background.sum(), planes.sum())).to(losses.dtype)
        means = torch.stack((bg_total, total - bg_total)) / counts.clamp_min(1)
        present = (counts > 0).to(losses.dtype)  # no host sync: a tensor, not a Python branch
        return (means * present).sum() / present.sum().clamp_min(1)

    def loss_reproj(self, outputs: PPHOutputs, targets: Targets) -> Tensor:
        """Pseudo-Huber between ``keypoints_2d`` and ``reprojected_2d`` over the class mask."""
        dist_sq = (outputs.keypoints_2d - outputs.reprojected_2d).square().sum(-1)  # (B, K)
        return masked_mean(pseudo_huber(dist_sq, self.huber_scale), targets.class_mask)

    def loss_canon(self, outputs: PPHOutputs, targets: Targets) -> Tensor:
        """C3DPO's canonicalization loss; 0 if ``canonical_reconstructed`` is None."""
        reconstructed = outputs.canonical_reconstructed  # (N_c, B, K, 3)
        if reconstructed is None:
            return outputs.keypoints_2d.new_zeros(())
        dist_sq = (reconstructed - outputs.canonical_shape[None]).square().sum(-1)  # (N_c, B, K)
        loss = pseudo_huber(dist_sq, self.huber_scale)
        mask = targets.class_mask[None].expand_as(loss)  # (N_c, B, K)
        per_sample = torch.where(mask, loss, torch.zeros_like(loss)).sum(-1)
        per_sample = per_sample / mask.sum(-1).clamp_min(1).to(loss.dtype)  # (N_c, B)
        return per_sample.mean()


def weighted_total(terms: dict[str, Tensor], weights: LossWeights) -> Tensor:
    """Sum of the terms times their weights (:data:`TERM_WEIGHTS`).

    Args:
        terms: named scalar terms from :class:`Criterion`.
        weights: :class:`LossWeights`.

    Returns:
        scalar total loss.
    """
    unknown = sorted(set(terms) - set(TERM_WEIGHTS))
    if unknown:
        raise KeyError(f"unknown loss terms {unknown}; known: {sorted(TERM_WEIGHTS)}")
    if not terms:
        raise ValueError("weighted_total needs at least one term")
    return sum(getattr(weights, TERM_WEIGHTS[name]) * value for name, value in terms.items())


def check_finite(terms: dict[str, Tensor]) -> None:
    """Raise ``FloatingPointError`` naming the first non-finite term (NaN or inf)."""
    for name, value in terms.items():
        if not bool(torch.isfinite(value).all()):
            raise FloatingPointError(
                f"loss term {name!r} is not finite ({value.detach().cpu().tolist()}); "
                "stopping training"
            )
