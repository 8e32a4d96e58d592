"""Pixel <-> normalised image coordinates (see the package docstring for the conventions).

``x_n = (x + 0.5) / W``: the image spans ``[0, 1]``; 3D keypoints scale with the image width
so that depth keeps pixel units after :func:`points3d_to_pixels`.
"""

from __future__ import annotations

import numpy as np


def to_normalised(points: np.ndarray, size: int) -> np.ndarray:
    """``(..., 2)`` pixel coordinates -> normalised ``[0, 1]`` coordinates."""
    return (np.asarray(points) + 0.5) / size


def to_pixels(points: np.ndarray, size: int) -> np.ndarray:
    """``(..., 2)`` normalised coordinates -> pixel coordinates."""
    return np.asarray(points) * size - 0.5


def points3d_to_pixels(points: np.ndarray, size: int) -> np.ndarray:
    """``(..., 3)`` camera-frame points in normalised units -> pixel units (x, y shifted)."""
    out = np.asarray(points, dtype=np.float64) * size
    out[..., :2] -= 0.5
    return out

