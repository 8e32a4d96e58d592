"""The network's hyper-parameters, :class:`ModelArgs` (torch-free: the config reads them)."""

from __future__ import annotations

import math
import typing
from typing import Literal

from pydantic import ValidationError, model_validator

from pipeline.args.base import Section

BackboneName = Literal["compact", "resnet18", "resnet50"]
BACKBONES: tuple[str, ...] = typing.get_args(BackboneName)


class ModelArgsError(ValueError):
    """A :class:`ModelArgs` field outside what the network can be built with."""

    def __init__(self, field: str, value: object, expected: str):
        self.field, self.value, self.expected = field, value, expected
        super().__init__(f"ModelArgs.{self.describe()}")

    def describe(self, key: str | None = None) -> str:
        """``<key> = <value>: expected <what>`` (``key`` defaults to the field's name)."""
        return f"{key or self.field} = {self.value!r}: expected {self.expected}"


class ModelArgs(Section):
    """Hyper-parameters of :class:`PPHNet` (paper values in brackets).

    Every field is required except the last two, C3DPO's settings, which no config exposes;
    ``pph.build.build_model_args`` fills the others from ``params.yaml`` and the hull set. The
    field order is the key order of the ``model_args`` stored in checkpoints: keep it.

    Attributes:
        num_keypoints: K, global keypoint count (sum over categories).
        num_seg_classes: S = planes + 1 (background).
        image_size: input height = width, a multiple of 16.
        backbone: "compact", "resnet18" or "resnet50" [resnet50].
        backbone_weights: local ImageNet state_dict for ResNets, or None.
        freeze_backbone: freeze backbone parameters and BatchNorm statistics.
        d_model, n_heads, n_encoder_layers, n_decoder_layers, dim_feedforward,
            transformer_dropout: the DETR transformer T_R.
        seg_channels: width of the segmentation decoder T_S.
        seg_dropout: p_D, dropout after every decoder layer (also used for MC dropout).
        coordconv: CoordConv (True) or plain convs (False) in T_S.
        with_segmentation: build T_S (the 100 %-label model has none).
        lifter_width, lifter_layers, shape_basis: C3DPO trunk [1024, 6, 10].
        context_dim: context vector size C concatenated to the lifter input (0: none).
        lifter_input_scale: scale of the centred 2D lifter input (C3DPO: 0.01 on pixels).
        n_canonical_rotations: random rotations for the canonicalization loss [4].
        inplane_augment_angle: lifter in-plane augmentation angle [pi/8].
        detach_lifter_input: the lifter sees a detached copy of the predicted 2D keypoints.
        inplane_equivariance: C3DPO's z-equivariance pass in training [True].
        canonical_rotation_angle: largest angle of the canonicalization rotations [pi].
    """

    num_keypoints: int
    num_seg_classes: int
    image_size: int
    backbone: BackboneName
    backbone_weights: str | None
    freeze_backbone: bool
    d_model: int
    n_heads: int
    n_encoder_layers: int
    n_decoder_layers: int
    dim_feedforward: int
    transformer_dropout: float
    seg_channels: int
    seg_dropout: float
    coordconv: bool
    with_segmentation: bool
    lifter_width: int
    lifter_layers: int
    shape_basis: int
    context_dim: int
    lifter_input_scale: float
    n_canonical_rotations: int
    inplane_augment_angle: float
    detach_lifter_input: bool
    inplane_equivariance: bool = True
    canonical_rotation_angle: float = math.pi

    @model_validator(mode="after")
    def _check(self) -> ModelArgs:
        """The ranges the network is built with (types: pydantic); :class:`ModelArgsError`."""

        def fail(field: str, expected: str) -> None:
            raise ModelArgsError(field, getattr(self, field), expected)

        for field in (
            "num_keypoints",
            "image_size",
            "d_model",
            "n_heads",
            "n_decoder_layers",
            "dim_feedforward",
            "seg_channels",
            "lifter_width",
            "shape_basis",
        ):
            if getattr(self, field) < 1:
                fail(field, "a positive integer")
        for field in ("n_encoder_layers", "lifter_layers", "context_dim", "n_canonical_rotations"):
            if getattr(self, field) < 0:
                fail(field, "a non-negative integer")
        if self.num_seg_classes < 2:
            fail("num_seg_classes", "an integer >= 2 (background + planes)")
        if self.image_size % 16:
            fail("image_size", "a multiple of 16")
        if self.d_model % self.n_heads or self.d_model % 2:
            fail("d_model", f"even and divisible by n_heads = {self.n_heads}")
        if self.lifter_width % 4:
            fail("lifter_width", "divisible by 4")
        for field in ("transformer_dropout", "seg_dropout"):
            if not 0.0 <= getattr(self, field) < 1.0:
                fail(field, "a probability in [0, 1)")
        if self.lifter_input_scale <= 0:
            fail("lifter_input_scale", "> 0")
        if self.inplane_augment_angle < 0 or self.canonical_rotation_angle < 0:
            fail("inplane_augment_angle", "angles >= 0")
        return self


def model_args_error(exc: ValidationError) -> ModelArgsError | None:
    """The :class:`ModelArgsError` behind a ``ModelArgs(...)`` validation error (a range), or
    None for a type error (pydantic's own message then)."""
    for error in exc.errors():
        found = (error.get("ctx") or {}).get("error")
        if isinstance(found, ModelArgsError):
            return found
    return None
