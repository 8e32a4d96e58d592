"""Typed access to the pseudo-label artifacts of a recursion (``data/<rK>/{mc,filtered,targets}/``).

One pair per artifact: :func:`write_mc` / :func:`read_mc` (:class:`MCRows`),
:func:`write_filtered` / :func:`read_filtered` (:class:`FilteredRows`), :func:`write_targets` /
:func:`read_targets` (:class:`TargetRows`). A writer takes rows in any order and the prepared
data they were made from, and writes the artifact (or, given a staged
:class:`~pipeline.runtime.distributed.Shard`, its part); a reader returns the rows of a
:class:`~pipeline.data.prepared.PreparedData`'s samples, in its order, and writing what it read
gives the same bytes. The columns, the schema version, the Parquet parts and the shards are
:mod:`pipeline.pseudo.store`'s; :func:`~pipeline.pseudo.store.read_artifact` (the raw tables)
and :func:`~pipeline.pseudo.store.merge_shards` (a sharded stage's last step) are importable from
here too.

Every row carries ``image_digest``, the digest of the sample's prepared image
(:func:`pipeline.data.prepared.image_digests`): the readers refuse a row whose image is not the
one of the prepared data they are given (a sample id names a category's n-th sample whatever
the data settings, so an artifact of one data preparation would otherwise pass for another's).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import pyarrow as pa

from pipeline.data.png import decode_png, encode_png
from pipeline.data.prepared import PreparedData, image_digests
from pipeline.errors import DataError
from pipeline.hulls import HullSet
from pipeline.pseudo.store import SCHEMAS, merge_shards, read_artifact, write_artifact

if TYPE_CHECKING:
    from pipeline.runtime.distributed import Shard

__all__ = [
    "FILTERED_MAPS",
    "FilteredRows",
    "MCRows",
    "TargetRows",
    "align",
    "decode_maps",
    "local_to_global",
    "merge_shards",
    "read_artifact",
    "read_filtered",
    "read_mc",
    "read_pseudo_for_training",
    "read_targets",
    "write_filtered",
    "write_mc",
    "write_targets",
]


class MCRows(NamedTuple):
    """Rows of the ``mc`` artifact, decoded (keypoints category-local, in pixels)."""

    sample_ids: list[str]
    categories: list[str]
    keypoints_2d: list[np.ndarray]  # N arrays (k_z, 2) float32 pixels
    keypoints_3d: list[np.ndarray]  # N arrays (k_z, 3) float32: x-y pixels, z depth
    labels: np.ndarray  # (N, H, W) uint8: M, most probable class by mean softmax
    certain: np.ndarray  # (N, H, W) bool: Welch p < alpha
    p_value: np.ndarray | None  # (N, H, W) float32 (stored as float16); None: not read
    mean_prob: np.ndarray | None  # (N, H, W) float32: mean softmax of M (round(x255)); None


class FilteredRows(NamedTuple):
    """Rows of the ``filtered`` artifact, decoded."""

    sample_ids: list[str]
    categories: list[str]
    pseudo_labels: np.ndarray | None  # (N, H, W) uint8, 255 uncertain: L_E, trains T_S
    search_labels: np.ndarray | None  # (N, H, W) uint8: L_E before plane agreement (search)
    direction: np.ndarray  # (N,) int8: +1 predicted depth, -1 reversed
    plane_visible: list[np.ndarray]  # N arrays (s_z,) bool
    agreement: np.ndarray  # (N, 2) float32: plane agreement, predicted and reversed depth


class TargetRows(NamedTuple):
    """Rows of the ``targets`` artifact, decoded (keypoints category-local, in pixels)."""

    sample_ids: list[str]
    categories: list[str]
    targets: list[np.ndarray]  # N arrays (k_z, 2) float32 pixels
    chosen_plane: list[np.ndarray]  # N arrays (k_z,) int16: local plane index, -1 none
    chosen_candidate: list[np.ndarray]  # N arrays (k_z,) int16: 0 reference map, -1 none
    iou: list[np.ndarray]  # N arrays (k_z,) float32, NaN none
    moved: list[np.ndarray]  # N arrays (k_z,) bool


def align(table: pa.Table, data: PreparedData, directory: Path) -> np.ndarray:
    """Row index of every sample of ``data`` in ``table``; DataError if any is missing or its
    row was made from another image than ``data``'s."""
    ids = table.column("sample_id").to_pylist()
    where = {s: i for i, s in enumerate(ids)}
    missing = [s for s in data.sample_ids if s not in where]
    if missing:
        raise DataError(
            f"{directory}: field sample_id: {len(missing)} unlabeled samples missing "
            f"(first {missing[0]}); re-run the stage that writes it"
        )
    index = np.asarray([where[s] for s in data.sample_ids], dtype=np.int64)
    stored = table.column("image_digest").take(pa.array(index)).to_pylist()
    other = [i for i, (a, b) in enumerate(zip(stored, image_digests(data.images), strict=True))
             if a != b]
    if other:
        raise DataError(
            f"{directory}: field image_digest: {len(other)} of {len(data)} samples were made "
            f"from other images than the prepared data given (first {data.sample_ids[other[0]]}"
            "; the data was prepared with other settings?); re-run the stage that writes it "
            "on this data"
        )
    return index


def _digests_of_rows(sample_ids: list[str], data: PreparedData) -> list[str]:
    """The image digest of each of ``sample_ids``, taken from ``data``'s samples."""
    where = {s: i for i, s in enumerate(data.sample_ids)}
    absent = [s for s in sample_ids if s not in where]
    if absent:
        raise ValueError(f"rows of samples not in the data given (first {absent[0]})")
    return image_digests(data.images[[where[s] for s in sample_ids]])


def local_to_global(
    values: list,
    data: PreparedData,
    hulls: HullSet,
    dim: int,
    fill: float = np.nan,
    dtype=np.float32,
) -> np.ndarray:
    """Per-sample local arrays (flattened or ``(k_z, dim)``) -> ``(N, K, dim)`` global
    (``fill`` outside each sample's category)."""
    out = np.full((len(data), hulls.num_keypoints, dim), fill, dtype=dtype)
    for i, (category, value) in enumerate(zip(data.categories, values, strict=True)):
        own = hulls.keypoint_slice(category)
        local = np.asarray(value, dtype=dtype).reshape(-1, dim)
        if local.shape[0] != own.stop - own.start:
            raise DataError(
                f"sample {data.sample_ids[i]}: expected {own.stop - own.start} keypoints of "
                f"{category}"
            )
        out[i, own] = local
    return out


def decode_maps(values: list, data: PreparedData, column: str, directory: Path) -> np.ndarray:
    """The PNG maps ``values`` of ``data``'s samples -> ``(N, H, W)`` uint8 (DataError naming
    the row and ``column`` for a map that does not decode to the image size)."""
    size = data.images.shape[1]
    return (
        np.stack(
            [
                decode_png(png, 1, (size, size), f"{directory}: row {sample_id}: {column}")
                for png, sample_id in zip(values, data.sample_ids, strict=True)
            ]
        )
        if values
        else np.zeros((0, size, size), np.uint8)
    )


def _aligned_columns(
    directory: Path, kind: str, data: PreparedData, names: tuple[str, ...] | None = None
) -> dict[str, list]:
    """Columns ``names`` (default: all but sample_id, category, image_digest) of artifact
    ``kind``, rows of
    ``data``'s samples; the other columns are never converted."""
    table, _ = read_artifact(directory, kind)
    index = pa.array(align(table, data, directory))
    names = SCHEMAS[kind].names[3:] if names is None else names
    return {name: table.column(name).take(index).to_pylist() for name in names}


def _per_keypoint(values: list, dim: int, dtype: type, column: str, data: PreparedData,
                  hulls: HullSet, directory: Path) -> list[np.ndarray]:
    """Per sample a ``(k_z, dim)`` array (``(k_z,)`` for ``dim`` 0) of the flattened ``values``;
    DataError naming the row when a sample has not its category's ``k_z`` keypoints."""
    out = []
    for value, sample_id, category in zip(values, data.sample_ids, data.categories, strict=True):
        k = hulls[category].num_keypoints
        if len(value) != k * max(dim, 1):
            raise DataError(
                f"{directory}: row {sample_id}: field {column}: expected {k} keypoints of "
                f"{category}, got {len(value) / max(dim, 1):g}"
            )
        array = np.asarray(value, dtype)
        out.append(array.reshape(k, dim) if dim else array)
    return out


def write_mc(out: Path, rows: MCRows, data: PreparedData, extra: dict,
             shard: Shard | None = None) -> Path:
    """Write ``rows``, made from ``data``'s images, as the ``mc`` artifact ``out`` (or
    ``shard``'s staged part)."""
    columns = {
        "sample_id": rows.sample_ids,
        "category": rows.categories,
        "image_digest": _digests_of_rows(rows.sample_ids, data),
        "keypoints_2d": [k.reshape(-1).astype(np.float32) for k in rows.keypoints_2d],
        "keypoints_3d": [k.reshape(-1).astype(np.float32) for k in rows.keypoints_3d],
        "labels_png": [encode_png(m) for m in rows.labels],
        "certain_png": [encode_png(c.astype(np.uint8)) for c in rows.certain],
        "p_value_f16": [p.astype("<f2").tobytes() for p in rows.p_value],
        "mean_prob_png": [encode_png(np.round(m * 255).astype(np.uint8)) for m in rows.mean_prob],
    }
    return write_artifact(out, "mc", columns, extra, shard)


def read_mc(
    directory: Path, data: PreparedData, hulls: HullSet, probabilities: bool = False
) -> MCRows:
    """The ``mc`` artifact in ``directory``, rows of ``data``'s samples in its order; the
    p-value and mean-probability maps (full resolution, nobody downstream reads them) only with
    ``probabilities``, else None."""
    names = ("keypoints_2d", "keypoints_3d", "labels_png", "certain_png")
    if probabilities:
        names += ("p_value_f16", "mean_prob_png")
    columns = _aligned_columns(directory, "mc", data, names)
    size = data.images.shape[1]
    p_value = mean_prob = None
    if probabilities:
        maps = []
        for value, sample_id in zip(columns["p_value_f16"], data.sample_ids, strict=True):
            if len(value) != 2 * size * size:
                raise DataError(f"{directory}: row {sample_id}: field p_value_f16: expected "
                                f"{size * size} float16 values, got {len(value) / 2:g}")
            maps.append(np.frombuffer(value, "<f2").reshape(size, size))
        p_value = np.asarray(maps, np.float32).reshape(len(data), size, size)
        mean_prob = decode_maps(columns["mean_prob_png"], data, "mean_prob_png", directory)
        mean_prob = mean_prob.astype(np.float32) / np.float32(255)
    return MCRows(
        list(data.sample_ids),
        list(data.categories),
        _per_keypoint(columns["keypoints_2d"], 2, np.float32, "keypoints_2d", data, hulls,
                      directory),
        _per_keypoint(columns["keypoints_3d"], 3, np.float32, "keypoints_3d", data, hulls,
                      directory),
        decode_maps(columns["labels_png"], data, "labels_png", directory),
        decode_maps(columns["certain_png"], data, "certain_png", directory).astype(bool),
        p_value,
        mean_prob,
    )


def write_filtered(out: Path, rows: FilteredRows, data: PreparedData, extra: dict,
                   shard: Shard | None = None) -> Path:
    """Write ``rows``, made from ``data``'s images, as the ``filtered`` artifact ``out`` (or
    ``shard``'s staged part)."""
    columns = {
        "sample_id": rows.sample_ids,
        "category": rows.categories,
        "image_digest": _digests_of_rows(rows.sample_ids, data),
        "pseudo_label_png": [encode_png(m) for m in rows.pseudo_labels],
        "search_label_png": [encode_png(m) for m in rows.search_labels],
        "direction": rows.direction.tolist(),
        "plane_visible": [v.tolist() for v in rows.plane_visible],
        "agreement": [a.tolist() for a in rows.agreement],
    }
    return write_artifact(out, "filtered", columns, extra, shard)


FILTERED_MAPS = {"pseudo_labels": "pseudo_label_png", "search_labels": "search_label_png"}


def read_filtered(
    directory: Path, data: PreparedData, maps: tuple[str, ...] = tuple(FILTERED_MAPS)
) -> FilteredRows:
    """The ``filtered`` artifact in ``directory``, rows of ``data``'s samples in its order; of
    the two label maps only those named in ``maps`` are decoded (the others are None)."""
    unknown = set(maps) - set(FILTERED_MAPS)
    if unknown:
        raise ValueError(f"read_filtered: unknown maps {sorted(unknown)}")
    names = ("direction", "plane_visible", "agreement")
    names += tuple(FILTERED_MAPS[m] for m in maps)
    columns = _aligned_columns(directory, "filtered", data, names)

    def decoded(field: str) -> np.ndarray | None:
        column = FILTERED_MAPS[field]
        return decode_maps(columns[column], data, column, directory) if field in maps else None
    for value, sample_id in zip(columns["agreement"], data.sample_ids, strict=True):
        if len(value) != 2:
            raise DataError(f"{directory}: row {sample_id}: field agreement: expected 2 "
                            f"values, got {len(value)}")
    return FilteredRows(
        list(data.sample_ids),
        list(data.categories),
        decoded("pseudo_labels"),
        decoded("search_labels"),
        np.asarray(columns["direction"], np.int8),
        [np.asarray(v, bool) for v in columns["plane_visible"]],
        np.asarray(columns["agreement"], np.float32).reshape(len(data), 2),
    )


def write_targets(out: Path, rows: TargetRows, data: PreparedData, extra: dict,
                  shard: Shard | None = None) -> Path:
    """Write ``rows``, made from ``data``'s images, as the ``targets`` artifact ``out`` (or
    ``shard``'s staged part)."""
    columns = {
        "sample_id": rows.sample_ids,
        "category": rows.categories,
        "image_digest": _digests_of_rows(rows.sample_ids, data),
        "targets_2d": [t.reshape(-1).astype(np.float32) for t in rows.targets],
        "chosen_plane": [c.astype(np.int16).tolist() for c in rows.chosen_plane],
        "chosen_candidate": [c.astype(np.int16).tolist() for c in rows.chosen_candidate],
        "iou": [c.astype(np.float32) for c in rows.iou],
        "moved": [m.tolist() for m in rows.moved],
    }
    return write_artifact(out, "targets", columns, extra, shard)


def read_targets(directory: Path, data: PreparedData, hulls: HullSet) -> TargetRows:
    """The ``targets`` artifact in ``directory``, rows of ``data``'s samples in its order."""
    columns = _aligned_columns(directory, "targets", data)

    def per_keypoint(column: str, dim: int, dtype: type) -> list[np.ndarray]:
        return _per_keypoint(columns[column], dim, dtype, column, data, hulls, directory)

    return TargetRows(
        list(data.sample_ids),
        list(data.categories),
        per_keypoint("targets_2d", 2, np.float32),
        per_keypoint("chosen_plane", 0, np.int16),
        per_keypoint("chosen_candidate", 0, np.int16),
        per_keypoint("iou", 0, np.float32),
        per_keypoint("moved", 0, bool),
    )


def read_pseudo_for_training(
    labels_dir: Path,
    targets_dir: Path,
    unlabeled: PreparedData,
    hulls: HullSet,
    filtered: FilteredRows | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Global pseudo-targets ``(N_U, K, 2)`` pixels (NaN outside each sample's category) and
    pseudo-labels ``(N_U, H, W)`` of the ``unlabeled`` samples, in its order. ``filtered``:
    ``labels_dir``'s rows already read (:func:`read_filtered` with ``pseudo_labels``), so a
    caller that needs other fields too reads the artifact once."""
    if filtered is None:
        filtered = read_filtered(labels_dir, unlabeled, maps=("pseudo_labels",))
    labels = filtered.pseudo_labels
    if labels is None:
        raise ValueError("read_pseudo_for_training: filtered rows without pseudo_labels")
    targets = local_to_global(read_targets(targets_dir, unlabeled, hulls).targets, unlabeled,
                              hulls, 2)
    in_category = hulls.keypoint_category()[None, :] == unlabeled.category_index[:, None]
    if not np.isfinite(targets[in_category]).all():
        raise DataError(f"{targets_dir}: field targets_2d: non-finite pseudo-targets")
    return targets, labels
