"""The crop window of a prediction: the user's box (or the whole image) as a
:class:`~pipeline.ops.crop.CropWindow`, with the box checked at the boundary. The crop itself,
the area averaging from a reduced decode and the maps back onto the source's pixel grid are
:mod:`pipeline.ops.crop`, the geometry ``pph prepare`` uses too."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pipeline.errors import UserError
from pipeline.ops.crop import CropWindow, checked_window, crop_window


def window_for(
    shape: tuple[int, ...], size: int, box: Sequence[float] | None, enlarge: float
) -> CropWindow:
    """The crop window of an image of ``shape (H, W, ...)``; ``box`` is ``(x0, y0, x1, y1)``
    in source pixels (None: the whole image, no enlargement).

    Raises :class:`UserError` for a box that is empty, not finite, outside the image, or whose
    crop would be longer than :data:`~pipeline.ops.crop.MAX_CROP_RATIO` times the image's
    longer side.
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
