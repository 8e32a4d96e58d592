"""Crop geometry of a prediction: the window of an image (or box), the network input cut from
a (possibly reduced) decode by exact area averaging, and network maps brought back onto the
source's pixel grid."""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from pipeline.data.pascal3d import (
    CropWindow,
    checked_window,
    crop_window,
)
from pipeline.errors import UserError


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
    crop of :func:`pipeline.data.pascal3d.crop_image`, up to float rounding (at most 1 level).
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

def window_for(
    shape: tuple[int, ...], size: int, box: Sequence[float] | None, enlarge: float
) -> CropWindow:
    """The crop window of an image of ``shape (H, W, ...)``; ``box`` is ``(x0, y0, x1, y1)``
    in source pixels (None: the whole image, no enlargement).

    Raises :class:`UserError` for a box that is empty, not finite, outside the image, or whose
    crop would be longer than :data:`MAX_CROP_RATIO` times the image's longer side.
    """
    h, w = shape[:2]
    if box is None:
        return crop_window(np.array([0.0, 0.0, w, h]), 1.0, size)
    x0, y0, x1, y1 = (float(v) for v in box)
    if not (x1 > x0 and y1 > y0) or not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
        raise UserError(f"bbox: expected x0,y0,x1,y1 with x1 > x0 and y1 > y0, got {list(box)}")
    window, problem = checked_window(np.array([x0, y0, x1 - x0, y1 - y0]), enlarge, size, h, w)
    if problem:
        raise UserError(f"bbox: {[x0, y0, x1, y1]} {problem}")
    return window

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
