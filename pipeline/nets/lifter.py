"""2D-to-3D lifter T_X: C3DPO's factorisation network "phi" and canonicalization network "psi".

Follows C3DPO (Novotny et al., 2019; facebookresearch/c3dpo_nrsfm ``model.py``) with the PASCAL3D+
settings, plus the paper's context vector concatenated to the 2D input.

Conventions: keypoints are row vectors ``(B, K, 2)`` in normalised image coordinates [0, 1]
(x right, y down) with a ``(B, K)`` bool mask, K the global keypoint count; for PPH the mask is
the sample's class mask (all of its category's keypoints are predicted, paper eq. 2). 3D outputs
are in the camera frame in the same normalised units: orthographic projection ``X[..., :2]``,
z = depth (sign ambiguous, as for any orthographic lift). Entries outside the mask are zero.

The computation:

1. Centre the 2D keypoints on their masked mean, multiply by ``input_scale`` (C3DPO: 0.01 on
   pixels; here 1.0 by default since normalised crops already have O(1) extent), zero masked-out
   entries and concatenate ``[keypoints (2K), mask (K), context (C)]``.
2. Trunk: ``Linear(3K + C, width)``-BN-ReLU, then ``n_layers`` bottleneck residual layers
   ``width -> width/4 -> width/4 -> width`` (BN after each linear, identity skip, ReLU).
   Weights N(0, 0.01), biases 0, BN weights U(0, 1), as C3DPO.
3. Heads: coefficients ``alpha = Linear(width, D)``; canonical shape = ``Linear(D, 3K)`` (bias =
   mean shape, weight = basis); log-rotation ``Linear(width, 3)`` -> Rodrigues -> ``R``.
4. Orthographic camera ``X_cam = R X_can`` (no scale); the x-y translation is the closed-form
   one matching the masked mean of the projection to the masked input mean (C3DPO's
   ``argmin_translation``); the result is divided by ``input_scale`` and the 2D mean added back.
5. Training only: the centred input is rotated about the optical axis by ``U(-a, a)``
   (``inplane_augment_angle``, C3DPO's ``z_augment``, pi/8) and the rotation undone on ``R`` and
   ``X_cam``; with ``inplane_equivariance`` (C3DPO's ``z_equivariance``) the trunk also sees the
   input rotated once more and the shape coefficients are taken from that pass (rotation from the
   first), with BatchNorm statistics per pass (``independent_phi_for_aug``).
6. Canonicalization (C3DPO's psi, training only by default): the masked canonical shape is
   rotated by ``n_canonical_rotations`` random rotations (angle up to pi); psi (same trunk type on
   the 3K flattened shape) predicts coefficients that go through the *shared* basis; the criterion
   compares the result with the unrotated canonical shape (``losses.Criterion``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pipeline.ops.geometry import (
    random_rotations,
    random_rotations_about_z,
    rotate_points,
    so3_exp_map,
)


class LifterOutputs(NamedTuple):
    """Outputs of :class:`C3DPOLifter` (all in normalised units; zero outside the mask).

    Attributes:
        keypoints_3d: ``(B, K, 3)`` camera-frame keypoints, x-y translation included.
        canonical_shape: ``(B, K, 3)`` shape in the canonical frame.
        rotation: ``(B, 3, 3)`` camera rotation, ``keypoints_3d = canonical @ R^T + [t, 0]``.
        shape_coefficients: ``(B, D)``.
        reprojected_2d: ``(B, K, 2)`` orthographic projection of ``keypoints_3d``.
        translation: ``(B, 2)`` x-y translation ``t``.
        canonical_reconstructed: ``(N_c, B, K, 3)`` psi's reconstruction of the canonical shape
            from ``N_c`` randomly rotated copies (not masked), or None when not computed.
    """

    keypoints_3d: Tensor
    canonical_shape: Tensor
    rotation: Tensor
    shape_coefficients: Tensor
    reprojected_2d: Tensor
    translation: Tensor
    canonical_reconstructed: Tensor | None


def _linear(d_in: int, d_out: int, std: float) -> nn.Linear:
    layer = nn.Linear(d_in, d_out)
    nn.init.normal_(layer.weight, 0.0, std)
    nn.init.zeros_(layer.bias)
    return layer


def _batch_norm(d: int) -> nn.BatchNorm1d:
    bn = nn.BatchNorm1d(d)
    nn.init.uniform_(bn.weight, 0.0, 1.0)  # C3DPO's init for torch >= 1.2
    return bn


class ResLayer(nn.Module):
    """C3DPO's bottleneck: ``relu(bn(fc(relu(bn(fc(relu(bn(fc(x)))))))) + x)``."""

    def __init__(self, width: int, std: float):
        super().__init__()
        hidden = width // 4
        self.fc1, self.bn1 = _linear(width, hidden, std), _batch_norm(hidden)
        self.fc2, self.bn2 = _linear(hidden, hidden, std), _batch_norm(hidden)
        self.fc3, self.bn3 = _linear(hidden, width, std), _batch_norm(width)

    def forward(self, x: Tensor) -> Tensor:
        out = F.relu(self.bn1(self.fc1(x)))
        out = F.relu(self.bn2(self.fc2(out)))
        return F.relu(self.bn3(self.fc3(out)) + x)


def make_trunk(dim_in: int, width: int, n_layers: int, std: float) -> nn.Sequential:
    """C3DPO's trunk: ``Linear(dim_in, width)``-BN-ReLU then ``n_layers`` :class:`ResLayer`."""
    if width % 4:
        raise ValueError(f"lifter width must be divisible by 4, got {width}")
    layers: list[nn.Module] = [_linear(dim_in, width, std), _batch_norm(width), nn.ReLU()]
    layers += [ResLayer(width, std) for _ in range(n_layers)]
    return nn.Sequential(*layers)


def _masked_mean_2d(points: Tensor, weights: Tensor) -> Tensor:
    """``(B, K, D)``, ``(B, K, 1)`` -> ``(B, D)``; C3DPO clamps the mass at 1e-4."""
    return (points * weights).sum(1) / weights.sum(1).clamp_min(1e-4)


class C3DPOLifter(nn.Module):
    """T_X (see the module docstring).

    Args:
        num_keypoints: K (global).
        context_dim: size C of the context vector concatenated to the input (0: none).
        width, n_layers: trunk width and residual layer count (C3DPO: 1024, 6).
        shape_basis: D (C3DPO: 10).
        input_scale: factor applied to the centred 2D input (C3DPO: 0.01 on pixels).
        n_canonical_rotations: random rotations per sample for psi (C3DPO: 4; 0 disables psi).
        canonical_rotation_angle: largest random rotation angle for psi (C3DPO: pi).
        inplane_augment_angle: in-plane augmentation angle (C3DPO: pi/8; 0 disables).
        inplane_equivariance: C3DPO's ``z_equivariance`` (same angle as the augmentation).
        weight_init_std: std of the N(0, std) weight init (C3DPO: 0.01).
    """

    def __init__(
        self,
        num_keypoints: int,
        context_dim: int = 0,
        width: int = 1024,
        n_layers: int = 6,
        shape_basis: int = 10,
        input_scale: float = 1.0,
        n_canonical_rotations: int = 4,
        canonical_rotation_angle: float = math.pi,
        inplane_augment_angle: float = math.pi / 8,
        inplane_equivariance: bool = True,
        weight_init_std: float = 0.01,
    ):
        super().__init__()
        if input_scale <= 0:
            raise ValueError(f"lifter input_scale must be > 0, got {input_scale}")
        self.num_keypoints = num_keypoints
        self.context_dim = context_dim
        self.input_scale = float(input_scale)
        self.n_canonical_rotations = n_canonical_rotations
        self.canonical_rotation_angle = float(canonical_rotation_angle)
        self.inplane_augment_angle = float(inplane_augment_angle)
        self.inplane_equivariance = bool(inplane_equivariance)
        k, std = num_keypoints, weight_init_std
        self.phi = make_trunk(3 * k + context_dim, width, n_layers, std)
        self.alpha_layer = _linear(width, shape_basis, std)
        self.shape_layer = _linear(shape_basis, 3 * k, std)  # bias: mean shape; weight: basis
        self.rot_layer = _linear(width, 3, std)
        if n_canonical_rotations > 0:
            self.psi = make_trunk(3 * k, width, n_layers, std)
            self.alpha_layer_psi = _linear(width, shape_basis, std)
        else:
            self.psi = None
            self.alpha_layer_psi = None

    def canonical_from_coefficients(self, alpha: Tensor) -> Tensor:
        """Shared basis: ``(N, D)`` coefficients -> ``(N, K, 3)`` shapes (internal units)."""
        return self.shape_layer(alpha).view(alpha.shape[0], self.num_keypoints, 3)

    def forward(
        self,
        keypoints_2d: Tensor,
        mask: Tensor,
        context: Tensor | None = None,
        with_canonical: bool | None = None,
    ) -> LifterOutputs:
        """Lift 2D keypoints to 3D.

        Args:
            keypoints_2d: ``(B, K, 2)`` normalised 2D keypoints.
            mask: ``(B, K)`` bool, keypoints that enter the input, translation and outputs.
            context: ``(B, C)`` context vector (None only if ``context_dim == 0``).
            with_canonical: compute psi's reconstructions (default: in training mode only).

        Returns:
            :class:`LifterOutputs`.
        """
        b, k, _ = keypoints_2d.shape
        if k != self.num_keypoints or mask.shape != (b, k):
            raise ValueError(
                f"lifter expects keypoints (B, {self.num_keypoints}, 2) and mask (B, "
                f"{self.num_keypoints}), got {tuple(keypoints_2d.shape)} and {tuple(mask.shape)}"
            )
        if context is None:
            context = keypoints_2d.new_zeros(b, 0)
        if context.shape != (b, self.context_dim):
            raise ValueError(
                f"lifter expects a context (B, {self.context_dim}), got {tuple(context.shape)}"
            )
        dtype = keypoints_2d.dtype
        weights = mask.to(dtype)[..., None]  # (B, K, 1)
        mean_2d = _masked_mean_2d(keypoints_2d, weights)  # (B, 2)
        centred = (keypoints_2d - mean_2d[:, None]) * self.input_scale  # (B, K, 2)

        augment = self.training and self.inplane_augment_angle > 0
        r_aug = None
        kp_in = centred
        if augment:
            r_aug = random_rotations_about_z(
                b, self.inplane_augment_angle, dtype=dtype, device=keypoints_2d.device
            )  # (B, 3, 3)
            kp_in = rotate_points(centred, r_aug[:, :2, :2])

        def run_phi(points: Tensor) -> Tensor:  # (B, K, 2) -> (B, width)
            flat = (points * weights).reshape(b, 2 * k)
            return self.phi(torch.cat((flat, weights[..., 0], context), dim=1))

        feats = run_phi(kp_in)  # (B, width)
        if augment and self.inplane_equivariance:
            r_eq = random_rotations_about_z(
                b, self.inplane_augment_angle, dtype=dtype, device=keypoints_2d.device
            )
            alpha = self.alpha_layer(run_phi(rotate_points(kp_in, r_eq[:, :2, :2])))  # (B, D)
        else:
            alpha = self.alpha_layer(feats)  # (B, D)
        canonical = self.canonical_from_coefficients(alpha)  # (B, K, 3), internal units
        rotation = so3_exp_map(self.rot_layer(feats))  # (B, 3, 3)
        camera = rotate_points(canonical, rotation)  # (B, K, 3)
        if r_aug is not None:  # undo the in-plane augmentation
            r_inv = r_aug.transpose(1, 2)
            rotation = r_inv @ rotation
            camera = rotate_points(camera, r_inv)

        shift = _masked_mean_2d(centred, weights) - _masked_mean_2d(camera[..., :2], weights)
        translation = shift / self.input_scale + mean_2d  # (B, 2)
        keypoints_3d = camera / self.input_scale + F.pad(translation, (0, 1))[:, None]
        keypoints_3d = keypoints_3d * weights  # (B, K, 3)
        canonical = canonical * weights  # (B, K, 3), as C3DPO (masked before psi)

        if with_canonical is None:
            with_canonical = self.training
        reconstructed = None
        if with_canonical and self.psi is not None:
            reconstructed = self._canonicalize(canonical) / self.input_scale

        return LifterOutputs(
            keypoints_3d=keypoints_3d,
            canonical_shape=canonical / self.input_scale,
            rotation=rotation,
            shape_coefficients=alpha,
            reprojected_2d=keypoints_3d[..., :2],
            translation=translation,
            canonical_reconstructed=reconstructed,
        )

    def _canonicalize(self, canonical: Tensor) -> Tensor:
        """psi: ``(B, K, 3)`` canonical shapes -> ``(N_c, B, K, 3)`` reconstructions."""
        b, k, _ = canonical.shape
        n = self.n_canonical_rotations
        r_rand = random_rotations(
            n * b, self.canonical_rotation_angle, dtype=canonical.dtype, device=canonical.device
        )  # (N_c * B, 3, 3)
        rotated = rotate_points(canonical.repeat(n, 1, 1), r_rand)  # (N_c * B, K, 3)
        alpha = self.alpha_layer_psi(self.psi(rotated.reshape(n * b, 3 * k)))  # (N_c * B, D)
        return self.canonical_from_coefficients(alpha).view(n, b, k, 3)
