"""Prepared records from C3DPO's pre-processed PASCAL3D+ keypoints and the PASCAL3D+ images.

Input (``pascal3d_train.json`` = train split, ``pascal3d_val.json`` = test split): the JSON is
``{"dataset": ..., "data": [entry, ...]}`` (a bare list of entries is accepted too). Each entry
holds, over the ``G = 124`` global keypoints of the 12 classes:

- ``kp_loc`` ``2 x G`` pixels, ``kp_vis`` ``G`` (1 = annotated visible), ``kp_loc_3d``
  ``3 x G`` (camera frame, x-y in the image's pixel frame, z depth, same units; evaluation
  ground truth only), ``class_mask`` ``G`` (the sample's class), ``kp_defined`` ``G`` (the
  keypoint exists on the sample's CAD model: the evaluation mask);
- ``p3d_info.p3d_class`` (class name) and ``p3d_info.bbox`` ``[x, y, w, h]`` (pixels);
- ``image_path`` or ``file_name``: the image, relative to ``image_root``.

Keypoint order: a class's keypoints are the indices where ``class_mask`` is 1, in increasing
order, taken to be the hull file's keypoints in the hull file's order (alphabetical for the
built-in ``pascal3d`` hulls, which makes C3DPO's own stick-figure indices join semantically
adjacent keypoints). The count is checked per class; the names cannot be read from the file.

Geometry (pixel centres as in :mod:`pipeline`: source pixel ``(u, v)`` is at ``(x, y) = (u, v)``):

- Crop: a square of ``side = round(bbox_enlarge * max(w, h))`` source pixels whose first pixel
  is ``(x0, y0) = (floor(cx - side / 2 + 0.5), floor(cy - side / 2 + 0.5))`` for the bbox
  centre ``(cx, cy) = (x + w / 2, y + h / 2)``; zero where it leaves the image; resized to
  ``image_size`` (area averaging when shrinking, bilinear when enlarging).
- ``pixel_scale = side / image_size`` source pixels per network pixel, so metrics computed on
  network coordinates times ``pixel_scale`` are in source pixels, as C3DPO reports them.
- 2D: ``x_net = (x_src - x0 + 0.5) / pixel_scale - 0.5`` (y alike): exact for the written image.
- 3D: x and y of ``kp_loc_3d`` are mapped like the 2D keypoints; ``z_net = z_src /
  pixel_scale`` (scaled into network pixel units, sign and origin as in the file; the metrics
  centre the depth). So ``(X_net - X'_net) * pixel_scale == X_src - X'_src`` for any two points.
- Undefined keypoints get zeros (the prepared schema needs finite values; masks exclude them).

Visibility (the ``visibility`` column): ``kp_vis`` and defined and inside the bbox enlarged the
way C3DPO's loader does it: every side moved out by ``(bbox_enlarge - 1)`` times the box's width
(left, right) or height (top, bottom), 10 % at the default 1.1 (C3DPO's
``bbox_kp_visibility``). This box is not the crop: along the longer bbox side the crop is
tighter, so a visible keypoint may lie slightly outside the network image.

Ground-truth segmentation (labeled and test samples alike) from the 2D keypoints and the visibility
only, never from ``kp_loc_3d``. Per keypoint of the class: *seen* when visible (as above) and inside
the crop; *truncated* when outside the C3DPO box, the crop or the source image (its visibility says
nothing about occlusion); *occluded* when defined and neither. Per plane of the hull: *drawn* when
all its vertices are defined (planes with an undefined vertex, e.g. the round top of a rectangular
table, do not exist for the sample and cover nothing); *visible* when drawn, none of its vertices is
occluded and at least one is seen. Each drawn plane's 2D polygon is filled (even-odd rule,
:func:`pipeline.ops.raster.render_planar_maps` masks, no depth). A pixel is then

- the plane's class (global plane ``p`` -> ``p + 1``) where exactly one visible plane covers it
  and the pixel shows the source image;
- 255 (ignore) where two or more visible planes cover it (their order is unknown without
  depth), where only drawn planes that are not visible cover it (hidden or uncertain), or where
  a drawn plane covers the zero padding outside the source image;
- 0 (background) where no drawn plane covers it.

Bad input stops with one line (:class:`pipeline.errors.DataError`) naming the file, the entry
index, the field and what was expected: missing or malformed fields, an unknown class, a class
mask whose keypoint count disagrees with the hull file or with another entry of the class, an
image path that is absolute, contains ``..`` or resolves outside ``image_root`` (symlinks
included), an unreadable image, a file that is missing or not valid JSON, an image root that
is not a directory. Entries of a PASCAL3D+ class the hull set lacks (``data.categories``) are
left out silently. Missing images are counted first: ``missing_images="stop"`` raises listing
the first few, ``"skip"`` leaves those entries out and prints one report line to stderr
(``tqdm.write``); the return value is the records only. One warning line (stderr) flags a file
whose hidden keypoints mostly have ``kp_loc == (0, 0)``: placeholders, not positions.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import cv2
import ijson
import numpy as np
from tqdm import tqdm

from pipeline import UNCERTAIN
from pipeline.data.prepared import CategoryRecords
from pipeline.data.split import choose_labeled
from pipeline.errors import DataError, UserError
from pipeline.hulls import CategoryHull, HullSet
from pipeline.ops.raster import render_planar_maps

__all__ = [
    "P3D_CLASSES",
    "CropWindow",
    "Pascal3DEntry",
    "Pascal3DSample",
    "Pascal3DScan",
    "c3dpo_box_visibility",
    "check_3d_frame",
    "checked_window",
    "crop_image",
    "crop_window",
    "frame_offsets",
    "pascal3d_chunks",
    "pascal3d_records",
    "plane_visibility",
    "resolve_image_path",
    "scan_pascal3d",
    "segmentation_from_keypoints",
]

# C3DPO's class order (dataset_configs.P3D_NUM_KEYPOINTS), the order of the 124-vector.
P3D_CLASSES = (
    "aeroplane",
    "car",
    "tvmonitor",
    "sofa",
    "motorbike",
    "diningtable",
    "chair",
    "bus",
    "bottle",
    "boat",
    "bicycle",
    "train",
)
PATH_FIELDS = ("image_path", "file_name")
MISSING_LISTED = 5  # missing images named in the error / report line


class Pascal3DEntry(NamedTuple):
    """One validated JSON entry, global arrays over the file's ``G`` keypoints."""

    index: int  # position in the file's entry list
    category: str
    image: str  # image path as written in the file
    kp_loc: np.ndarray  # (G, 2) float64 pixels
    kp_vis: np.ndarray  # (G,) bool
    kp_loc_3d: np.ndarray  # (G, 3) float64
    class_mask: np.ndarray  # (G,) bool
    kp_defined: np.ndarray  # (G,) bool
    bbox: np.ndarray  # (4,) float64 x, y, w, h


# ---------------------------------------------------------------------------------------------
# JSON


def _describe(value: object) -> str:
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError):
        return f"a ragged {type(value).__name__}"
    if arr.dtype.kind in "biuf":
        return f"shape {tuple(arr.shape)}" if arr.ndim else f"the number {value!r}"
    if isinstance(value, list):
        return f"a {'ragged or ' if arr.dtype == object else ''}non-numeric list"
    return f"a {type(value).__name__}"


def _array(entry: dict, field: str, shape: tuple[int, ...], where: str, mask: bool) -> np.ndarray:
    """``entry[field]`` as a numeric array of ``shape`` (0/1 values when ``mask``)."""
    if field not in entry:
        raise DataError(f"{where}: missing field {field}")
    value = entry[field]
    what = " x ".join(str(s) for s in shape)
    expected = f"{what} {'0/1 flags' if mask else 'numbers'}"
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError):
        arr = None
    kinds = "biuf" if mask else "iuf"
    if arr is None or arr.dtype.kind not in kinds or arr.shape != shape:
        raise DataError(f"{where}: field {field}: expected {expected}, got {_describe(value)}")
    if mask:
        if not np.isin(arr, (0, 1)).all():
            raise DataError(f"{where}: field {field}: expected {expected}, got other values")
        return arr.astype(bool)
    return arr.astype(np.float64)


def _top_level(path: Path) -> bytes:
    """The first non-blank byte of ``path`` (``b""`` when empty)."""
    with path.open("rb") as fh:
        while chunk := fh.read(4096):
            stripped = chunk.lstrip(b" \t\r\n\xef\xbb\xbf")
            if stripped:
                return stripped[:1]
    return b""


def _json_error(path: Path, exc: Exception) -> DataError:
    """One line for a file that is not valid JSON; line and column from :mod:`json` for files
    small enough to re-read (the streaming parser gives no position)."""
    if path.stat().st_size <= 64 << 20:
        try:
            json.loads(path.read_bytes())
        except json.JSONDecodeError as err:
            return DataError(
                f"{path}: not valid JSON (line {err.lineno}, column {err.colno}: {err.msg})"
            )
        except UnicodeDecodeError:
            return DataError(f"{path}: not valid JSON (not UTF-8 text)")
    return DataError(f"{path}: not valid JSON ({str(exc).splitlines()[0][:120]})")


def _stream_json(path: Path) -> Iterator[object]:
    """The entries of C3DPO's JSON one by one (``ijson``: the file is never held in memory)."""
    try:
        first = _top_level(path)
    except FileNotFoundError:
        raise DataError(f"{path}: no such file (expected C3DPO's pascal3d_*.json)") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror})") from None
    if first not in (b"[", b"{"):
        if not first:
            raise DataError(f"{path}: empty file (expected C3DPO's pascal3d_*.json)")
        try:  # a scalar (small) or not JSON at all (fails at the first byte)
            value = json.loads(path.read_bytes())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise _json_error(path, exc) from None
        raise DataError(
            f'{path}: expected {{"dataset": ..., "data": [entries]}} or a list of entries, '
            f"got {_describe(value)}"
        )
    prefix = "item" if first == b"[" else "data.item"
    count = 0
    try:
        with path.open("rb") as fh:
            for entry in ijson.items(fh, prefix, use_float=True):
                count += 1
                yield entry
    except (ijson.JSONError, UnicodeDecodeError, ValueError) as exc:
        raise _json_error(path, exc) from None
    if count == 0 and first == b"{":
        _check_data_field(path)


def _check_data_field(path: Path) -> None:
    """After no entry came out of ``{...}``: say whether ``data`` is missing or not a list."""
    with path.open("rb") as fh:
        for prefix, event, value in ijson.parse(fh, use_float=True):
            if prefix == "data" and event != "map_key":
                if event == "start_array":
                    return  # an empty list: the caller says "no entries"
                raise DataError(
                    f"{path}: field data: expected a list of entries, got "
                    f"{_describe(value) if event not in ('start_map',) else 'an object'}"
                )
    raise DataError(
        f'{path}: expected {{"dataset": ..., "data": [entries]}} or a list of entries, '
        "got an object without data"
    )


def _validate_entry(entry: object, i: int, path: Path, n_global: int | None) -> Pascal3DEntry:
    """One entry's fields, checked (global arrays over the file's ``G`` keypoints)."""
    where = f"{path}: entry {i}"
    if not isinstance(entry, dict):
        raise DataError(
            f"{where}: expected an object with kp_loc, kp_vis, ..., got {_describe(entry)}"
        )
    if n_global is None:
        cm = entry.get("class_mask")
        n_global = len(cm) if isinstance(cm, list) and cm else 124
    g = n_global
    kp_loc = _array(entry, "kp_loc", (2, g), where, mask=False).T
    kp_vis = _array(entry, "kp_vis", (g,), where, mask=True)
    kp_loc_3d = _array(entry, "kp_loc_3d", (3, g), where, mask=False).T
    class_mask = _array(entry, "class_mask", (g,), where, mask=True)
    kp_defined = _array(entry, "kp_defined", (g,), where, mask=True)
    info = entry.get("p3d_info")
    if not isinstance(info, dict):
        raise DataError(f"{where}: missing field p3d_info (an object with p3d_class, bbox)")
    category = info.get("p3d_class")
    if not isinstance(category, str) or not category:
        raise DataError(
            f"{where}: field p3d_info.p3d_class: expected a class name, got {category!r}"
        )
    bbox = _array(info, "bbox", (4,), f"{where}: p3d_info", mask=False)
    if not (np.all(np.isfinite(bbox)) and bbox[2] > 0 and bbox[3] > 0):
        raise DataError(
            f"{where}: field p3d_info.bbox: expected [x, y, w, h] with w, h > 0, "
            f"got {bbox.tolist()}"
        )
    image = next((entry[f] for f in PATH_FIELDS if f in entry), None)
    if not isinstance(image, str) or not image:
        raise DataError(
            f"{where}: missing field image_path (or file_name): expected the "
            f"image path relative to the image root, got {image!r}"
        )
    both = class_mask & kp_defined
    if not (np.all(np.isfinite(kp_loc[both])) and np.all(np.isfinite(kp_loc_3d[both]))):
        raise DataError(
            f"{where}: field kp_loc/kp_loc_3d: expected finite values for the "
            "defined keypoints of the class"
        )
    return Pascal3DEntry(
        i, category, image, kp_loc, kp_vis, kp_loc_3d, class_mask, kp_defined, bbox
    )


def _spans(idx: np.ndarray) -> str:
    """``[13, 14, 15, 20]`` -> ``"13-15, 20"`` (indices into the 124-vector)."""
    parts, start = [], None
    for i, v in enumerate(idx.tolist()):
        if start is None:
            start = v
        if i + 1 == len(idx) or idx[i + 1] != v + 1:
            parts.append(f"{start}" if start == v else f"{start}-{v}")
            start = None
    return ", ".join(parts) or "none"


def _class_index(
    e: Pascal3DEntry, hulls: HullSet, path: Path, indices: dict, first: dict
) -> np.ndarray | None:
    """The entry's class keypoint indices (checked against ``hulls`` and the class's first
    entry), or None for a PASCAL3D+ class that the run leaves out."""
    if e.category not in hulls.categories:
        if e.category in P3D_CLASSES:
            return None  # a PASCAL3D+ class left out of this run (data.categories)
        raise DataError(
            f"{path}: entry {e.index}: field p3d_info.p3d_class: unknown class "
            f"{e.category!r}; expected a PASCAL3D+ class or a class of hull set "
            f"{hulls.name!r} ({', '.join(dict.fromkeys(P3D_CLASSES + hulls.category_names))})"
        )
    idx = np.flatnonzero(e.class_mask)
    if e.category not in indices:
        k_z = hulls[e.category].num_keypoints
        if len(idx) != k_z:
            raise DataError(
                f"{path}: entry {e.index}: field class_mask: class {e.category} has "
                f"{len(idx)} keypoints in the file but {k_z} in hull set {hulls.name!r}"
            )
        indices[e.category], first[e.category] = idx, e.index
    elif not np.array_equal(idx, indices[e.category]):
        raise DataError(
            f"{path}: entry {e.index}: field class_mask: expected class {e.category}'s "
            f"keypoints {_spans(indices[e.category])} (as in entry {first[e.category]}), got "
            f"{_spans(idx)}"
        )
    return indices[e.category]


# ---------------------------------------------------------------------------------------------
# Images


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


def _read_image(path: Path, where: str, rel: str) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB."""
    try:
        raw = np.frombuffer(path.read_bytes(), np.uint8)
    except OSError as exc:
        raise DataError(f"{where}: field image_path: cannot read {rel} ({exc.strerror})") from None
    image = cv2.imdecode(raw, cv2.IMREAD_COLOR) if raw.size else None
    if image is None:
        raise DataError(
            f"{where}: field image_path: {rel} is not a readable image "
            "(corrupt or not an image file)"
        )
    return np.ascontiguousarray(image[..., ::-1])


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


#: The longest crop a box may ask for, in multiples of its image's longer side: the crop is
#: zero padded at full source resolution before it is resized, and a box that much larger than
#: its image cannot be around an object in it.
MAX_CROP_RATIO = 4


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


def _inside_image(window: CropWindow, height: int, width: int) -> np.ndarray:
    """``(size, size)`` bool: network pixels whose centre maps inside the source image."""
    centres = np.arange(window.size, dtype=np.float64)
    xs = (centres + 0.5) * window.scale + window.x0 - 0.5
    ys = (centres + 0.5) * window.scale + window.y0 - 0.5
    return ((ys >= -0.5) & (ys < height - 0.5))[:, None] & ((xs >= -0.5) & (xs < width - 0.5))[None]


# ---------------------------------------------------------------------------------------------
# Visibility and segmentation


def c3dpo_box_visibility(keypoints: np.ndarray, bbox: np.ndarray, enlarge: float) -> np.ndarray:
    """``(K, 2)`` source pixels -> ``(K,)`` bool: inside the bbox enlarged as C3DPO does.

    Every side moves out by ``(enlarge - 1)`` times the box's width or height (C3DPO's
    ``bbox_kp_visibility`` with ``ctx = 0.1`` at ``enlarge = 1.1``); the border is inside.
    """
    bx, by, bw, bh = (float(v) for v in bbox)
    m = enlarge - 1.0
    x, y = keypoints[:, 0], keypoints[:, 1]
    in_x = (x >= bx - m * bw) & (x <= bx + bw * (1 + m))
    in_y = (y >= by - m * bh) & (y <= by + bh * (1 + m))
    return in_x & in_y


def plane_visibility(
    cat: CategoryHull, defined: np.ndarray, seen: np.ndarray, truncated: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Drawn and visible planes of one sample from its keypoint states.

    Args:
        cat: the category's hull (``s_z`` planes over ``k_z`` keypoints).
        defined, seen, truncated: ``(k_z,)`` bool keypoint states (module docstring).

    Returns:
        ``drawn`` ``(s_z,)`` bool (every vertex defined) and ``visible`` ``(s_z,)`` bool (drawn,
        no vertex occluded, at least one vertex seen).
    """
    member = cat.plane_membership()  # (s_z, k_z)
    occluded = defined & ~seen & ~truncated
    drawn = ~(member & ~defined[None]).any(1)
    visible = drawn & ~(member & occluded[None]).any(1) & (member & seen[None]).any(1)
    return drawn, visible


def segmentation_from_keypoints(
    cat: CategoryHull,
    class_offset: int,
    keypoints_2d: np.ndarray,
    defined: np.ndarray,
    seen: np.ndarray,
    truncated: np.ndarray,
    inside_image: np.ndarray,
) -> np.ndarray:
    """Ground-truth planar segmentation of one sample (rule in the module docstring).

    Args:
        cat: the category's hull.
        class_offset: global planes before the category (``HullSet.class_offset``).
        keypoints_2d: ``(k_z, 2)`` network pixel coordinates (undefined ones are ignored).
        defined, seen, truncated: ``(k_z,)`` bool keypoint states.
        inside_image: ``(H, W)`` bool, pixels that show the source image (not zero padding).

    Returns:
        ``(H, W)`` uint8: 0 background, ``class_offset + p + 1`` for local plane p, 255 ignore.
    """
    height, width = inside_image.shape
    drawn, visible = plane_visibility(cat, defined, seen, truncated)
    maps = render_planar_maps(
        keypoints_2d[None].astype(np.float64),
        np.zeros((1, cat.num_keypoints)),
        cat.local_planes(),
        height,
        width,
        valid=defined[None].astype(bool),
        return_masks=True,
    )
    masks = maps.masks[0]  # (s_z, H, W) full masks, no occlusion
    covered = masks[drawn].any(0)
    n_visible = masks[visible].sum(0)
    labels = np.zeros((height, width), np.uint8)
    labels[covered] = UNCERTAIN
    if visible.any():
        which = np.flatnonzero(visible)[np.argmax(masks[visible], axis=0)]  # first covering
        single = (n_visible == 1) & inside_image
        labels[single] = (class_offset + 1 + which[single]).astype(np.uint8)
    return labels


# ---------------------------------------------------------------------------------------------
# Records


def _check_arguments(image_size: int, bbox_enlarge: float) -> None:
    if not isinstance(image_size, int) or image_size < 1:
        raise UserError(f"data.image_size: expected a positive integer, got {image_size!r}")
    if not bbox_enlarge >= 1.0:
        raise UserError(f"data.pascal3d.bbox_enlarge: expected a value >= 1, got {bbox_enlarge}")


def _listing(missing: list[tuple[int, str]]) -> str:
    shown = ", ".join(f"entry {i} {rel}" for i, rel in missing[:MISSING_LISTED])
    return shown + (", ..." if len(missing) > MISSING_LISTED else "")


class Pascal3DSample(NamedTuple):
    """An entry of the run reduced to its class's ``k_z`` keypoints (hull order)."""

    index: int  # position in the file's entry list
    category: str
    image: Path  # resolved image file
    rel: str  # image path as written in the file
    kp_loc: np.ndarray  # (k_z, 2) float64 pixels
    kp_vis: np.ndarray  # (k_z,) bool
    kp_loc_3d: np.ndarray  # (k_z, 3) float64
    kp_defined: np.ndarray  # (k_z,) bool
    bbox: np.ndarray  # (4,) float64 x, y, w, h


class Pascal3DScan(NamedTuple):
    """A validated JSON file: its samples by class (hull order), before any image is read."""

    path: Path
    split: str
    samples: dict[str, list[Pascal3DSample]]
    n_entries: int  # entries in the file, of every class

    @property
    def num_samples(self) -> int:
        return sum(len(v) for v in self.samples.values())


def scan_pascal3d(
    hulls: HullSet,
    json_path: str | Path,
    image_root: str | Path,
    split: str,
    missing_images: str = "stop",
) -> Pascal3DScan:
    """Stream and validate a C3DPO JSON file, resolve its image paths, check the 3D frame.

    Reads no image (only whether each file exists), and holds only the run's classes'
    keypoints per entry (a few hundred bytes), so a whole split is scanned in little memory.
    Errors are one line (:class:`DataError`); an empty file or one without an entry of the
    run's classes is an error.
    """
    if missing_images not in ("stop", "skip"):
        raise UserError(
            f"data.pascal3d.missing_images: expected 'stop' or 'skip', got {missing_images!r}"
        )
    json_path = Path(json_path)
    root = Path(image_root)
    if not root.is_dir():
        raise DataError(f"{root}: image root is not a directory (data.pascal3d.image_root)")
    root = root.resolve()
    indices: dict[str, np.ndarray] = {}
    first: dict[str, int] = {}
    kept: list[Pascal3DSample] = []
    missing: list[tuple[int, str]] = []
    n_entries, n_global = 0, None
    for i, raw in enumerate(_stream_json(json_path)):
        entry = _validate_entry(raw, i, json_path, n_global)
        n_entries, n_global = i + 1, len(entry.kp_vis)
        idx = _class_index(entry, hulls, json_path, indices, first)
        if idx is None:
            continue
        image = resolve_image_path(root, entry.image, f"{json_path}: entry {i}")
        if not image.is_file():
            missing.append((i, entry.image))
            if missing_images == "skip":
                continue
        kept.append(
            Pascal3DSample(
                i,
                entry.category,
                image,
                entry.image,
                entry.kp_loc[idx],
                entry.kp_vis[idx],
                entry.kp_loc_3d[idx],
                entry.kp_defined[idx],
                entry.bbox,
            )
        )
    if n_entries == 0:
        raise DataError(f"{json_path}: no entries (expected C3DPO's PASCAL3D+ entries)")
    n_run = len(kept) + (len(missing) if missing_images == "skip" else 0)
    if n_run == 0:
        raise DataError(
            f"{json_path}: none of its {n_entries} entries is of the run's classes "
            f"({', '.join(hulls.category_names)}); expected at least one"
        )
    if missing and missing_images == "stop":
        raise DataError(
            f"{json_path}: {len(missing)} of {n_run} images missing under {root}: "
            f"{_listing(missing)}; missing_images='skip' (data.pascal3d.missing_images) "
            "leaves them out"
        )
    if missing:
        tqdm.write(
            f"pascal3d {split}: skipped {len(missing)} of {n_run} entries whose image is "
            f"missing under {root}: {_listing(missing)}",
            file=sys.stderr,
        )
        if not kept:
            raise DataError(f"{json_path}: every image of the run's classes is missing")
    _warn_zero_hidden(json_path, kept)
    check_3d_frame(json_path, kept)
    samples = {c: [s for s in kept if s.category == c] for c in hulls.category_names}
    return Pascal3DScan(json_path, split, {c: v for c, v in samples.items() if v}, n_entries)


FRAME_TOLERANCE = 0.1  # median x-y offset of kp_loc_3d from kp_loc, as a share of the box side


def frame_offsets(samples: list[Pascal3DSample]) -> np.ndarray:
    """Per sample, the median over its visible defined keypoints of ``|kp_loc_3d[:2] - kp_loc|``
    divided by the longer bbox side (NaN without such keypoints)."""
    out = np.full(len(samples), np.nan)
    for row, s in enumerate(samples):
        use = s.kp_vis & s.kp_defined
        if use.any():
            offset = np.linalg.norm(s.kp_loc_3d[use, :2] - s.kp_loc[use], axis=1)
            out[row] = np.median(offset) / max(s.bbox[2], s.bbox[3])
    return out


def check_3d_frame(path: Path, samples: list[Pascal3DSample]) -> None:
    """Refuse a file whose ``kp_loc_3d`` x-y are not in ``kp_loc``'s pixel frame.

    C3DPO's evaluation (and ours) compares lifted 3D keypoints, whose x-y are the 2D keypoints,
    with ``kp_loc_3d``; this only measures shape when both share one frame. The test is on the
    median over the file of :func:`frame_offsets`, against :data:`FRAME_TOLERANCE` = 10 % of the
    box: annotation noise between the 2D clicks and the projected CAD keypoints is a few
    percent of the object, while another frame (normalised, centred, another scale) puts most
    keypoints a large share of the box away (docs/pascal3d.md, "3D frame").
    """
    offsets = frame_offsets(samples)
    if np.isnan(offsets).all():
        return
    median = float(np.nanmedian(offsets))
    if median > FRAME_TOLERANCE:
        worst = int(np.nanargmax(offsets))
        raise DataError(
            f"{path}: field kp_loc_3d: its x-y lie a median {median:.0%} of the box side away "
            f"from kp_loc over {int(np.isfinite(offsets).sum())} entries (entry "
            f"{samples[worst].index}: {offsets[worst]:.0%}); expected them in kp_loc's pixel "
            f"frame (within {FRAME_TOLERANCE:.0%}), as C3DPO's evaluation assumes"
        )


def _warn_zero_hidden(path: Path, samples: list[Pascal3DSample]) -> None:
    """One warning line when hidden keypoints' kp_loc look like placeholders (0, 0)."""
    hidden = zero = 0
    for s in samples:
        h = s.kp_defined & ~s.kp_vis
        hidden += int(h.sum())
        zero += int((h & (s.kp_loc == 0).all(1)).sum())
    if hidden and zero * 2 > hidden:
        tqdm.write(
            f"warning: {path}: {zero} of {hidden} defined keypoints marked invisible have kp_loc "
            "(0, 0); their 2D targets and plane outlines are then placeholders",
            file=sys.stderr,
        )


CHUNK = 64  # samples converted (and held as images) at a time


def pascal3d_chunks(
    hulls: HullSet,
    scan: Pascal3DScan,
    image_size: int,
    bbox_enlarge: float = 1.1,
    labeled_fraction: float | None = None,
    seed: int = 0,
    progress: bool = True,
    chunk: int = CHUNK,
) -> Iterator[CategoryRecords]:
    """Convert a scanned file's samples into prepared records, ``chunk`` samples at a time.

    Yields :class:`CategoryRecords` of at most ``chunk`` samples, class by class in the hull
    set's order: images ``(n, S, S, 3)``, keypoints_2d ``(n, k_z, 2)`` and keypoints_3d
    ``(n, k_z, 3)`` in network pixels, visibility / defined ``(n, k_z)``, segmentation
    ``(n, S, S)``, pixel_scale ``(n,)``. The labeled subset is drawn per class over its samples
    (:func:`choose_labeled`); ``labeled_fraction`` None: all labeled (test split). The progress
    bar is closed before an error propagates.
    """
    _check_arguments(image_size, bbox_enlarge)
    total = scan.num_samples
    with tqdm(total=total, desc=f"pascal3d {scan.split}", disable=not progress) as bar:
        for category, samples in scan.samples.items():
            n = len(samples)
            labeled = (
                choose_labeled(n, labeled_fraction, seed, category)
                if labeled_fraction is not None
                else np.ones(n, dtype=bool)
            )
            for start in range(0, n, chunk):
                part = samples[start : start + chunk]
                yield _class_records(
                    hulls,
                    category,
                    part,
                    labeled[start : start + chunk],
                    scan,
                    image_size,
                    bbox_enlarge,
                    bar,
                )


def pascal3d_records(
    hulls: HullSet,
    json_path: str | Path,
    image_root: str | Path,
    split: str,
    image_size: int,
    bbox_enlarge: float = 1.1,
    missing_images: str = "stop",
    labeled_fraction: float | None = None,
    seed: int = 0,
    progress: bool = True,
) -> list[CategoryRecords]:
    """One file converted whole: :func:`scan_pascal3d` then :func:`pascal3d_chunks`, one
    :class:`CategoryRecords` per class (for notebooks and tests; ``prepare`` streams)."""
    _check_arguments(image_size, bbox_enlarge)
    scan = scan_pascal3d(hulls, json_path, image_root, split, missing_images)
    chunks = pascal3d_chunks(
        hulls,
        scan,
        image_size,
        bbox_enlarge,
        labeled_fraction,
        seed,
        progress,
        chunk=max(1, scan.num_samples),
    )
    return list(chunks)


def _class_records(
    hulls: HullSet,
    category: str,
    samples: list[Pascal3DSample],
    labeled: np.ndarray,
    scan: Pascal3DScan,
    size: int,
    enlarge: float,
    bar: tqdm,
) -> CategoryRecords:
    cat = hulls[category]
    offset = hulls.class_offset(category)
    n, k = len(samples), cat.num_keypoints
    images = np.empty((n, size, size, 3), np.uint8)
    kp2 = np.zeros((n, k, 2), np.float32)
    kp3 = np.zeros((n, k, 3), np.float32)
    vis = np.zeros((n, k), bool)
    dfn = np.zeros((n, k), bool)
    seg = np.empty((n, size, size), np.uint8)
    scale = np.empty(n, np.float32)
    for row, s in enumerate(samples):
        where = f"{scan.path}: entry {s.index}"
        source = _read_image(s.image, where, s.rel)
        window, problem = checked_window(s.bbox, enlarge, size, *source.shape[:2])
        if problem:
            raise DataError(f"{where}: field p3d_info.bbox: {s.bbox.tolist()} {problem}")
        images[row] = crop_image(source, window)
        defined = s.kp_defined
        src2 = s.kp_loc
        net2 = window.to_network(src2)
        net3 = np.concatenate(
            [window.to_network(s.kp_loc_3d[:, :2]), s.kp_loc_3d[:, 2:] / window.scale], axis=1
        )
        height, width = source.shape[:2]
        in_box = c3dpo_box_visibility(src2, s.bbox, enlarge)
        in_crop = np.all((net2 >= -0.5) & (net2 < size - 0.5), axis=1)
        in_image = (
            (src2[:, 0] >= -0.5)
            & (src2[:, 0] < width - 0.5)
            & (src2[:, 1] >= -0.5)
            & (src2[:, 1] < height - 0.5)
        )
        visible = s.kp_vis & defined & in_box
        truncated = defined & ~(in_box & in_crop & in_image)
        seen = visible & ~truncated
        net2 = np.where(defined[:, None], net2, 0.0)
        seg[row] = segmentation_from_keypoints(
            cat, offset, net2, defined, seen, truncated, _inside_image(window, height, width)
        )
        kp2[row] = net2
        kp3[row] = np.where(defined[:, None], net3, 0.0)
        vis[row], dfn[row], scale[row] = visible, defined, window.scale
        bar.update()
    return CategoryRecords(
        sample_ids=[f"{scan.split}/{category}/{s.index:06d}" for s in samples],
        category=category,
        split=scan.split,
        is_labeled=labeled,
        images=images,
        keypoints_2d=kp2,
        visibility=vis,
        defined=dfn,
        keypoints_3d=kp3,
        segmentation=seg,
        pixel_scale=scale,
    )
