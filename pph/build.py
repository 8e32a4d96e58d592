"""``build_*`` factories: the only code that turns config sections into library arguments."""

from __future__ import annotations

import torch

from pipeline.hulls import HullSet
from pipeline.nets import ModelArgs
from pipeline.train.engine import TrainArgs
from pipeline.train.losses import LossWeights
from pph.config import Config


def uses_segmentation(cfg: Config) -> bool:
    """The 100 %-label model has no segmentation branch (paper, Implementation)."""
    return not (cfg.data.labeled_fraction >= 1.0 and cfg.train.full_labels_no_segmentation)


def build_model_args(cfg: Config, hulls: HullSet) -> ModelArgs:
    m = cfg.model
    return ModelArgs(
        num_keypoints=hulls.num_keypoints,
        num_seg_classes=hulls.num_classes,
        image_size=cfg.data.image_size,
        backbone=m.backbone,
        backbone_weights=m.backbone_weights,
        freeze_backbone=m.freeze_backbone,
        d_model=m.d_model,
        n_heads=m.n_heads,
        n_encoder_layers=m.n_encoder_layers,
        n_decoder_layers=m.n_decoder_layers,
        dim_feedforward=m.dim_feedforward,
        transformer_dropout=m.transformer_dropout,
        seg_channels=m.seg_channels,
        seg_dropout=m.seg_dropout,
        coordconv=m.coordconv,
        with_segmentation=uses_segmentation(cfg),
        lifter_width=m.lifter_width,
        lifter_layers=m.lifter_layers,
        shape_basis=m.shape_basis,
        context_dim=m.context_dim,
        lifter_input_scale=m.lifter_input_scale,
        n_canonical_rotations=m.n_canonical_rotations,
        inplane_augment_angle=m.inplane_augment_angle,
        detach_lifter_input=m.detach_lifter_input,
    )


def resolve_device(name: str) -> str:
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        from pipeline.errors import UserError

        raise UserError("train.device: cuda requested but no CUDA device is available")
    return name


def build_train_args(cfg: Config, recursion: str = "r0") -> TrainArgs:
    t = cfg.train
    return TrainArgs(
        epochs=t.epochs if recursion == "r0" else t.recursion_epochs,
        steps_per_epoch=t.steps_per_epoch,
        batch_size=t.batch_size,
        unlabeled_fraction=t.unlabeled_fraction,
        lr=t.lr if recursion == "r0" or t.fresh_start_each_recursion else t.recursion_lr,
        weight_decay=t.weight_decay,
        lr_decay_epochs=tuple(t.lr_decay_epochs),
        weights=LossWeights(w_2d=t.w_2d, w_seg=t.w_seg, w_reproj=t.w_reproj, w_canon=t.w_canon),
        w_unlabeled=t.w_unlabeled,
        seed=t.seed,
        device=resolve_device(t.device),
        amp=t.amp,
        sync_batchnorm=t.sync_batchnorm,
    )


def set_threads(cfg: Config) -> None:
    """A fixed thread count: with the seed, it makes CPU results reproducible on one machine
    (checked by the forced-rerun test). ``torch.use_deterministic_algorithms`` is not needed on
    CPU and costs seconds of imports per stage."""
    torch.set_num_threads(max(1, cfg.train.num_threads))
