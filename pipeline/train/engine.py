"""Training and prediction loops (DETR's ``engine.py`` role): no config reading, no file I/O.

Training set-up (paper sec. 4.3): recursion 0 trains on labeled samples only; later recursions
put **both kinds of sample in every batch**, ``round(batch_size * unlabeled_fraction)``
unlabeled ones with their pseudo-labels. An epoch is one pass over all training samples used
(labeled + unlabeled); each pool is reshuffled whenever it is exhausted. The batch order of
epoch ``e`` and every random draw inside it (dropout, lifter augmentation) derive from
``(seed, e)`` only, so a run resumed from the checkpoint of epoch ``e - 1`` continues exactly as
an uninterrupted one would.

Data parallel: under a process group of ``world_size > 1`` :func:`train` wraps the model in
DistributedDataParallel, each rank trains on ``batch[rank::world_size]`` of the same global
batches and the logged losses are averaged over the ranks (:mod:`pipeline.runtime.distributed`,
docs/scaling.md). :func:`mc_predict` given a seed seeds each batch from ``(seed, global batch
number)``, so its result does not depend on which process runs which batch.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np
import torch
from tqdm import tqdm

from pipeline.nets import PPHNet
from pipeline.nets.inference import image_tensor
from pipeline.train.losses import Criterion, LossWeights, Targets, check_finite, weighted_total
from pipeline.train.optim import PortableAdamW


class TrainSet(NamedTuple):
    """Everything a training run sees, global keypoints (``K``), all numpy.

    ``target_2d`` holds ground truth for labeled samples and pseudo-targets for unlabeled
    ones, in normalised coordinates; ``segmentation`` holds ground-truth planar maps or
    pseudo-labels (255 = uncertain, ignored).
    """

    images: np.ndarray  # (N, H, W, 3) uint8
    class_mask: np.ndarray  # (N, K) bool
    target_2d: np.ndarray  # (N, K, 2) float32 normalised
    target_mask: np.ndarray  # (N, K) bool
    is_labeled: np.ndarray  # (N,) bool
    segmentation: np.ndarray  # (N, H, W) uint8

    def __len__(self) -> int:
        return len(self.is_labeled)


@dataclass(frozen=True)
class TrainArgs:
    """One training run's settings (built from the ``train`` config section by pph.build; no
    defaults: params.yaml holds them)."""

    epochs: int
    batch_size: int
    unlabeled_fraction: float
    lr: float
    weight_decay: float
    lr_decay_epochs: tuple[int, ...]
    lr_schedule: str  # "constant" (lr_decay_epochs apply) or "cosine" (to 0 over the epochs)
    steps_per_epoch: int  # 0: one pass over all samples used
    weights: LossWeights
    w_unlabeled: float
    balance_unlabeled_seg: bool  # losses.Criterion: background and planes weigh the same
    seed: int
    device: str
    amp: bool
    sync_batchnorm: bool  # distributed CUDA runs only (pipeline.runtime.distributed)


def epoch_batches(
    is_labeled: np.ndarray,
    batch_size: int,
    unlabeled_fraction: float,
    seed: int,
    epoch: int,
    steps: int = 0,
) -> list[np.ndarray]:
    """Index batches of one epoch (``steps`` of them, or one pass when 0); every batch mixes
    both kinds when both exist."""
    rng = np.random.default_rng([seed, epoch, 7919])
    labeled, unlabeled = np.flatnonzero(is_labeled), np.flatnonzero(~is_labeled)
    n_samples = len(labeled) + len(unlabeled)
    if n_samples == 0:
        return []
    n_batches = steps if steps > 0 else math.ceil(n_samples / batch_size)
    if len(labeled) and len(unlabeled):
        n_unl = min(max(1, round(batch_size * unlabeled_fraction)), batch_size - 1)
    else:
        n_unl = batch_size if len(unlabeled) else 0
    n_lab = batch_size - n_unl  # labeled samples per batch

    def stream(pool: np.ndarray, count: int) -> np.ndarray:
        if count == 0 or len(pool) == 0:
            return np.empty(0, np.int64)
        reps = math.ceil(count / len(pool))
        return np.concatenate([rng.permutation(pool) for _ in range(reps)])[:count]

    lab_stream = stream(labeled, n_lab * n_batches)
    unl_stream = stream(unlabeled, n_unl * n_batches)
    batches = []
    for b in range(n_batches):
        parts = [lab_stream[b * n_lab : (b + 1) * n_lab], unl_stream[b * n_unl : (b + 1) * n_unl]]
        batches.append(np.concatenate(parts))
    return batches


def to_tensors(
    data: TrainSet, index: np.ndarray, device: torch.device
) -> tuple[torch.Tensor, Targets]:
    """Images ``(B, 3, H, W)`` float in [0, 1] and :class:`Targets` for ``index``."""
    images = image_tensor(data.images[index], device)
    seg = torch.from_numpy(data.segmentation[index].astype(np.int64)).to(device)
    targets = Targets(
        keypoints_2d=torch.from_numpy(data.target_2d[index]).to(device),
        target_mask=torch.from_numpy(data.target_mask[index]).to(device),
        is_labeled=torch.from_numpy(data.is_labeled[index]).to(device),
        segmentation=seg,
        class_mask=torch.from_numpy(data.class_mask[index]).to(device),
    )
    return images, targets


def scale_unlabeled(terms: dict[str, torch.Tensor], w_unlabeled: float) -> dict[str, torch.Tensor]:
    """The loss terms with every ``*_unlabeled`` one multiplied by ``w_unlabeled``."""
    return {k: v * w_unlabeled if k.endswith("_unlabeled") else v for k, v in terms.items()}


LR_SCHEDULES = ("constant", "cosine")


def lr_at(args: TrainArgs, epoch: int) -> float:
    """The learning rate of ``epoch`` (0-based): ``args.lr`` times 0.1 per decay epoch reached
    (``constant``), or ``lr * (1 + cos(pi * epoch / epochs)) / 2``, from ``lr`` at the first
    epoch down towards 0 at the last (``cosine``, times 0.1 per decay epoch as well)."""
    if args.lr_schedule not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule {args.lr_schedule!r}: expected one of {LR_SCHEDULES}")
    lr = args.lr * 0.1 ** sum(epoch >= e for e in args.lr_decay_epochs)
    if args.lr_schedule == "cosine":
        lr *= 0.5 * (1.0 + math.cos(math.pi * epoch / max(args.epochs, 1)))
    return lr


def make_optimizer(model: PPHNet, args: TrainArgs) -> PortableAdamW:
    """AdamW over the trainable parameters (a frozen backbone's are left out).

    :class:`~pipeline.train.optim.PortableAdamW`: torch's update with a root whose bits do not
    depend on the CPU vendor (docs/numerics.md).
    """
    params = [p for p in model.parameters() if p.requires_grad]
    return PortableAdamW(params, lr=args.lr, weight_decay=args.weight_decay)


EpochCallback = Callable[[int, dict[str, float]], None]


class StepTargets(Protocol):
    """Targets computed inside training steps (:class:`pipeline.train.online.OnlineSearch`)."""

    def due(self, epoch: int, step: int) -> bool:
        """Whether step ``step`` of epoch ``epoch`` computes targets."""
        ...

    def apply(
        self,
        targets: Targets,
        rows: np.ndarray,
        keypoints_2d: torch.Tensor,
        keypoints_3d: torch.Tensor,
        epoch: int,
        step: int,
    ) -> Targets:
        """The batch's targets given the step's predictions for training-set ``rows``."""
        ...


def train(
    model: PPHNet,
    data: TrainSet,
    args: TrainArgs,
    optimizer: PortableAdamW,
    start_epoch: int = 0,
    on_epoch_end: EpochCallback | None = None,
    progress: bool = True,
    online: StepTargets | None = None,
) -> list[dict[str, float]]:
    """Train ``model`` in place from ``start_epoch`` to ``args.epochs``; returns epoch logs.

    ``online`` (recursions r > 0): the steps it is due at take their pseudo-labeled samples'
    2D targets from a search around the step's own predictions
    (:mod:`pipeline.train.online`).

    ``on_epoch_end(epoch, log)`` runs after each epoch (checkpointing, curves) on every rank;
    under a process group the caller writes files on rank 0 only. A non-finite loss stops with
    :class:`FloatingPointError` naming the term (torchrun then stops the other ranks).
    """
    from pipeline.runtime import distributed

    device = torch.device(args.device)
    criterion = Criterion(balance_unlabeled_seg=args.balance_unlabeled_seg)
    use_amp = args.amp and device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    rank, world = distributed.rank_and_world()
    if world > 1 and args.batch_size % world:
        raise ValueError(
            f"train.batch_size {args.batch_size} is the global batch; it must be a multiple "
            f"of the world size {world}"
        )
    net = model
    if world > 1:
        net = distributed.wrap_ddp(model, args.device, args.sync_batchnorm)
    logs = []
    for epoch in range(start_epoch, args.epochs):
        for group in optimizer.param_groups:
            group["lr"] = lr_at(args, epoch)
        torch.manual_seed(args.seed * 100003 + epoch + distributed.RANK_SEED_STRIDE * rank)
        net.train()
        batches = epoch_batches(
            data.is_labeled,
            args.batch_size,
            args.unlabeled_fraction,
            args.seed,
            epoch,
            args.steps_per_epoch,
        )
        sums: dict[str, float] = {}
        bar = tqdm(
            batches,
            desc=f"epoch {epoch + 1}/{args.epochs}",
            disable=not progress or rank != 0,
            leave=False,
        )
        for step, index in enumerate(bar):
            rows = distributed.local_slice(index, rank, world)
            images, targets = to_tensors(data, rows, device)
            with torch.autocast(device.type, enabled=use_amp):
                outputs = net(images, targets.class_mask)
                if online is not None and online.due(epoch, step):
                    targets = online.apply(
                        targets, rows, outputs.keypoints_2d, outputs.keypoints_3d, epoch, step
                    )
                terms = scale_unlabeled(criterion(outputs, targets), args.w_unlabeled)
            check_finite(terms)
            total = weighted_total(terms, args.weights)
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(total).backward()
            scaler.step(optimizer)
            scaler.update()
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            sums["loss_total"] = sums.get("loss_total", 0.0) + float(total.detach())
            bar.set_postfix({k.replace("loss_", ""): f"{v:.3f}" for k, v in terms.items()})
        log = {"epoch": epoch + 1, "lr": lr_at(args, epoch)}
        means = {k: v / max(len(batches), 1) for k, v in sums.items()}
        log |= distributed.mean_over_ranks(means) if world > 1 else means
        logs.append(log)
        if on_epoch_end is not None:
            on_epoch_end(epoch, log)
    return logs
