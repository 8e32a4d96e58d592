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
from pathlib import Path
from typing import NamedTuple

import cv2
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
    "c3dpo_box_visibility",
    "crop_image",
    "crop_window",
    "pascal3d_records",
    "plane_visibility",
    "read_entries",
    "resolve_image_path",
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


def _load_json(path: Path) -> list:
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: no such file (expected C3DPO's pascal3d_*.json)") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(
            f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None
    except UnicodeDecodeError:
        raise DataError(f"{path}: not valid JSON (not UTF-8 text)") from None
    if isinstance(data, dict) and "data" in data:
        data = data["data"]
    if not isinstance(data, list):
        raise DataError(
            f'{path}: expected {{"dataset": ..., "data": [entries]}} or a list of entries, '
            f"got {_describe(data)}"
        )
    return data


def read_entries(path: str | Path) -> list[Pascal3DEntry]:
    """Read and validate every entry of a C3DPO PASCAL3D+ JSON file (``G`` from entry 0)."""
    path = Path(path)
    data = _load_json(path)
    entries: list[Pascal3DEntry] = []
    n_global: int | None = None
    for i, entry in enumerate(data):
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
        entries.append(
            Pascal3DEntry(
                i, category, image, kp_loc, kp_vis, kp_loc_3d, class_mask, kp_defined, bbox
            )
        )
    return entries


def _class_indices(
    entries: list[Pascal3DEntry], hulls: HullSet, path: Path
) -> dict[str, np.ndarray]:
    """``{class: (k_z,) global indices}`` from the class masks, checked against ``hulls``."""
    indices: dict[str, np.ndarray] = {}
    first: dict[str, int] = {}
    for e in entries:
        if e.category not in hulls.categories:
            if e.category in P3D_CLASSES:
                continue  # a PASCAL3D+ class left out of this run (data.categories)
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
                f"{path}: entry {e.index}: field class_mask: differs from entry "
                f"{first[e.category]} of the same class {e.category}"
            )
    return indices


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


def _check_arguments(image_size: int, bbox_enlarge: float, missing_images: str) -> None:
    if not isinstance(image_size, int) or image_size < 1:
        raise UserError(f"data.image_size: expected a positive integer, got {image_size!r}")
    if not bbox_enlarge >= 1.0:
        raise UserError(f"data.pascal3d.bbox_enlarge: expected a value >= 1, got {bbox_enlarge}")
    if missing_images not in ("stop", "skip"):
        raise UserError(
            f"data.pascal3d.missing_images: expected 'stop' or 'skip', got {missing_images!r}"
        )


def _listing(missing: list[tuple[int, str]]) -> str:
    shown = ", ".join(f"entry {i} {rel}" for i, rel in missing[:MISSING_LISTED])
    return shown + (", ..." if len(missing) > MISSING_LISTED else "")


def _warn_zero_hidden(path: Path, entries: list[Pascal3DEntry], indices: dict) -> None:
    """One warning line when hidden keypoints' kp_loc look like placeholders (0, 0)."""
    hidden = zero = 0
    for e in entries:
        idx = indices[e.category]
        h = e.kp_defined[idx] & ~e.kp_vis[idx]
        hidden += int(h.sum())
        zero += int((h & (e.kp_loc[idx] == 0).all(1)).sum())
    if hidden and zero * 2 > hidden:
        tqdm.write(
            f"warning: {path}: {zero} of {hidden} defined keypoints marked invisible have kp_loc "
            "(0, 0); their 2D targets and plane outlines are then placeholders",
            file=sys.stderr,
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
    """Convert one C3DPO PASCAL3D+ JSON file and its images into prepared records.

    Args:
        hulls: the hull set of the run; entries of PASCAL3D+ classes it lacks are left out.
        json_path: ``pascal3d_train.json`` (train split) or ``pascal3d_val.json`` (test split).
        image_root: directory the entries' image paths are relative to.
        split: ``"train"`` or ``"test"`` (sample ids ``{split}/{class}/{entry index:06d}``).
        image_size: network image side in pixels.
        bbox_enlarge: crop side / longer bbox side; also C3DPO's visibility box (module doc).
        missing_images: ``"stop"`` (raise) or ``"skip"`` (leave out, report on stderr).
        labeled_fraction: share of each class's samples with labels (:func:`choose_labeled`,
            over the class's kept entries in file order); None: all labeled (test split).
        seed: labeled-subset seed.
        progress: show a progress bar.

    Returns:
        one :class:`CategoryRecords` per class with samples, in the hull set's class order:
        images ``(n, S, S, 3)``, keypoints_2d ``(n, k_z, 2)`` and keypoints_3d ``(n, k_z, 3)``
        in network pixels, visibility / defined ``(n, k_z)``, segmentation ``(n, S, S)``,
        pixel_scale ``(n,)``.
    """
    _check_arguments(image_size, bbox_enlarge, missing_images)
    json_path = Path(json_path)
    root = Path(image_root)
    if not root.is_dir():
        raise DataError(f"{root}: image root is not a directory (data.pascal3d.image_root)")
    root = root.resolve()
    entries = read_entries(json_path)
    indices = _class_indices(entries, hulls, json_path)
    entries = [e for e in entries if e.category in indices]

    paths: dict[int, Path] = {}
    missing: list[tuple[int, str]] = []
    for e in entries:
        p = resolve_image_path(root, e.image, f"{json_path}: entry {e.index}")
        if p.is_file():
            paths[e.index] = p
        else:
            missing.append((e.index, e.image))
    if missing and missing_images == "stop":
        raise DataError(
            f"{json_path}: {len(missing)} of {len(entries)} images missing under {root}: "
            f"{_listing(missing)}; missing_images='skip' (data.pascal3d.missing_images) "
            "leaves them out"
        )
    if missing:
        tqdm.write(
            f"pascal3d {split}: skipped {len(missing)} of {len(entries)} entries whose image is "
            f"missing under {root}: {_listing(missing)}",
            file=sys.stderr,
        )
        entries = [e for e in entries if e.index in paths]
    _warn_zero_hidden(json_path, entries, indices)

    by_class = {c: [e for e in entries if e.category == c] for c in hulls.category_names}
    bar = tqdm(total=len(entries), desc=f"pascal3d {split}", disable=not progress)
    records = []
    for category, group in by_class.items():
        if not group:
            continue
        records.append(
            _class_records(
                hulls,
                category,
                group,
                indices[category],
                paths,
                split,
                image_size,
                bbox_enlarge,
                labeled_fraction,
                seed,
                json_path,
                bar,
            )
        )
    bar.close()
    return records


def _class_records(
    hulls: HullSet,
    category: str,
    group: list[Pascal3DEntry],
    idx: np.ndarray,
    paths: dict[int, Path],
    split: str,
    size: int,
    enlarge: float,
    labeled_fraction: float | None,
    seed: int,
    json_path: Path,
    bar: tqdm,
) -> CategoryRecords:
    cat = hulls[category]
    offset = hulls.class_offset(category)
    n, k = len(group), cat.num_keypoints
    images = np.empty((n, size, size, 3), np.uint8)
    kp2 = np.zeros((n, k, 2), np.float32)
    kp3 = np.zeros((n, k, 3), np.float32)
    vis = np.zeros((n, k), bool)
    dfn = np.zeros((n, k), bool)
    seg = np.empty((n, size, size), np.uint8)
    scale = np.empty(n, np.float32)
    for row, e in enumerate(group):
        where = f"{json_path}: entry {e.index}"
        source = _read_image(paths[e.index], where, e.image)
        window = crop_window(e.bbox, enlarge, size)
        images[row] = crop_image(source, window)
        defined = e.kp_defined[idx]
        src2 = e.kp_loc[idx]
        net2 = window.to_network(src2)
        net3 = np.concatenate(
            [window.to_network(e.kp_loc_3d[idx, :2]), e.kp_loc_3d[idx, 2:] / window.scale], axis=1
        )
        height, width = source.shape[:2]
        in_box = c3dpo_box_visibility(src2, e.bbox, enlarge)
        in_crop = np.all((net2 >= -0.5) & (net2 < size - 0.5), axis=1)
        in_image = (
            (src2[:, 0] >= -0.5)
            & (src2[:, 0] < width - 0.5)
            & (src2[:, 1] >= -0.5)
            & (src2[:, 1] < height - 0.5)
        )
        visible = e.kp_vis[idx] & defined & in_box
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
    labeled = (
        choose_labeled(n, labeled_fraction, seed, category)
        if labeled_fraction is not None
        else np.ones(n, dtype=bool)
    )
    return CategoryRecords(
        sample_ids=[f"{split}/{category}/{e.index:06d}" for e in group],
        category=category,
        split=split,
        is_labeled=labeled,
        images=images,
        keypoints_2d=kp2,
        visibility=vis,
        defined=dfn,
        keypoints_3d=kp3,
        segmentation=seg,
        pixel_scale=scale,
    )
