"""Rotation utilities in torch: hat operator, SO(3) exponential map, random rotations.

Conventions (shared with the rest of the package):

* Points are row vectors ``(..., K, 3)``; a rotation ``R (..., 3, 3)`` acts on column vectors, so
  rotating row-vector points is ``X @ R.transpose(-1, -2)`` (:func:`rotate_points`).
* The camera looks down ``+z`` (z is depth), x right, y down; "in-plane" rotations are rotations
  about the optical (z) axis.
* Angles are in radians; axis-angle vectors ``(..., 3)`` have the angle as their norm.

Everything here is differentiable and works in float32 and float64 (tests use float64 and compare
with :mod:`scipy.spatial.transform` at 1e-6).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from pipeline.ops import portable

# Below this squared angle the Rodrigues coefficients use their Taylor series (error < 1e-15).
_SMALL_ANGLE_SQ = 1e-4


def hat(v: Tensor) -> Tensor:
    """Skew-symmetric (cross-product) matrices of 3-vectors.

    Args:
        v: ``(..., 3)`` vectors.

    Returns:
        ``(..., 3, 3)`` matrices ``H`` with ``H @ w == cross(v, w)``.
    """
    if v.shape[-1] != 3:
        raise ValueError(f"hat expects vectors of shape (..., 3), got {tuple(v.shape)}")
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    rows = (
        torch.stack((zero, -z, y), dim=-1),
        torch.stack((z, zero, -x), dim=-1),
        torch.stack((-y, x, zero), dim=-1),
    )
    return torch.stack(rows, dim=-2)


def so3_exp_map(log_rot: Tensor) -> Tensor:
    """Rodrigues' formula: axis-angle vectors to rotation matrices.

    ``R = I + sin(t)/t * H + (1 - cos(t))/t^2 * H @ H`` with ``t = |log_rot|`` and
    ``H = hat(log_rot)``. Unlike C3DPO's ``so3_exponential_map`` (which divides by ``t + 1e-4``
    and is therefore only approximately orthonormal), the coefficients are exact: a Taylor series
    near ``t = 0`` and ``(1 - cos t) = 2 sin^2(t / 2)`` elsewhere, so gradients stay finite at 0.

    Args:
        log_rot: ``(..., 3)`` axis-angle vectors.

    Returns:
        ``(..., 3, 3)`` rotation matrices (orthonormal, determinant 1).
    """
    if log_rot.shape[-1] != 3:
        raise ValueError(
            f"so3_exp_map expects log-rotations of shape (..., 3), got {tuple(log_rot.shape)}"
        )
    theta_sq = (log_rot * log_rot).sum(-1)  # (...)
    small = theta_sq < _SMALL_ANGLE_SQ
    theta = portable.sqrt(torch.where(small, torch.ones_like(theta_sq), theta_sq))  # >= 1e-2
    fac1_exact = torch.sin(theta) / theta
    fac2_exact = 2.0 * torch.sin(0.5 * theta) ** 2 / (theta * theta)
    fac1_series = 1.0 - theta_sq / 6.0 + theta_sq * theta_sq / 120.0
    fac2_series = 0.5 - theta_sq / 24.0 + theta_sq * theta_sq / 720.0
    fac1 = torch.where(small, fac1_series, fac1_exact)[..., None, None]
    fac2 = torch.where(small, fac2_series, fac2_exact)[..., None, None]
    h = hat(log_rot)  # (..., 3, 3)
    eye = torch.eye(3, dtype=log_rot.dtype, device=log_rot.device)
    return eye + fac1 * h + fac2 * (h @ h)


def rotation_about_z(angle: Tensor) -> Tensor:
    """Rotations about the optical (z) axis.

    Args:
        angle: ``(...)`` angles in radians.

    Returns:
        ``(..., 3, 3)`` matrices ``[[c, -s, 0], [s, c, 0], [0, 0, 1]]``.
    """
    c, s = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(angle), torch.ones_like(angle)
    rows = (
        torch.stack((c, -s, zero), dim=-1),
        torch.stack((s, c, zero), dim=-1),
        torch.stack((zero, zero, one), dim=-1),
    )
    return torch.stack(rows, dim=-2)


def random_rotations(
    n: int,
    max_angle: float = math.pi,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Random rotations as C3DPO's ``rand_rot``: a Gaussian axis, an angle ``U(0, max_angle)``.

    This is *not* the Haar (uniform) distribution on SO(3); it is the distribution C3DPO uses for
    its canonicalization loss (``max_angle = pi``).

    Args:
        n: number of rotations.
        max_angle: largest rotation angle (radians).
        dtype, device, generator: as for :func:`torch.randn`.

    Returns:
        ``(n, 3, 3)`` rotation matrices.
    """
    axis = torch.randn(n, 3, dtype=dtype, device=device, generator=generator)
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    angle = torch.rand(n, dtype=dtype, device=device, generator=generator) * max_angle
    return so3_exp_map(axis * angle[:, None])


def random_rotations_about_z(
    n: int,
    max_angle: float,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Random in-plane rotations with angle ``U(-max_angle, max_angle)``.

    Same distribution as C3DPO's ``rand_rot(axes=(0, 0, 1))`` (axis ``+-z``, angle
    ``U(0, max_angle)``).

    Returns:
        ``(n, 3, 3)`` rotation matrices about z.
    """
    u = torch.rand(n, dtype=dtype, device=device, generator=generator)
    return rotation_about_z((2.0 * u - 1.0) * max_angle)


def rotate_points(points: Tensor, rotation: Tensor) -> Tensor:
    """Apply rotations to row-vector points: ``points @ rotation^T``.

    Args:
        points: ``(..., K, D)`` row vectors, ``D`` = 2 or 3.
        rotation: ``(..., D, D)`` matrices (broadcast against the batch dimensions of ``points``).

    Returns:
        ``(..., K, D)`` rotated points.
    """
    return points @ rotation.transpose(-1, -2)
