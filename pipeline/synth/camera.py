"""Viewpoint sampling, canonical-to-camera rotations and orthographic placement in the image.

Conventions (they hold for every function in this module):

* Camera frame: x right, y down, z forward (larger z = farther), right-handed; 3D points in
  the camera frame are in pixel units, and the orthographic projection of a point is its x, y:
  ``keypoints_2d == keypoints_3d[..., :2]``, in the OpenCV pixel-centre convention (pixel
  column u, row v has its centre at (u, v); the image spans [-0.5, size - 0.5]).
* Canonical frame (:mod:`pipeline.synth.templates`): x = object's right, y = up, z = object's
  front. It is mapped to the camera by ``M = R_z(tilt) @ R_x(elevation) @ R_y(azimuth + pi)
  @ diag(1, -1, 1)``: the y flip turns "up" into image-up, and because the canonical frame is
  left-handed ``det M = -1`` while the object itself is not mirrored.
* Azimuth 0 looks at the object's front (its right side on the image's left); azimuth pi/2
  looks at its left side. Elevation > 0 puts the camera above the object (its top visible);
  tilt rotates the image about the optical axis. Angles in radians.
* Points are row vectors ``(N, K, 3)``; ``X_cam = X_can @ M.T`` per sample.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "Placement",
    "Viewpoints",
    "canonical_to_camera",
    "place_in_image",
    "project",
    "sample_viewpoints",
]

FLIP_Y = np.diag([1.0, -1.0, 1.0])  # canonical (y up) -> camera (y down)


class Viewpoints(NamedTuple):
    azimuth: np.ndarray  # (N,) radians in [0, 2 pi)
    elevation: np.ndarray  # (N,) radians
    tilt: np.ndarray  # (N,) radians


class Placement(NamedTuple):
    points: np.ndarray  # (N, K, 3) float64 camera frame, pixels; mean depth 0 per sample
    scale: np.ndarray  # (N,) pixels per canonical unit (metre)
    rotation: np.ndarray  # (N, 3, 3) canonical -> camera matrix M (det -1)
    offset: np.ndarray  # (N, 3) X_cam = scale * (X_can @ M.T) + offset
    truncated: np.ndarray  # (N,) bool, shifted partly off the image on purpose


def sample_viewpoints(
    n: int,
    rng: np.random.Generator,
    elevation_range: tuple[float, float] = (0.0, np.deg2rad(40.0)),
    max_tilt: float = np.deg2rad(10.0),
) -> Viewpoints:
    """``n`` viewpoints: azimuth uniform in [0, 2 pi), elevation uniform in
    ``elevation_range``, tilt uniform in ``[-max_tilt, max_tilt]`` (radians)."""
    azimuth = rng.uniform(0.0, 2.0 * np.pi, n)
    elevation = rng.uniform(elevation_range[0], elevation_range[1], n)
    tilt = rng.uniform(-max_tilt, max_tilt, n)
    return Viewpoints(azimuth, elevation, tilt)


def _rot_x(a: np.ndarray) -> np.ndarray:
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], axis=-1).reshape(*a.shape, 3, 3)


def _rot_y(a: np.ndarray) -> np.ndarray:
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(*a.shape, 3, 3)


def _rot_z(a: np.ndarray) -> np.ndarray:
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(*a.shape, 3, 3)


def canonical_to_camera(viewpoints: Viewpoints) -> np.ndarray:
    """``(N, 3, 3)`` matrices M mapping canonical column vectors to the camera frame (det -1)."""
    az = np.asarray(viewpoints.azimuth, dtype=np.float64)
    el = np.asarray(viewpoints.elevation, dtype=np.float64)
    tilt = np.asarray(viewpoints.tilt, dtype=np.float64)
    return _rot_z(tilt) @ _rot_x(el) @ _rot_y(az + np.pi) @ FLIP_Y


def project(points: np.ndarray) -> np.ndarray:
    """Orthographic projection ``(..., 3) -> (..., 2)``: the x, y of camera-frame points."""
    return points[..., :2]


def place_in_image(
    shapes: np.ndarray,
    rotation: np.ndarray,
    rng: np.random.Generator,
    image_size: int,
    fill_range: tuple[float, float] = (0.55, 0.85),
    translation_jitter: float = 0.08,
    truncation_prob: float = 0.0,
    truncation_range: tuple[float, float] = (0.15, 0.4),
) -> Placement:
    """Rotates, scales and translates canonical shapes into the image.

    The larger side of each projected keypoint bounding box becomes ``fill * image_size``
    pixels (fill uniform in ``fill_range``); the box centre goes to the image centre plus a
    uniform jitter of ``+-translation_jitter * image_size`` per axis. With probability
    ``truncation_prob`` the object is then pushed off one random image side (left, right, top
    or bottom) until a fraction (uniform in ``truncation_range``) of its box lies outside.
    Depths are shifted to a zero mean per sample.

    Args:
        shapes: (N, K, 3) canonical shapes.
        rotation: (N, 3, 3) canonical -> camera matrices (:func:`canonical_to_camera`).
        rng: random generator (consumed in a fixed order: fill, jitter, truncation).
        image_size: square image side in pixels.
    """
    n = shapes.shape[0]
    rotated = np.einsum("nkc,nrc->nkr", shapes, rotation)  # (N, K, 3)
    lo, hi = rotated[..., :2].min(axis=1), rotated[..., :2].max(axis=1)  # (N, 2)
    extent = np.maximum((hi - lo).max(axis=1), 1e-9)  # (N,)
    fill = rng.uniform(fill_range[0], fill_range[1], n)
    scale = fill * image_size / extent  # (N,)
    jitter = rng.uniform(-translation_jitter, translation_jitter, (n, 2)) * image_size
    centre = np.full((n, 2), (image_size - 1) / 2.0) + jitter  # (N, 2)

    truncated = rng.random(n) < truncation_prob
    side = rng.integers(0, 4, n)  # 0 left, 1 right, 2 top, 3 bottom
    frac = rng.uniform(truncation_range[0], truncation_range[1], n)
    half = 0.5 * (hi - lo) * scale[:, None]  # (N, 2) half box sides in pixels
    axis = side // 2  # 0: x, 1: y
    sign = np.where(side % 2 == 0, -1.0, 1.0)
    edge = np.where(sign < 0, -0.5, image_size - 0.5)
    # Box centre such that `frac` of the box side lies beyond the image edge.
    half_axis = half[np.arange(n), axis]
    target = edge - sign * half_axis * (1.0 - 2.0 * frac)
    rows = np.flatnonzero(truncated)
    centre[rows, axis[rows]] = target[rows]

    box_centre = 0.5 * (lo + hi) * scale[:, None]  # (N, 2)
    offset = np.zeros((n, 3))
    offset[:, :2] = centre - box_centre
    points = scale[:, None, None] * rotated + offset[:, None, :]
    mean_depth = points[..., 2].mean(axis=1)  # (N,)
    points[..., 2] -= mean_depth[:, None]
    offset[:, 2] -= mean_depth
    return Placement(points, scale, rotation, offset, truncated)
