"""Rotation utilities against scipy and a naive Rodrigues formula."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from pipeline.ops.geometry import (
    hat,
    random_rotations,
    random_rotations_about_z,
    rotate_points,
    rotation_about_z,
    so3_exp_map,
)

torch.set_num_threads(1)


def naive_rodrigues(v: np.ndarray) -> np.ndarray:
    theta = np.linalg.norm(v)
    if theta == 0:
        return np.eye(3)
    k = v / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(theta) * kx + (1 - math.cos(theta)) * kx @ kx


def assert_rotations(r: torch.Tensor, atol: float = 1e-6) -> None:
    eye = torch.eye(3, dtype=r.dtype).expand_as(r)
    torch.testing.assert_close(r @ r.transpose(-1, -2), eye, atol=atol, rtol=0)
    torch.testing.assert_close(
        torch.linalg.det(r), torch.ones(r.shape[:-2], dtype=r.dtype), atol=atol, rtol=0
    )


def test_hat_is_cross_product():
    g = torch.Generator().manual_seed(0)
    v, w = torch.randn(5, 3, generator=g), torch.randn(5, 3, generator=g)
    torch.testing.assert_close((hat(v) @ w[..., None])[..., 0], torch.linalg.cross(v, w))


def test_so3_exp_map_matches_scipy_and_naive():
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(64, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [rng.uniform(0, math.pi, 56), [0.0, 1e-9, 1e-6, 1e-3, 9.9e-3, 1e-2, 0.0101, math.pi]]
    )
    vecs = axes * angles[:, None]
    r = so3_exp_map(torch.from_numpy(vecs))
    assert r.dtype == torch.float64 and r.shape == (64, 3, 3)
    np.testing.assert_allclose(r.numpy(), Rotation.from_rotvec(vecs).as_matrix(), atol=1e-6)
    naive = np.stack([naive_rodrigues(v) for v in vecs])
    np.testing.assert_allclose(r.numpy(), naive, atol=1e-12)
    assert_rotations(r, atol=1e-12)


def test_so3_exp_map_float32_orthonormal_and_batched():
    v = torch.randn(4, 7, 3, generator=torch.Generator().manual_seed(1))
    r = so3_exp_map(v)
    assert r.shape == (4, 7, 3, 3)
    assert_rotations(r, atol=1e-5)
    torch.testing.assert_close(r[2, 3], so3_exp_map(v[2, 3][None])[0])


def test_so3_exp_map_gradient_finite_at_zero():
    v = torch.zeros(3, 3, dtype=torch.float64, requires_grad=True)
    so3_exp_map(v).sum().backward()
    assert torch.isfinite(v.grad).all()
    # d R / d v at 0 is hat(): check against finite differences through gradcheck.
    v2 = torch.tensor(
        [[1e-5, -2e-5, 3e-6], [0.3, 0.2, -0.1]], dtype=torch.float64, requires_grad=True
    )
    assert torch.autograd.gradcheck(so3_exp_map, (v2,))


def test_rotation_about_z_matches_scipy():
    angles = np.linspace(-3, 3, 9)
    r = rotation_about_z(torch.from_numpy(angles))
    np.testing.assert_allclose(
        r.numpy(), Rotation.from_euler("z", angles[:, None]).as_matrix(), atol=1e-12
    )


def test_random_rotations_are_rotations_with_bounded_angle():
    g = torch.Generator().manual_seed(0)
    r = random_rotations(200, max_angle=1.0, dtype=torch.float64, generator=g)
    assert_rotations(r, atol=1e-12)
    angles = np.linalg.norm(Rotation.from_matrix(r.numpy()).as_rotvec(), axis=1)
    assert angles.max() <= 1.0 + 1e-9 and angles.min() >= 0


def test_random_rotations_about_z_range():
    g = torch.Generator().manual_seed(0)
    r = random_rotations_about_z(500, math.pi / 8, dtype=torch.float64, generator=g)
    assert_rotations(r, atol=1e-12)
    rotvec = Rotation.from_matrix(r.numpy()).as_rotvec()
    np.testing.assert_allclose(rotvec[:, :2], 0, atol=1e-12)
    assert np.abs(rotvec[:, 2]).max() <= math.pi / 8 + 1e-12
    assert (rotvec[:, 2] < 0).any() and (rotvec[:, 2] > 0).any()


def test_rotate_points_row_vectors():
    r = so3_exp_map(torch.tensor([[0.1, -0.4, 0.7]], dtype=torch.float64))
    x = torch.randn(1, 5, 3, dtype=torch.float64)
    expected = torch.stack([r[0] @ p for p in x[0]])[None]
    torch.testing.assert_close(rotate_points(x, r), expected)


def test_hat_rejects_bad_shape():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        hat(torch.zeros(4, 2))
