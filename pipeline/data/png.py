"""Lossless PNG encoding of images ``(H, W, 3)`` uint8 RGB and label maps ``(H, W)`` uint8: the
PNG columns of the prepared data and of the pseudo-label artifacts (decoding through
:func:`pipeline.ops.image_io.imdecode`)."""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.errors import DataError
from pipeline.ops.image_io import bgr_to_rgb, imdecode


def encode_png(array: np.ndarray) -> bytes:
    """PNG bytes of an RGB ``(H, W, 3)`` or single-channel ``(H, W)`` uint8 array."""
    if array.dtype != np.uint8 or array.ndim not in (2, 3):
        raise ValueError(
            f"encode_png: expected uint8 (H, W) or (H, W, 3), got {array.dtype} {array.shape}"
        )
    img = array[..., ::-1] if array.ndim == 3 else array  # OpenCV stores BGR
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img), [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:  # pragma: no cover - cv2 failure
        raise ValueError("encode_png: OpenCV could not encode the array")
    return buf.tobytes()


def decode_png(data: bytes, channels: int, shape: tuple[int, int], where: str) -> np.ndarray:
    """Decode PNG bytes to ``(H, W, 3)`` RGB (channels=3) or ``(H, W)`` (channels=1) uint8."""
    if not data:
        raise DataError(f"{where}: missing (null or empty); expected PNG bytes")
    img = imdecode(data, cv2.IMREAD_COLOR if channels == 3 else cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"{where}: not a decodable PNG image")
    if channels == 3:
        img = bgr_to_rgb(img)
    elif img.ndim != 2:
        raise DataError(f"{where}: expected a single-channel label PNG, got shape {img.shape}")
    if img.shape[:2] != tuple(shape):
        raise DataError(
            f"{where}: expected image size {shape[1]}x{shape[0]}, got {img.shape[1]}x{img.shape[0]}"
        )
    return np.ascontiguousarray(img)
