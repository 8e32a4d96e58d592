"""OpenCV image decoding, wrapped once for every reader of image bytes.

:func:`imdecode` decodes encoded bytes (any format OpenCV reads) without OpenCV's log lines and
without its exceptions: a caller gets None for bytes that decode to nothing and says so itself,
in one line naming its file or field. :func:`bgr_to_rgb` turns what OpenCV decodes (grey
``(h, w)`` or BGR ``(h, w, 3)`` uint8) into ``(h, w, 3)`` RGB. The readers built on them:
:func:`pipeline.data.png.decode_png` (the prepared PNG columns),
:func:`pipeline.data.pascal3d.images.read_image` (PASCAL3D+ images) and
:func:`pipeline.predict.decode.decode_for` (prediction's header-first, reduced decoding).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["bgr_to_rgb", "imdecode"]


def imdecode(data: bytes | np.ndarray, flags: int) -> np.ndarray | None:
    """``cv2.imdecode`` of encoded ``data`` (bytes or a uint8 buffer) with OpenCV ``flags``
    (``cv2.IMREAD_*``), its log lines silenced; None for nothing decoded (empty or foreign
    bytes, an OpenCV error, an empty image)."""
    raw = np.frombuffer(data, np.uint8) if isinstance(data, bytes) else data
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # callers report it
    try:
        img = cv2.imdecode(raw, flags) if raw.size else None
    except cv2.error:
        img = None
    finally:
        cv2.utils.logging.setLogLevel(level)
    return img if img is not None and img.size else None


def bgr_to_rgb(img: np.ndarray) -> np.ndarray:
    """A decoded ``(h, w)`` grey or ``(h, w, 3)`` BGR uint8 image -> ``(h, w, 3)`` RGB; a
    colour image is converted in place (no second full-size copy)."""
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB, dst=img)
