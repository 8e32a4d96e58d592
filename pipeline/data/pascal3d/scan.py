"""A C3DPO JSON file scanned: its entries of the run's classes reduced to their keypoints, image
paths resolved, the 3D frame checked, before any image is read.

Keypoint order: a class's keypoints are the indices where ``class_mask`` is 1, in increasing
order, taken to be the hull file's keypoints in the hull file's order (alphabetical for the
built-in ``pascal3d`` hulls, which makes C3DPO's own stick-figure indices join semantically
adjacent keypoints). The count is checked per class; the names cannot be read from the file.

Bad input stops with one line (:class:`DataError`) naming the file, the entry index, the field
and what was expected (besides :mod:`~pipeline.data.pascal3d.c3dpo_json`'s checks): an unknown
class, a class mask whose keypoint count disagrees with the hull file or with another entry of
the class, a refused image path (:mod:`~pipeline.data.pascal3d.images`), an image root that is
not a directory, ``kp_loc_3d`` outside ``kp_loc``'s pixel frame (:func:`check_3d_frame`).
Entries of a PASCAL3D+ class the hull set lacks (``data.categories``) are left out silently.
Missing images are counted first: ``missing_images="stop"`` raises listing the first few,
``"skip"`` leaves those entries out and prints one report line to stderr (``tqdm.write``). One
warning line (stderr) flags a file whose hidden keypoints mostly have ``kp_loc == (0, 0)``:
placeholders, not positions.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
from tqdm import tqdm

from pipeline.data.pascal3d.c3dpo_json import (
    P3D_CLASSES,
    Pascal3DEntry,
    stream_entries,
    validate_entry,
)
from pipeline.data.pascal3d.images import resolve_image_path
from pipeline.errors import DataError, UserError
from pipeline.hulls import HullSet

__all__ = [
    "FRAME_TOLERANCE",
    "Pascal3DSample",
    "Pascal3DScan",
    "check_3d_frame",
    "frame_offsets",
    "scan_pascal3d",
]

MISSING_LISTED = 5  # missing images named in the error / report line
FRAME_TOLERANCE = 0.1  # median x-y offset of kp_loc_3d from kp_loc, as a share of the box side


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


def _listing(missing: list[tuple[int, str]]) -> str:
    shown = ", ".join(f"entry {i} {rel}" for i, rel in missing[:MISSING_LISTED])
    return shown + (", ..." if len(missing) > MISSING_LISTED else "")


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
    for i, raw in enumerate(stream_entries(json_path)):
        entry = validate_entry(raw, i, json_path, n_global)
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
