"""Pictures a person reads: sample grids with keypoints, hull polygons and label overlays.

All functions return RGB ``uint8`` arrays (write them with :func:`save_png`); nothing here
opens a window.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from pipeline import UNCERTAIN
from pipeline.runtime.atomic import atomic_path


def class_palette(num_classes: int) -> np.ndarray:
    """``(256, 3)`` uint8 colours: 0 black background, planes spread in hue, 255 green."""
    pal = np.zeros((256, 3), np.uint8)
    for c in range(1, num_classes):
        hue = int(179 * ((c * 0.618034) % 1.0))
        hsv = np.uint8([[[hue, 200, 230]]])
        pal[c] = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0]
    pal[UNCERTAIN] = (40, 255, 40)
    return pal


def overlay_labels(
    image: np.ndarray, labels: np.ndarray, palette: np.ndarray, alpha: float = 0.5
) -> np.ndarray:
    """Blend a label map ``(H, W)`` over an image ``(H, W, 3)``; background stays as is."""
    colour = palette[labels]
    mask = (labels > 0)[..., None]
    out = np.where(mask, (1 - alpha) * image + alpha * colour, image)
    return out.astype(np.uint8)


def draw_keypoints(
    image: np.ndarray,
    keypoints: np.ndarray,
    mask: np.ndarray,
    scale: int,
    planes: np.ndarray | None = None,
    colour: tuple[int, int, int] = (255, 60, 60),
    hollow: np.ndarray | None = None,
) -> np.ndarray:
    """Upscale ``image`` by ``scale`` and draw keypoints ``(K, 2)`` (pixels) where ``mask``.

    ``planes`` ``(P, V)`` (local indices, -1 padded) are drawn as polygon outlines; ``hollow``
    ``(K,)`` bool draws those keypoints as open circles (e.g. invisible ones).
    """
    big = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    big = np.ascontiguousarray(big)
    pts = (keypoints + 0.5) * scale - 0.5
    if planes is not None:
        for poly in planes:
            idx = poly[poly >= 0]
            if np.all(mask[idx]) and np.all(np.isfinite(pts[idx])):
                cv2.polylines(
                    big,
                    [np.round(pts[idx]).astype(np.int32)],
                    True,
                    (255, 255, 255),
                    1,
                    cv2.LINE_AA,
                )
    for i in np.flatnonzero(mask):
        if not np.all(np.isfinite(pts[i])):
            continue
        c = (round(pts[i, 0]), round(pts[i, 1]))
        filled = hollow is None or not hollow[i]
        cv2.circle(big, c, max(2, scale // 2 + 1), colour, -1 if filled else 1, cv2.LINE_AA)
    return big


def grid(tiles: list[np.ndarray], columns: int, pad: int = 2) -> np.ndarray:
    """Tile equally-sized RGB images into one picture."""
    if not tiles:
        return np.zeros((8, 8, 3), np.uint8)
    h, w = tiles[0].shape[:2]
    rows = (len(tiles) + columns - 1) // columns
    out = np.full((rows * (h + pad) + pad, columns * (w + pad) + pad, 3), 255, np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, columns)
        out[
            pad + r * (h + pad) : pad + r * (h + pad) + h,
            pad + c * (w + pad) : pad + c * (w + pad) + w,
        ] = t
    return out


FONT = cv2.FONT_HERSHEY_SIMPLEX
TEXT_SCALE = 0.5  # captions, headers and legends: about 11 px cap height
TEXT_COLOUR = (255, 255, 255)


def put_label(tile: np.ndarray, text: str) -> np.ndarray:
    """Write a short caption in white on a dark box in the tile's top-left corner."""
    tile = np.ascontiguousarray(tile)
    (w, h), base = cv2.getTextSize(text, FONT, TEXT_SCALE, 1)
    cv2.rectangle(tile, (0, 0), (w + 7, h + base + 6), (25, 25, 25), -1)
    cv2.putText(tile, text, (3, h + 3), FONT, TEXT_SCALE, TEXT_COLOUR, 1, cv2.LINE_AA)
    return tile


class Mark(NamedTuple):
    """One legend entry: how the mark is drawn (``swatch``, ``dot``, ``ring``, ``arrow`` or
    ``outline``), its RGB colour and what it means."""

    kind: str
    colour: tuple[int, int, int]
    text: str


def _draw_mark(strip: np.ndarray, mark: Mark, x: int, cy: int) -> None:
    if mark.kind == "swatch":
        cv2.rectangle(strip, (x, cy - 6), (x + 12, cy + 6), mark.colour, -1)
    elif mark.kind in ("dot", "ring"):
        cv2.circle(strip, (x + 6, cy), 4, mark.colour, -1 if mark.kind == "dot" else 1, cv2.LINE_AA)
    elif mark.kind == "arrow":
        cv2.arrowedLine(strip, (x, cy + 4), (x + 12, cy - 4), mark.colour, 1, cv2.LINE_AA,
                        tipLength=0.4)
    elif mark.kind == "outline":
        cv2.rectangle(strip, (x - 1, cy - 7), (x + 13, cy + 7), (90, 90, 90), -1)
        cv2.rectangle(strip, (x + 1, cy - 5), (x + 11, cy + 5), mark.colour, 1)
    else:
        raise ValueError(f"legend mark: unknown kind {mark.kind!r}")


def legend_strip(width: int, marks: Sequence[Mark], row: int = 24) -> np.ndarray:
    """RGB strip ``width`` wide, dark like the headers: each mark followed by its meaning,
    wrapped onto as many rows as the width needs."""
    placed: list[tuple[Mark, int, int]] = []
    x, y = 8, 0
    for mark in marks:
        (w, _), _ = cv2.getTextSize(mark.text, FONT, TEXT_SCALE, 1)
        entry = 18 + w
        if x > 8 and x + entry > width - 8:
            x, y = 8, y + 1
        placed.append((mark, x, y))
        x += entry + 22
    strip = np.full(((y + 1) * row + 4, width, 3), 40, np.uint8)
    for mark, x, y in placed:
        cy = 2 + y * row + row // 2
        _draw_mark(strip, mark, x, cy)
        cv2.putText(strip, mark.text, (x + 18, cy + 5), FONT, TEXT_SCALE, TEXT_COLOUR, 1,
                    cv2.LINE_AA)
    return strip


def encode_png(rgb: np.ndarray) -> bytes:
    """An RGB image as PNG file contents (zlib's strongest level: lossless, a quarter of the
    default level's bytes on the galleries)."""
    ok, buf = cv2.imencode(
        ".png", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 9]
    )
    if not ok:  # pragma: no cover
        raise ValueError("encode_png: encoding failed")
    return buf.tobytes()


def save_png(path: str | Path, rgb: np.ndarray) -> None:
    """Atomically write an RGB image as PNG."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(encode_png(rgb))
