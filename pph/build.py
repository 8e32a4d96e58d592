"""``build_*`` factories: the only code that turns config sections into library arguments."""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from pydantic import BaseModel, ValidationError

from pipeline.args.model import ModelArgs, model_args_error
from pipeline.args.sections import TrainSection
from pipeline.hulls import HullSet
from pipeline.train.engine import TrainArgs
from pipeline.train.losses import LossWeights
from pph.config import Config, ConfigError


def uses_segmentation(cfg: Config) -> bool:
    """The 100 %-label model has no segmentation branch (paper, Implementation)."""
    return not (cfg.data.labeled_fraction >= 1.0 and cfg.train.full_labels_no_segmentation)


def _same_named(cls: type, section: BaseModel) -> dict[str, Any]:
    """The values of ``section`` for the fields of dataclass ``cls`` that it has by name."""
    names = type(section).model_fields
    return {f.name: getattr(section, f.name) for f in dataclasses.fields(cls) if f.name in names}


def build_model_args(cfg: Config, hulls: HullSet) -> ModelArgs:
    """``model`` (every key is a :class:`ModelArgs` field of the same name) plus the fields the
    data fixes: keypoint and class counts, image size and the segmentation branch.

    A value :class:`ModelArgs` refuses stops as a :class:`ConfigError` naming the params key
    (``model.d_model = 97: expected even and divisible by n_heads = 4``)."""
    try:
        return ModelArgs(
            num_keypoints=hulls.num_keypoints,
            num_seg_classes=hulls.num_classes,
            image_size=cfg.data.image_size,
            with_segmentation=uses_segmentation(cfg),
            **cfg.model.model_dump(),
        )
    except ValidationError as error:
        exc = model_args_error(error)
        if exc is None:  # a type the hull set gives (the config's types are checked on load)
            raise ConfigError(f"data.hulls {cfg.data.hulls}: {error.errors()[0]['msg']}") from None
        if exc.field in type(cfg.model).model_fields:
            raise ConfigError(exc.describe(f"model.{exc.field}")) from None
        if exc.field == "image_size":
            raise ConfigError(exc.describe("data.image_size")) from None
        raise ConfigError(f"data.hulls {cfg.data.hulls}: {exc}") from None  # counts it fixes


def build_loss_weights(train: TrainSection) -> LossWeights:
    """``train.w_2d``, ``w_seg``, ``w_reproj``, ``w_canon`` (the :class:`LossWeights` fields)."""
    return LossWeights(**_same_named(LossWeights, train))


def resolve_device(name: str) -> str:
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        from pipeline.errors import UserError

        raise UserError("train.device: cuda requested but no CUDA device is available")
    return name


def build_train_args(cfg: Config, recursion: str = "r0") -> TrainArgs:
    """``train`` for ``recursion``: the same-named keys, plus the recursion's epochs
    (``recursion_epochs`` when r > 0) and learning rate (``recursion_lr`` when r > 0 fine-tunes),
    the loss weights and the resolved device."""
    train = cfg.train
    first_run = recursion == "r0"
    derived = {
        "epochs": train.epochs if first_run else train.recursion_epochs,
        "lr": train.lr if first_run or train.fresh_start_each_recursion else train.recursion_lr,
        "lr_decay_epochs": tuple(train.lr_decay_epochs),
        "weights": build_loss_weights(train),
        "device": resolve_device(train.device),
    }
    return TrainArgs(**(_same_named(TrainArgs, train) | derived))


def set_threads(cfg: Config) -> None:
    """A fixed thread count: with the seed, it makes CPU results reproducible on one machine
    (checked by the forced-rerun test). ``torch.use_deterministic_algorithms`` is not needed on
    CPU and costs seconds of imports per stage."""
    torch.set_num_threads(cfg.train.num_threads)
