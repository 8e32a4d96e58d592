"""C3DPO's pre-processed PASCAL3D+ JSON, streamed entry by entry, each entry's fields checked.

The file (``pascal3d_train.json``, ``pascal3d_val.json``) is ``{"dataset": ..., "data":
[entry, ...]}`` (a bare list of entries is accepted too). Each entry holds, over the ``G = 124``
global keypoints of the 12 classes (:data:`P3D_CLASSES`):

- ``kp_loc`` ``2 x G`` pixels, ``kp_vis`` ``G`` (1 = annotated visible), ``kp_loc_3d``
  ``3 x G`` (camera frame, x-y in the image's pixel frame, z depth, same units; evaluation
  ground truth only), ``class_mask`` ``G`` (the sample's class), ``kp_defined`` ``G`` (the
  keypoint exists on the sample's CAD model: the evaluation mask);
- ``p3d_info.p3d_class`` (class name) and ``p3d_info.bbox`` ``[x, y, w, h]`` (pixels);
- ``image_path`` or ``file_name``: the image, relative to the image root.

:func:`stream_entries` yields the raw entries (``ijson``: the file is never held in memory);
:func:`validate_entry` checks one and returns it as a :class:`Pascal3DEntry` of ``(G, 2)`` /
``(G, 3)`` row-vector arrays. A missing or empty file, one that is not valid JSON or not of
this shape, and a missing or malformed field stop with one line (:class:`DataError`) naming the
file, the entry index, the field and what was expected.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import ijson
import numpy as np

from pipeline.errors import DataError

__all__ = ["P3D_CLASSES", "PATH_FIELDS", "Pascal3DEntry", "stream_entries", "validate_entry"]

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


def stream_entries(path: Path) -> Iterator[object]:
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


def validate_entry(entry: object, i: int, path: Path, n_global: int | None) -> Pascal3DEntry:
    """One entry's fields, checked (global arrays over the file's ``G`` keypoints).

    Args:
        entry: the raw entry, ``i``-th of the file ``path`` (for the messages).
        n_global: ``G`` of the entries before it; None for the first (``G`` is then the
            length of its ``class_mask``, 124 when that is unusable).
    """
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
