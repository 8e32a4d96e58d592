"""Online pseudo-target search: the exploration-exploitation search run inside training steps.

The paper (sec. 4.2) searches at every training step around the network's current 2D
predictions, so a pseudo-labeled sample's target follows the model as it learns. The
``search`` stage still writes the initial, versioned targets (an offline search around the
previous model's MC predictions). With :class:`OnlineSearch`, a training step ``s`` of an
epoch ``e >= start_epoch`` with ``s % every == 0`` replaces the 2D targets of its
pseudo-labeled samples by one search round (eqs. 6-8,
:func:`pipeline.pseudo.search.search_pseudo_targets`) around that step's own predictions
(detached), against the samples' filtered search labels (``L_E`` before plane agreement, as
the offline search uses), with the depths of the step's lifted 3D keypoints in the filtered
direction (``+1`` predicted, ``-1`` reversed). The other steps, and the epochs before
``start_epoch``, use the offline targets. Nothing carries over from one step to the next, so
a resumed run equals an uninterrupted one.

The paper's recursions continue training the previous model, whose predictions are already
sound. A recursion trained from scratch (``train.fresh_start_each_recursion``) predicts noise
at first, and a search around noise teaches nothing (measured: r1 test MPJPE 20.2 px against
15.2 with the offline targets); ``start_epoch`` lets such a run learn from the offline targets
first.

Noise: sample ``row`` of the training set at step ``s`` of epoch ``e`` draws its candidates'
offsets from ``np.random.default_rng([seed, e, s, row, _STREAM])``, so its target does not
depend on the batch it shares, on the rank that trains it or on the world size.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from pipeline.hulls import HullSet
from pipeline.ops.coords import to_normalised, to_pixels
from pipeline.pseudo.search import draw_noise, search_pseudo_targets
from pipeline.train.losses import Targets

_STREAM = 60013  # keeps the online noise streams apart from every other draw of the seed


@dataclass(frozen=True)
class OnlineSearchArgs:
    """Settings of the online search (the ``search`` section's, resolved by pph.build)."""

    every: int  # search at the steps s of an epoch with s % every == 0 (1: every step)
    start_epoch: int  # the first epoch (0-based) that searches; before it, offline targets
    n_candidates: int  # n_Q
    sigma: float  # noise std, normalised image coordinates
    seed: int
    threads: int = 1  # render threads (no byte depends on it)


class OnlineSetup(NamedTuple):
    """What a recursion's training run needs to search online: the settings, and the
    pseudo-labeled samples' search labels ``(N_U, H, W)`` uint8 and depth direction ``(N_U,)``
    in the order of the unlabeled samples (``pipeline.pseudo.io.read_filtered``)."""

    args: OnlineSearchArgs
    search_labels: np.ndarray
    direction: np.ndarray


@dataclass
class OnlineStats:
    """What the online search did over a run: samples searched and keypoint targets moved."""

    samples: int = 0
    keypoints: int = 0
    moved: int = 0


class OnlineSearch:
    """Online targets for the pseudo-labeled rows of a recursion's training set.

    The training set holds ``first_unlabeled`` labeled rows, then one row per pseudo-labeled
    sample (:func:`pipeline.train.trainset.recursion_trainset`); ``categories``,
    ``search_labels`` ``(N_U, H, W)`` uint8 (255 uncertain) and ``direction`` ``(N_U,)`` are
    those rows' category names, search labels and chosen depth direction, in order.
    """

    def __init__(
        self,
        hulls: HullSet,
        first_unlabeled: int,
        categories: list[str],
        search_labels: np.ndarray,
        direction: np.ndarray,
        args: OnlineSearchArgs,
    ) -> None:
        n = len(categories)
        if search_labels.dtype != np.uint8 or search_labels.ndim != 3 or len(search_labels) != n:
            raise ValueError(
                f"OnlineSearch: search_labels must be uint8 (N_U={n}, H, W), got "
                f"{search_labels.dtype} {search_labels.shape}"
            )
        if search_labels.shape[1] != search_labels.shape[2]:
            raise ValueError(f"OnlineSearch: square images expected, got {search_labels.shape}")
        if np.asarray(direction).shape != (n,):
            raise ValueError(f"OnlineSearch: direction must have shape ({n},)")
        bad = args.every < 1 or args.start_epoch < 0 or args.n_candidates < 0
        if bad or not args.sigma >= 0 or args.threads < 1:
            raise ValueError(f"OnlineSearch: invalid settings {args}")
        unknown = sorted(set(categories) - set(hulls.category_names))
        if unknown:
            raise ValueError(f"OnlineSearch: categories not in the hull set: {unknown}")
        self.hulls = hulls
        self.first_unlabeled = int(first_unlabeled)
        self.categories = np.asarray(categories)
        self.search_labels = search_labels
        self.direction = np.asarray(direction, dtype=np.float64)
        self.args = args
        self.stats = OnlineStats()

    def due(self, epoch: int, step: int) -> bool:
        """Whether step ``step`` of epoch ``epoch`` (both 0-based) searches."""
        return epoch >= self.args.start_epoch and step % self.args.every == 0

    def _noise(self, rows: np.ndarray, n_kp: int, epoch: int, step: int, width: int) -> np.ndarray:
        parts = [
            draw_noise(
                np.random.default_rng([self.args.seed, epoch, step, int(row), _STREAM]),
                1,
                self.args.n_candidates,
                n_kp,
                self.args.sigma * width,
            )
            for row in rows
        ]
        return np.concatenate(parts)

    def apply(
        self,
        targets: Targets,
        rows: np.ndarray,
        keypoints_2d: torch.Tensor,
        keypoints_3d: torch.Tensor,
        epoch: int,
        step: int,
    ) -> Targets:
        """``targets`` of the batch ``rows`` (training-set rows) with the searched 2D targets of
        its pseudo-labeled samples whose predictions are finite; the rest as they were.

        ``keypoints_2d`` ``(B, K, 2)`` normalised and ``keypoints_3d`` ``(B, K, 3)`` are the
        step's predictions (global keypoints).
        """
        rows = np.asarray(rows)
        unl = np.flatnonzero(rows >= self.first_unlabeled)
        if len(unl) == 0:
            return targets
        width = self.search_labels.shape[2]
        kp2 = to_pixels(keypoints_2d.detach()[unl].double().cpu().numpy(), width)
        z = keypoints_3d.detach()[unl][..., 2].double().cpu().numpy()
        local_rows = rows[unl] - self.first_unlabeled
        new = targets.keypoints_2d.detach().clone()
        for category in np.unique(self.categories[local_rows]):
            own = self.hulls.keypoint_slice(str(category))
            pick = np.flatnonzero(self.categories[local_rows] == category)
            pred, depth = kp2[pick][:, own], z[pick][:, own]
            finite = np.isfinite(pred).all((1, 2)) & np.isfinite(depth).all(1)
            pick, pred, depth = pick[finite], pred[finite], depth[finite]
            if len(pick) == 0:
                continue
            sample = local_rows[pick]
            result = search_pseudo_targets(
                pred,
                self.direction[sample, None] * depth,
                self.search_labels[sample],
                self.hulls[str(category)].local_planes(),
                self.hulls.class_offset(str(category)),
                n_candidates=self.args.n_candidates,
                noise=self._noise(rows[unl][pick], pred.shape[1], epoch, step, width),
                threads=self.args.threads,
            )
            searched = torch.from_numpy(to_normalised(result.targets, width).astype(np.float32))
            new[torch.from_numpy(unl[pick])[:, None], torch.arange(own.start, own.stop)] = (
                searched.to(new.device, new.dtype)
            )
            self.stats.samples += len(pick)
            self.stats.keypoints += result.moved.size
            self.stats.moved += int(result.moved.sum())
        return targets._replace(keypoints_2d=new)


__all__ = ["OnlineSearch", "OnlineSearchArgs", "OnlineSetup", "OnlineStats"]
