"""Square crop windows: the one crop geometry of ``pph prepare`` (PASCAL3D+) and ``pph predict``.

Pixel centres as in :mod:`pipeline`: source pixel ``(u, v)`` is at ``(x, y) = (u, v)`` and
covers ``[u - 0.5, u + 0.5)``; images are ``(H, W, 3)`` uint8 RGB.

- Window (:func:`crop_window`): a square of ``side = round(enlarge * max(w, h))`` source pixels
  whose first pixel is ``(x0, y0) = (floor(cx - side / 2 + 0.5), floor(cy - side / 2 + 0.5))``
  for the centre ``(cx, cy) = (x + w / 2, y + h / 2)`` of a box ``[x, y, w, h]``; zero where it
  leaves the image; resized to ``size`` network pixels (:func:`crop_image`: area averaging when
  shrinking, bilinear when enlarging; :func:`area_crop`: exact area averaging from a reduced
  decode).
- ``scale = side / size`` source pixels per network pixel (the prepared ``pixel_scale``).
- Coordinates: ``x_net = (x_src - x0 + 0.5) / scale - 0.5`` (y alike,
  :meth:`CropWindow.to_network`), exact for the resized image; :meth:`CropWindow.to_source` is
  its inverse, :func:`segmentation_to_source` the same map for a network-resolution map.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np

__all__ = [
    "MAX_CROP_RATIO",
    "CropWindow",
    "area_crop",
    "checked_window",
    "crop_image",
    "crop_window",
    "inside_image",
    "map_shape",
    "segmentation_to_source",
]

#: The longest crop a box may ask for, in multiples of its image's longer side: the crop is
#: zero padded at full source resolution before it is resized, and a box that much larger than
#: its image cannot be around an object in it.
MAX_CROP_RATIO = 4


class CropWindow(NamedTuple):
    """A square crop: source pixels ``x0 .. x0 + side - 1`` (and y) resized to ``size``."""

    x0: int
    y0: int
    side: int
    size: int

    @property
    def scale(self) -> float:
        """Source pixels per network pixel (``pixel_scale``)."""
        return self.side / self.size

    def to_network(self, xy: np.ndarray) -> np.ndarray:
        """``(..., 2)`` source pixel coordinates -> network pixel coordinates."""
        return (np.asarray(xy, np.float64) - (self.x0, self.y0) + 0.5) / self.scale - 0.5

    def to_source(self, xy: np.ndarray) -> np.ndarray:
        """``(..., 2)`` network pixel coordinates -> source pixel coordinates."""
        return (np.asarray(xy, np.float64) + 0.5) * self.scale + (self.x0, self.y0) - 0.5


def crop_window(bbox: np.ndarray, enlarge: float, size: int) -> CropWindow:
    """The square crop of side ``enlarge * max(w, h)`` around the centre of ``[x, y, w, h]``."""
    x, y, w, h = (float(v) for v in bbox)
    side = max(1, math.floor(enlarge * max(w, h) + 0.5))
    x0 = math.floor(x + w / 2 - side / 2 + 0.5)
    y0 = math.floor(y + h / 2 - side / 2 + 0.5)
    return CropWindow(x0, y0, side, size)


def checked_window(
    bbox: np.ndarray, enlarge: float, size: int, height: int, width: int
) -> tuple[CropWindow, str | None]:
    """:func:`crop_window` of the box ``[x, y, w, h]`` in an image of ``height x width``, and
    why the box cannot crop that image (None when it can), as the end of a sentence about the
    box: it lies outside the image, or its crop is longer than :data:`MAX_CROP_RATIO` times
    the image's longer side."""
    window = crop_window(bbox, enlarge, size)
    x, y, w, h = (float(v) for v in bbox)
    if x + w <= 0 or y + h <= 0 or x >= width or y >= height:
        return window, f"lies outside the {width} x {height} image; expected a box that overlaps it"
    if window.side > MAX_CROP_RATIO * max(height, width):
        return window, (
            f"with enlarge {enlarge} asks for a crop of side {window.side} px; expected at most "
            f"{MAX_CROP_RATIO}x the {width} x {height} image's longer side"
        )
    return window, None


def crop_image(image: np.ndarray, window: CropWindow) -> np.ndarray:
    """``(H, W, 3)`` uint8 -> ``(size, size, 3)`` uint8: crop (zero padded) and resize."""
    height, width = image.shape[:2]
    x0, y0, side = window.x0, window.y0, window.side
    canvas = np.zeros((side, side, 3), np.uint8)
    sx0, sy0 = max(x0, 0), max(y0, 0)
    sx1, sy1 = min(x0 + side, width), min(y0 + side, height)
    if sx1 > sx0 and sy1 > sy0:
        canvas[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = image[sy0:sy1, sx0:sx1]
    if side == window.size:
        return canvas
    interp = cv2.INTER_AREA if side > window.size else cv2.INTER_LINEAR
    return cv2.resize(canvas, (window.size, window.size), interpolation=interp)


def inside_image(window: CropWindow, height: int, width: int) -> np.ndarray:
    """``(size, size)`` bool: network pixels whose centre maps inside a ``height x width``
    source image (the others show the zero padding)."""
    centres = np.arange(window.size, dtype=np.float64)
    xs, ys = window.to_source(np.stack([centres, centres], axis=1)).T
    return ((ys >= -0.5) & (ys < height - 0.5))[:, None] & ((xs >= -0.5) & (xs < width - 0.5))[None]


def _area_weights(lo: float, length: float, size: int, edges: np.ndarray) -> tuple[int, np.ndarray]:
    """Output pixel ``k`` of ``size`` averages the source span ``[lo + k*step, lo + (k+1)*step)``
    (``step = length / size``) over decoded pixels of source spans ``[edges[j], edges[j+1])``,
    by overlap; outside the image counts as zero. Returns the first decoded pixel used and the
    ``(size, m)`` float32 weights of the ``m`` pixels from it."""
    n = len(edges) - 1
    step = length / size
    out_lo = lo + step * np.arange(size, dtype=np.float64)
    out_hi = out_lo + step
    j0 = int(np.clip(np.searchsorted(edges, lo, side="right") - 1, 0, n))
    j1 = int(np.clip(np.searchsorted(edges, lo + length, side="left"), j0, n))
    e_lo, e_hi = edges[j0:j1], edges[j0 + 1 : j1 + 1]
    overlap = np.minimum(out_hi[:, None], e_hi[None]) - np.maximum(out_lo[:, None], e_lo[None])
    return j0, (np.clip(overlap, 0.0, None) / step).astype(np.float32)


def area_crop(
    pixels: np.ndarray,
    window: CropWindow,
    y_edges: np.ndarray | None = None,
    x_edges: np.ndarray | None = None,
    rows: int = 256,
) -> np.ndarray:
    """``(size, size, 3)`` uint8: the source ``window`` (zero padded) area-averaged to its
    size, from ``pixels`` whose pixel edges in source pixels are ``y_edges`` / ``x_edges``
    (default: ``pixels`` is the source). The window may cut decoded pixels: each counts by
    its overlap. Float work is ``rows`` decoded rows at a time, never a full float copy.

    On the source itself (and a window longer than its size) this is OpenCV's ``INTER_AREA``
    crop of :func:`crop_image`, up to float rounding (at most 1 level).
    """
    h, w = pixels.shape[:2]
    if y_edges is None:
        y_edges = np.arange(h + 1, dtype=np.float64)
    if x_edges is None:
        x_edges = np.arange(w + 1, dtype=np.float64)
    s = window.size
    y0, wy = _area_weights(window.y0, window.side, s, y_edges)
    x0, wx = _area_weights(window.x0, window.side, s, x_edges)
    acc = np.zeros((s, wx.shape[1], pixels.shape[2]), np.float32)
    for r in range(0, wy.shape[1], rows):
        block = pixels[y0 + r : y0 + min(r + rows, wy.shape[1]), x0 : x0 + wx.shape[1]]
        acc += np.tensordot(wy[:, r : r + rows], block.astype(np.float32), axes=(1, 0))
    out = np.einsum("ync,xn->yxc", acc, wx)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def map_shape(shape: tuple[int, int], factor: int) -> tuple[int, int]:
    """``(ceil(H / f), ceil(W / f))``: the output map grid of a ``(H, W)`` source at ``f``."""
    return -(-int(shape[0]) // factor), -(-int(shape[1]) // factor)


def segmentation_to_source(
    seg: np.ndarray,
    window: CropWindow,
    height: int,
    width: int,
    fill: float = 0,
    factor: int = 1,
) -> np.ndarray:
    """A network-resolution map ``(S, S)`` -> ``(height, width)`` map (nearest) on the grid of
    ``factor`` source pixels per map pixel (map pixel ``u`` covers source pixels ``u*f ..
    u*f+f-1``; 1: source pixels)."""
    s = window.scale
    f = float(factor)
    tx = (f / 2 - window.x0) / s - 0.5
    ty = (f / 2 - window.y0) / s - 0.5
    m = np.array([[f / s, 0.0, tx], [0.0, f / s, ty]])
    return cv2.warpAffine(
        np.ascontiguousarray(seg),
        m,
        (width, height),
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=fill,
    )
