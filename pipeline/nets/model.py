"""PPH network T = (T_B, T_S, T_R + T_Y, T_X) (paper eq. 5 and Sec. 5). The model only predicts.

``PPHNet(images, class_mask) -> PPHOutputs``:

* ``images (B, 3, H, W)``: RGB float in [0, 1], ``H = W = image_size`` (a multiple of 16); the
  network applies the ImageNet mean / std itself.
* ``class_mask (B, K)`` bool: the keypoints of each sample's category among the K global keypoints
  (the paper's zeta_z). All K queries are decoded; the lifter, its translation and the 3D outputs
  use only the class-masked keypoints (3D outputs are zero elsewhere).

Keypoints are row vectors in normalised image coordinates [0, 1] (``x_n = (x_pix + 0.5) / W``,
x right, y down); 3D keypoints are camera-frame, same units, orthographic ``Pi(X) = X[..., :2]``,
z = depth. Segmentation classes: 0 background, 1..P global planes; ``S = P + 1``.

For Monte Carlo dropout run the backbone, transformer and lifter once and the segmentation branch
N_D times in one batched call::

    features = model.forward_features(images)
    outputs = model.forward_heads(features, class_mask, with_segmentation=False)
    model.set_mc_dropout(True)
    logits = model.segment_mc(features, n_samples)  # (N_D, B, S, H, W)
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from pipeline.args.model import ModelArgs
from pipeline.nets.backbone import Backbone, build_backbone
from pipeline.nets.lifter import C3DPOLifter
from pipeline.nets.segmentation import SegmentationDecoder
from pipeline.nets.transformer import KeypointTransformer

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class PPHOutputs(NamedTuple):
    """Predictions of :class:`PPHNet` (units as in the module docstring).

    Attributes:
        segmentation_logits: ``(B, S, H, W)`` or None without a segmentation branch.
        keypoints_2d: ``(B, K, 2)`` normalised [0, 1], all K global keypoints.
        keypoints_3d: ``(B, K, 3)`` camera frame incl. x-y translation; 0 outside the class mask.
        canonical_shape: ``(B, K, 3)`` canonical-frame shape; 0 outside the class mask.
        rotation: ``(B, 3, 3)`` camera rotation.
        shape_coefficients: ``(B, D)``.
        reprojected_2d: ``(B, K, 2)`` = ``keypoints_3d[..., :2]``.
        canonical_reconstructed: ``(N_c, B, K, 3)`` psi's reconstruction of ``canonical_shape``
            from randomly rotated copies (for the canonicalization loss), or None (eval mode or
            ``n_canonical_rotations = 0``).
    """

    segmentation_logits: Tensor | None
    keypoints_2d: Tensor
    keypoints_3d: Tensor
    canonical_shape: Tensor
    rotation: Tensor
    shape_coefficients: Tensor
    reprojected_2d: Tensor
    canonical_reconstructed: Tensor | None


class PPHNet(nn.Module):
    """The PPH network; build it with :func:`build_model`."""

    def __init__(
        self,
        args: ModelArgs,
        backbone: Backbone,
        transformer: KeypointTransformer,
        lifter: C3DPOLifter,
        segmentation: SegmentationDecoder | None,
    ):
        super().__init__()
        self.args = args
        self.backbone = backbone
        self.transformer = transformer
        self.lifter = lifter
        self.segmentation = segmentation
        self.register_buffer("pixel_mean", torch.tensor(IMAGENET_MEAN)[:, None, None], False)
        self.register_buffer("pixel_std", torch.tensor(IMAGENET_STD)[:, None, None], False)

    def forward_features(self, images: Tensor) -> list[Tensor]:
        """Backbone T_B.

        Args:
            images: ``(B, 3, H, W)`` RGB float in [0, 1], ``H = W = image_size``.

        Returns:
            ``[f4, f8, f16]`` feature maps at strides 4, 8, 16.
        """
        size = self.args.image_size
        if images.ndim != 4 or images.shape[1] != 3 or tuple(images.shape[2:]) != (size, size):
            raise ValueError(
                f"PPHNet expects images (B, 3, {size}, {size}), got {tuple(images.shape)}"
            )
        if not images.is_floating_point():
            raise ValueError(f"PPHNet expects float images in [0, 1], got dtype {images.dtype}")
        return self.backbone((images - self.pixel_mean) / self.pixel_std)

    def segment(self, features: list[Tensor]) -> Tensor:
        """T_S on backbone features: ``[f4, f8, f16]`` -> logits ``(B, S, H, W)``."""
        if self.segmentation is None:
            raise RuntimeError("this model was built with with_segmentation = False")
        return self.segmentation(features)

    def segment_mc(
        self, features: list[Tensor], n_samples: int, full_resolution: bool = True
    ) -> Tensor:
        """``n_samples`` segmentation passes in one batched call (for MC dropout).

        The deterministic blocks in front of the first dropout run once; the rest runs on their
        outputs repeated along the batch dimension, so every pass draws its own dropout masks
        when dropout is active (training mode or ``set_mc_dropout(True)``).

        Args:
            features: ``[f4, f8, f16]`` for a batch of B images.
            n_samples: N_D.
            full_resolution: bilinear x4 to the image size (False: native stride 4).

        Returns:
            logits ``(N_D, B, S, H, W)``.
        """
        if n_samples < 1:
            raise ValueError(f"n_samples must be >= 1, got {n_samples}")
        if self.segmentation is None:
            raise RuntimeError("this model was built with with_segmentation = False")
        return self.segmentation.forward_mc(features, n_samples, upsample=full_resolution)

    def set_mc_dropout(self, enabled: bool) -> None:
        """Keep the segmentation dropout active in eval mode (see SegmentationDecoder)."""
        if self.segmentation is None:
            raise RuntimeError("this model was built with with_segmentation = False")
        self.segmentation.set_mc_dropout(enabled)

    def forward_heads(
        self,
        features: list[Tensor],
        class_mask: Tensor,
        with_segmentation: bool = True,
        with_canonical: bool | None = None,
    ) -> PPHOutputs:
        """T_R, T_Y, T_X (and T_S) on backbone features.

        Args:
            features: ``[f4, f8, f16]`` from :meth:`forward_features`.
            class_mask: ``(B, K)`` bool.
            with_segmentation: run T_S (if built); otherwise ``segmentation_logits`` is None.
            with_canonical: compute psi's reconstructions (default: in training mode only).

        Returns:
            :class:`PPHOutputs`.
        """
        b = features[0].shape[0]
        k = self.args.num_keypoints
        if class_mask.shape != (b, k) or class_mask.dtype != torch.bool:
            raise ValueError(
                f"PPHNet expects a bool class_mask (B, {k}) = ({b}, {k}), got "
                f"{class_mask.dtype} {tuple(class_mask.shape)}"
            )
        keypoints_2d, _, context = self.transformer(features[-1], class_mask)  # (B, K, 2)
        lifter_input = keypoints_2d.detach() if self.args.detach_lifter_input else keypoints_2d
        lifted = self.lifter(lifter_input, class_mask, context, with_canonical=with_canonical)
        logits = None
        if with_segmentation and self.segmentation is not None:
            logits = self.segmentation(features)  # (B, S, H, W)
        return PPHOutputs(
            segmentation_logits=logits,
            keypoints_2d=keypoints_2d,
            keypoints_3d=lifted.keypoints_3d,
            canonical_shape=lifted.canonical_shape,
            rotation=lifted.rotation,
            shape_coefficients=lifted.shape_coefficients,
            reprojected_2d=lifted.reprojected_2d,
            canonical_reconstructed=lifted.canonical_reconstructed,
        )

    def forward(
        self, images: Tensor, class_mask: Tensor, with_canonical: bool | None = None
    ) -> PPHOutputs:
        """Args:
            images: ``(B, 3, H, W)`` RGB float in [0, 1].
            class_mask: ``(B, K)`` bool.
            with_canonical: compute psi's reconstructions (default: in training mode only).

        Returns:
            :class:`PPHOutputs`.
        """
        features = self.forward_features(images)
        return self.forward_heads(features, class_mask, with_canonical=with_canonical)


def build_model(args: ModelArgs) -> PPHNet:
    """Build :class:`PPHNet` from :class:`ModelArgs` (deterministic under ``torch.manual_seed``)."""
    backbone = build_backbone(args.backbone, args.backbone_weights, args.freeze_backbone)
    transformer = KeypointTransformer(
        in_channels=backbone.channels[-1],
        num_keypoints=args.num_keypoints,
        d_model=args.d_model,
        n_heads=args.n_heads,
        n_encoder_layers=args.n_encoder_layers,
        n_decoder_layers=args.n_decoder_layers,
        dim_feedforward=args.dim_feedforward,
        dropout=args.transformer_dropout,
        context_dim=args.context_dim,
    )
    lifter = C3DPOLifter(
        num_keypoints=args.num_keypoints,
        context_dim=args.context_dim,
        width=args.lifter_width,
        n_layers=args.lifter_layers,
        shape_basis=args.shape_basis,
        input_scale=args.lifter_input_scale,
        n_canonical_rotations=args.n_canonical_rotations,
        canonical_rotation_angle=args.canonical_rotation_angle,
        inplane_augment_angle=args.inplane_augment_angle,
        inplane_equivariance=args.inplane_equivariance,
    )
    segmentation = None
    if args.with_segmentation:
        segmentation = SegmentationDecoder(
            in_channels=backbone.channels,
            num_classes=args.num_seg_classes,
            channels=args.seg_channels,
            dropout=args.seg_dropout,
            coordconv=args.coordconv,
        )
    return PPHNet(args, backbone, transformer, lifter, segmentation)
