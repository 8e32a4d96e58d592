"""The image files of PASCAL3D+ entries: paths confined to the image root, decoded to RGB.

An entry's ``image_path`` (or ``file_name``) is relative to the image root: an absolute path,
one containing ``..`` or one that resolves outside the root (symlinks included) is refused
(:func:`resolve_image_path`), so no entry reads a file outside it. :func:`read_image` decodes
a file (through :func:`pipeline.ops.image_io.imdecode`) as ``(H, W, 3)`` uint8 RGB. Both stop
with one line (:class:`DataError`) naming the entry, the field and the path.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from pipeline.errors import DataError
from pipeline.ops.image_io import bgr_to_rgb, imdecode

__all__ = ["read_image", "resolve_image_path"]


def resolve_image_path(root: Path, rel: str, where: str) -> Path:
    """The image file ``rel`` under the resolved ``root``; refuses paths that leave it."""
    p = Path(rel)
    if p.is_absolute() or p.drive:
        raise DataError(
            f"{where}: field image_path: absolute path {rel!r} refused; expected a "
            f"path relative to the image root {root}"
        )
    if ".." in p.parts:
        raise DataError(
            f"{where}: field image_path: {rel!r} contains '..'; expected a path "
            f"inside the image root {root}"
        )
    resolved = (root / p).resolve()
    if not resolved.is_relative_to(root):
        raise DataError(
            f"{where}: field image_path: {rel!r} resolves outside the image root "
            f"{root} (to {resolved}); refused"
        )
    return resolved


def read_image(path: Path, where: str, rel: str) -> np.ndarray:
    """The image file ``path`` (``rel`` as its entry, ``where``, names it) as ``(H, W, 3)``
    uint8 RGB."""
    try:
        raw = np.frombuffer(path.read_bytes(), np.uint8)
    except OSError as exc:
        raise DataError(f"{where}: field image_path: cannot read {rel} ({exc.strerror})") from None
    image = imdecode(raw, cv2.IMREAD_COLOR)
    if image is None:
        raise DataError(
            f"{where}: field image_path: {rel} is not a readable image "
            "(corrupt or not an image file)"
        )
    return bgr_to_rgb(image)
