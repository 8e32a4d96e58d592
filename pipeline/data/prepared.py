"""The prepared dataset: ``data/prepared/{train,test}.parquet``, schema ``prepared`` v1.

One row per sample; per-sample keypoint arrays are the sample's **category-local** keypoints
(``k_z`` of them, in the hull set's order), flattened row-major:

==================  ==================  ====================================================
column              type                meaning
==================  ==================  ====================================================
sample_id           string              unique id, e.g. ``train/car/000012``
category            string              category name (a category of the hull set)
split               string              ``train`` or ``test``
is_labeled          bool                the sample's 2D keypoints may be used for training
image_png           binary              RGB image, PNG, ``image_size`` square
keypoints_2d        list<float32>       ``k_z * 2``: x, y in pixels (OpenCV centres)
visibility          list<bool>          ``k_z``: visible (depth test / dataset flag)
defined             list<bool>          ``k_z``: the keypoint exists (evaluation mask)
keypoints_3d        list<float32>       ``k_z * 3``: camera frame, pixel units, z = depth
segmentation_png    binary              uint8 planar map, 0 background, global plane p -> p+1
pixel_scale         float32             source-image pixels per network pixel (metrics)
==================  ==================  ====================================================

File metadata (``pph.extra``): ``hulls`` (name), ``hulls_digest`` (sha256 of the exported hull
file), ``image_size``, ``categories``, ``source``.

:func:`load_prepared` decodes a file into dense **global** arrays (``k = sum k_z``) ready for
training, checking the metadata against the hull set in use.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pyarrow as pa

from pipeline.data.parquet import open_table, read_table
from pipeline.data.png import decode_png, encode_png
from pipeline.errors import DataError
from pipeline.hulls import HullSet, dump_hulls

SCHEMA_NAME = "prepared"
SCHEMA_VERSION = 1
SCHEMA = pa.schema(
    [
        ("sample_id", pa.string()),
        ("category", pa.string()),
        ("split", pa.string()),
        ("is_labeled", pa.bool_()),
        ("image_png", pa.binary()),
        ("keypoints_2d", pa.list_(pa.float32())),
        ("visibility", pa.list_(pa.bool_())),
        ("defined", pa.list_(pa.bool_())),
        ("keypoints_3d", pa.list_(pa.float32())),
        ("segmentation_png", pa.binary()),
        ("pixel_scale", pa.float32()),
    ]
)


def hulls_digest(hulls: HullSet) -> str:
    return hashlib.sha256(dump_hulls(hulls).encode()).hexdigest()[:16]


def image_digests(images: np.ndarray) -> list[str]:
    """Per image of ``(N, H, W, C)`` uint8 ``images`` a 16-hex-digit BLAKE2b digest of its
    pixels and shape: what ties an artifact's row to the image it was made from (a sample id
    names a category's n-th sample whatever the data settings; its image depends on them)."""
    images = np.ascontiguousarray(images, dtype=np.uint8)
    shape = repr(images.shape[1:]).encode()
    return [hashlib.blake2b(shape + image.tobytes(), digest_size=8).hexdigest()
            for image in images]


class CategoryRecords(NamedTuple):
    """Samples of one category in local keypoint order, ready to become rows."""

    sample_ids: list[str]
    category: str
    split: str
    is_labeled: np.ndarray  # (n,) bool
    images: np.ndarray  # (n, H, W, 3) uint8
    keypoints_2d: np.ndarray  # (n, k_z, 2) float32 pixels
    visibility: np.ndarray  # (n, k_z) bool
    defined: np.ndarray  # (n, k_z) bool
    keypoints_3d: np.ndarray  # (n, k_z, 3) float32
    segmentation: np.ndarray  # (n, H, W) uint8
    pixel_scale: np.ndarray  # (n,) float32


def records_to_table(records: list[CategoryRecords]) -> pa.Table:
    """Concatenate per-category records into one table of schema :data:`SCHEMA`."""
    cols: dict[str, list] = {f.name: [] for f in SCHEMA}
    for r in records:
        n = len(r.sample_ids)
        cols["sample_id"] += r.sample_ids
        cols["category"] += [r.category] * n
        cols["split"] += [r.split] * n
        cols["is_labeled"] += r.is_labeled.tolist()
        cols["image_png"] += [encode_png(im) for im in r.images]
        cols["keypoints_2d"] += list(r.keypoints_2d.reshape(n, -1).astype(np.float32))
        cols["visibility"] += list(r.visibility.astype(bool))
        cols["defined"] += list(r.defined.astype(bool))
        cols["keypoints_3d"] += list(r.keypoints_3d.reshape(n, -1).astype(np.float32))
        cols["segmentation_png"] += [encode_png(s) for s in r.segmentation]
        cols["pixel_scale"] += r.pixel_scale.astype(np.float32).tolist()
    arrays = [pa.array(cols[f.name], type=f.type) for f in SCHEMA]
    return pa.Table.from_arrays(arrays, schema=SCHEMA)


def write_prepared(
    path: str | Path,
    records: Iterable[CategoryRecords],
    hulls: HullSet,
    image_size: int,
    source: str,
) -> tuple[int, int]:
    """Write ``records`` (any iterable, e.g. a generator of chunks) to ``path``, streaming: rows
    are PNG-encoded chunk by chunk and written in row groups, so memory does not grow with the
    number of samples. Returns (rows, labeled rows); zero rows is an error (nothing written)."""
    extra = {
        "hulls": hulls.name,
        "hulls_digest": hulls_digest(hulls),
        "image_size": image_size,
        "categories": list(hulls.category_names),
        "source": source,
    }
    n_labeled = 0
    with open_table(path, SCHEMA, SCHEMA_NAME, SCHEMA_VERSION, extra) as writer:
        for chunk in records:
            writer.write(records_to_table([chunk]))
            n_labeled += int(chunk.is_labeled.sum())
        if writer.num_rows == 0:
            raise DataError(f"{path}: no samples to write (expected at least one)")
    return writer.num_rows, n_labeled


class PreparedData(NamedTuple):
    """Decoded samples with **global** keypoint arrays (``K = hulls.num_keypoints``)."""

    sample_ids: list[str]
    categories: list[str]  # (N,) category names
    category_index: np.ndarray  # (N,) int64 index into hulls.category_names
    split: list[str]
    is_labeled: np.ndarray  # (N,) bool
    images: np.ndarray  # (N, H, W, 3) uint8
    keypoints_2d: np.ndarray  # (N, K, 2) float32 pixels, 0 outside the category
    visibility: np.ndarray  # (N, K) bool
    defined: np.ndarray  # (N, K) bool, False outside the category
    keypoints_3d: np.ndarray  # (N, K, 3) float32
    segmentation: np.ndarray  # (N, H, W) uint8
    pixel_scale: np.ndarray  # (N,) float32

    def __len__(self) -> int:
        return len(self.sample_ids)

    def replace(self, **changes) -> PreparedData:
        """A copy with the named fields replaced (NamedTuple's own ``_replace`` fails here: it
        checks the result's ``len``, which is the sample count, not the field count)."""
        unknown = set(changes) - set(self._fields)
        if unknown:
            raise ValueError(f"PreparedData has no field {', '.join(sorted(unknown))}")
        return PreparedData(**{**self._asdict(), **changes})

    def subset(self, index: np.ndarray) -> PreparedData:
        index = np.asarray(index)
        pick = index.tolist() if index.dtype != bool else np.flatnonzero(index).tolist()
        return PreparedData(
            [self.sample_ids[i] for i in pick],
            [self.categories[i] for i in pick],
            self.category_index[pick],
            [self.split[i] for i in pick],
            self.is_labeled[pick],
            self.images[pick],
            self.keypoints_2d[pick],
            self.visibility[pick],
            self.defined[pick],
            self.keypoints_3d[pick],
            self.segmentation[pick],
            self.pixel_scale[pick],
        )


def class_masks(data: PreparedData, hulls: HullSet) -> np.ndarray:
    """``(N, K)`` bool: keypoint ``k`` belongs to sample ``n``'s category (the networks'
    ``class_mask``, the paper's zeta_z)."""
    return hulls.keypoint_category()[None, :] == data.category_index[:, None]


def load_prepared(path: str | Path, hulls: HullSet) -> PreparedData:
    """Read and decode a prepared Parquet file, checking it against ``hulls``."""
    path = Path(path)
    table, extra = read_table(path, SCHEMA_NAME, SCHEMA_VERSION, SCHEMA)
    if extra.get("hulls_digest") != hulls_digest(hulls):
        raise DataError(
            f"{path}: field hulls_digest: written with hull set {extra.get('hulls')!r} "
            f"({extra.get('hulls_digest')}), expected {hulls.name!r} ({hulls_digest(hulls)}); "
            "re-run prepare"
        )
    size = int(extra["image_size"])
    n, k = table.num_rows, hulls.num_keypoints
    if n == 0:
        raise DataError(f"{path}: no samples (expected at least one row; re-run prepare)")
    cols = table.to_pydict()
    kp2 = np.zeros((n, k, 2), np.float32)
    kp3 = np.zeros((n, k, 3), np.float32)
    vis = np.zeros((n, k), bool)
    dfn = np.zeros((n, k), bool)
    images = np.empty((n, size, size, 3), np.uint8)
    seg = np.empty((n, size, size), np.uint8)
    cat_index = np.empty(n, np.int64)
    for i in range(n):
        cat = cols["category"][i]
        sid = cols["sample_id"][i]
        if cat not in hulls.categories:
            raise DataError(
                f"{path}: row {sid}: field category: {cat!r} is not in hull set {hulls.name!r}"
            )
        sl = hulls.keypoint_slice(cat)
        kz = sl.stop - sl.start
        a2, a3 = cols["keypoints_2d"][i], cols["keypoints_3d"][i]
        if (
            len(a2) != 2 * kz
            or len(a3) != 3 * kz
            or len(cols["visibility"][i]) != kz
            or len(cols["defined"][i]) != kz
        ):
            raise DataError(
                f"{path}: row {sid}: keypoint arrays do not have {kz} keypoints of {cat}"
            )
        kp2[i, sl] = np.asarray(a2, np.float32).reshape(kz, 2)
        kp3[i, sl] = np.asarray(a3, np.float32).reshape(kz, 3)
        vis[i, sl] = cols["visibility"][i]
        dfn[i, sl] = cols["defined"][i]
        images[i] = decode_png(
            cols["image_png"][i], 3, (size, size), f"{path}: row {sid}: image_png"
        )
        seg[i] = decode_png(
            cols["segmentation_png"][i], 1, (size, size), f"{path}: row {sid}: segmentation_png"
        )
        cat_index[i] = hulls.category_index(cat)
    if not (np.all(np.isfinite(kp2)) and np.all(np.isfinite(kp3))):
        raise DataError(f"{path}: keypoints_2d/keypoints_3d: non-finite values")
    return PreparedData(
        cols["sample_id"],
        cols["category"],
        cat_index,
        cols["split"],
        np.asarray(cols["is_labeled"], bool),
        images,
        kp2,
        vis,
        dfn,
        kp3,
        seg,
        np.asarray(cols["pixel_scale"], np.float32),
    )


def load_unlabeled(path: str | Path, hulls: HullSet) -> PreparedData:
    """The unlabeled samples of a prepared file (what a recursion pseudo-labels), in file order."""
    prepared = load_prepared(path, hulls)
    return prepared.subset(~prepared.is_labeled)
