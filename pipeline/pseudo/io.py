"""Parquet artifacts of a recursion's pseudo-labelling (``data/<rK>/{mc,filtered,targets}/``).

Each artifact is a directory of Parquet parts ``part-00000.parquet``, ... (one per shard;
a single-process run writes one part), rows sorted by ``sample_id`` within the merged
dataset. Keypoint arrays are the sample's category-local keypoints, flattened row-major,
in pixels; maps are PNG (lossless); p-values are float16 bytes.

``mc`` v1 (stage ``infer``): sample_id, category, keypoints_2d (k_z*2), keypoints_3d (k_z*3),
labels_png (most probable class M by mean softmax), certain_png (1 where Welch p < alpha),
p_value_f16 (H*W float16 little-endian), mean_prob_png (mean softmax of M, x255).

``filtered`` v2 (stage ``filter``): sample_id, category, pseudo_label_png (255 uncertain),
search_label_png (the same before plane agreement: what the search scores against),
direction (int8: +1 predicted depth, -1 reversed), plane_visible (s_z bools), agreement
(2 floats: predicted, reversed).

``targets`` v1 (stage ``search``): sample_id, category, targets_2d (k_z*2 pixels),
chosen_plane (k_z int16, local plane index or -1), chosen_candidate (k_z int16; 0 = the
reference map, -1 none), iou (k_z float32, NaN none), moved (k_z bools).

Shards (see :mod:`pipeline.runtime.distributed`). A sharded stage never writes into the artifact
directory ``<dir>/<name>``: shard ``I`` of ``N`` writes ``part-0000I.parquet`` (atomically) into the
staging directory ``<dir>/.<name>.tmp-shards/`` (ignored by DVC through the ``.*.tmp-*`` pattern of
``.dvcignore``), with ``pph.extra.shard = {index, count, key}``. The merge (:func:`merge_shards`)
checks that parts ``0..N-1`` are all there with the same count and run key, concatenates them, sorts
by ``sample_id``, drops the ``shard`` entry and writes the one part ``part-00000.parquet`` of the
artifact through :func:`pipeline.runtime.atomic.atomic_dir` (so the output path only ever holds a
complete artifact), byte-identical to a single-process run, then removes the staging directory.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from pipeline.data.parquet import read_table, write_table
from pipeline.data.png import decode_png
from pipeline.data.prepared import PreparedData
from pipeline.errors import DataError
from pipeline.hulls import HullSet
from pipeline.runtime.atomic import atomic_dir

MC_SCHEMA = pa.schema(
    [
        ("sample_id", pa.string()),
        ("category", pa.string()),
        ("keypoints_2d", pa.list_(pa.float32())),
        ("keypoints_3d", pa.list_(pa.float32())),
        ("labels_png", pa.binary()),
        ("certain_png", pa.binary()),
        ("p_value_f16", pa.binary()),
        ("mean_prob_png", pa.binary()),
    ]
)
FILTERED_SCHEMA = pa.schema(
    [
        ("sample_id", pa.string()),
        ("category", pa.string()),
        ("pseudo_label_png", pa.binary()),
        ("search_label_png", pa.binary()),
        ("direction", pa.int8()),
        ("plane_visible", pa.list_(pa.bool_())),
        ("agreement", pa.list_(pa.float32())),
    ]
)
TARGETS_SCHEMA = pa.schema(
    [
        ("sample_id", pa.string()),
        ("category", pa.string()),
        ("targets_2d", pa.list_(pa.float32())),
        ("chosen_plane", pa.list_(pa.int16())),
        ("chosen_candidate", pa.list_(pa.int16())),
        ("iou", pa.list_(pa.float32())),
        ("moved", pa.list_(pa.bool_())),
    ]
)
SCHEMAS = {"mc": MC_SCHEMA, "filtered": FILTERED_SCHEMA, "targets": TARGETS_SCHEMA}
VERSION = 2  # v2: filtered gained search_label_png


def part_name(shard: int) -> str:
    return f"part-{shard:05d}.parquet"


def write_part(
    directory: Path, kind: str, columns: dict[str, list], extra: dict, shard: int = 0
) -> Path:
    """Write one part of artifact ``kind`` (rows sorted by sample_id)."""
    schema = SCHEMAS[kind]
    order = np.argsort(np.asarray(columns["sample_id"], dtype=object), kind="stable")
    arrays = [pa.array([columns[f.name][i] for i in order], type=f.type) for f in schema]
    path = Path(directory) / part_name(shard)
    write_table(path, pa.Table.from_arrays(arrays, schema=schema), kind, VERSION, extra)
    return path


def read_artifact(directory: Path, kind: str) -> tuple[pa.Table, dict]:
    """All parts of an artifact directory, concatenated and sorted by sample_id."""
    directory = Path(directory)
    if not directory.is_dir():
        raise DataError(f"{directory}: artifact directory not found (run the stage that writes it)")
    parts = sorted(directory.glob("part-*.parquet"))
    if not parts:
        raise DataError(f"{directory}: no part-*.parquet files")
    tables, extra = [], {}
    for p in parts:
        t, extra = read_table(p, kind, VERSION, SCHEMAS[kind])
        tables.append(t.select(SCHEMAS[kind].names))
    table = pa.concat_tables(tables)
    idx = pc.sort_indices(table, [("sample_id", "ascending")])
    return table.take(idx), extra


def merge_parts(directory: Path, kind: str) -> None:
    """Merge every part into ``part-00000.parquet`` (byte-identical to a single-process run)."""
    table, extra = read_artifact(directory, kind)
    parts = sorted(Path(directory).glob("part-*.parquet"))
    cols = {name: table.column(name).to_pylist() for name in table.schema.names}
    tmp_dir = Path(directory)
    write_part(tmp_dir, kind, cols, extra, shard=0)
    for p in parts:
        if p.name != part_name(0):
            p.unlink()


def staging_dir(out: Path) -> Path:
    """Where the shards of artifact ``out`` are staged before the merge."""
    out = Path(out)
    return out.with_name(f".{out.name}.tmp-shards")


def write_shard(
    out: Path, kind: str, columns: dict[str, list], extra: dict, index: int, count: int, key: str
) -> Path:
    """Write shard ``index`` of ``count`` of artifact ``out`` into its staging directory."""
    staging = staging_dir(out)
    staging.mkdir(parents=True, exist_ok=True)
    shard = {"index": int(index), "count": int(count), "key": key}
    return write_part(staging, kind, columns, {**extra, "shard": shard}, shard=index)


def merge_shards(out: Path, kind: str, count: int, key: str) -> Path:
    """Merge the ``count`` staged shards of ``out`` into the artifact directory ``out``.

    Raises DataError naming the staging directory when a shard is missing or was written by
    another run (other shard count, config or inputs). Returns ``out``.
    """
    out = Path(out)
    staging = staging_dir(out)
    tables, extras = [], []
    for i in range(count):
        path = staging / part_name(i)
        if not path.is_file():
            raise DataError(
                f"{staging}: shard {i} of {count} missing ({path.name}); run "
                f"--shard-index {i} --shard-count {count} first"
            )
        table, extra = read_table(path, kind, VERSION, SCHEMAS[kind])
        shard = extra.pop("shard", None) or {}
        if shard.get("count") != count or shard.get("index") != i:
            raise DataError(
                f"{path}: field pph.extra.shard: written as shard "
                f"{shard.get('index')} of {shard.get('count')}, expected {i} of "
                f"{count}"
            )
        if shard.get("key") != key:
            raise DataError(
                f"{path}: field pph.extra.shard.key: from another run (config or "
                f"inputs changed); re-run shard {i}"
            )
        tables.append(table.select(SCHEMAS[kind].names))
        extras.append(extra)
    if any(e != extras[0] for e in extras):
        raise DataError(f"{staging}: shards disagree on their metadata; re-run every shard")
    table = pa.concat_tables(tables)
    cols = {name: table.column(name).to_pylist() for name in table.schema.names}
    if len(set(cols["sample_id"])) != len(cols["sample_id"]):
        raise DataError(f"{staging}: field sample_id: a sample is in two shards")
    with atomic_dir(out) as tmp:
        write_part(tmp, kind, cols, extras[0], shard=0)
    shutil.rmtree(staging, ignore_errors=True)
    return out


def align(table: pa.Table, data: PreparedData, directory: Path) -> np.ndarray:
    """Row index of every sample of ``data`` in ``table``; error if any is missing."""
    ids = table.column("sample_id").to_pylist()
    where = {s: i for i, s in enumerate(ids)}
    missing = [s for s in data.sample_ids if s not in where]
    if missing:
        raise DataError(
            f"{directory}: field sample_id: {len(missing)} unlabeled samples missing "
            f"(first {missing[0]}); re-run the stage that writes it"
        )
    return np.asarray([where[s] for s in data.sample_ids], dtype=np.int64)


def local_to_global(
    values: list,
    data: PreparedData,
    hulls: HullSet,
    dim: int,
    fill: float = np.nan,
    dtype=np.float32,
) -> np.ndarray:
    """Per-sample flattened local arrays -> ``(N, K, dim)`` global (``fill`` elsewhere)."""
    out = np.full((len(data), hulls.num_keypoints, dim), fill, dtype=dtype)
    for i, (cat, v) in enumerate(zip(data.categories, values, strict=True)):
        sl = hulls.keypoint_slice(cat)
        arr = np.asarray(v, dtype=dtype).reshape(-1, dim)
        if arr.shape[0] != sl.stop - sl.start:
            raise DataError(
                f"sample {data.sample_ids[i]}: expected {sl.stop - sl.start} keypoints of {cat}"
            )
        out[i, sl] = arr
    return out


def decode_maps(values: list, data: PreparedData, column: str, directory: Path) -> np.ndarray:
    size = data.images.shape[1]
    return (
        np.stack(
            [
                decode_png(v, 1, (size, size), f"{directory}: row {sid}: {column}")
                for v, sid in zip(values, data.sample_ids, strict=True)
            ]
        )
        if values
        else np.zeros((0, size, size), np.uint8)
    )


def read_pseudo_for_training(
    labels_dir: Path, targets_dir: Path, unlabeled: PreparedData, hulls: HullSet
) -> tuple[np.ndarray, np.ndarray]:
    """Global pseudo-targets ``(N_U, K, 2)`` pixels and pseudo-labels ``(N_U, H, W)``."""
    lt, _ = read_artifact(labels_dir, "filtered")
    tt, _ = read_artifact(targets_dir, "targets")
    li, ti = align(lt, unlabeled, labels_dir), align(tt, unlabeled, targets_dir)
    labels = decode_maps(
        [lt.column("pseudo_label_png")[int(i)].as_py() for i in li],
        unlabeled,
        "pseudo_label_png",
        labels_dir,
    )
    targets = local_to_global(
        [tt.column("targets_2d")[int(i)].as_py() for i in ti], unlabeled, hulls, 2
    )
    finite = np.isfinite(
        targets[
            hulls.keypoint_category()[None, :].repeat(len(unlabeled), 0)
            == unlabeled.category_index[:, None]
        ]
    )
    if not finite.all():
        raise DataError(f"{targets_dir}: field targets_2d: non-finite pseudo-targets")
    return targets, labels


class MCRows(NamedTuple):
    keypoints_2d: list[np.ndarray]  # (k_z, 2) pixels per sample
    keypoints_3d: list[np.ndarray]  # (k_z, 3)
    labels: np.ndarray  # (N, H, W) uint8
    certain: np.ndarray  # (N, H, W) bool


def read_mc(directory: Path, unl: PreparedData, hulls: HullSet) -> MCRows:
    """The ``mc`` artifact in ``directory``, rows aligned with ``unl``'s samples."""
    table, _ = read_artifact(directory, "mc")
    idx = align(table, unl, directory)
    col = {
        n: table.column(n) for n in ("keypoints_2d", "keypoints_3d", "labels_png", "certain_png")
    }

    def get(name: str) -> list:
        return [col[name][int(i)].as_py() for i in idx]

    kp2 = [np.asarray(v, np.float32).reshape(-1, 2) for v in get("keypoints_2d")]
    kp3 = [np.asarray(v, np.float32).reshape(-1, 3) for v in get("keypoints_3d")]
    for i, cat in enumerate(unl.categories):
        k = hulls[cat].num_keypoints
        if kp2[i].shape != (k, 2) or kp3[i].shape != (k, 3):
            raise DataError(
                f"{directory}: row {unl.sample_ids[i]}: keypoints do not match {k} "
                f"keypoints of {cat}"
            )
    labels = decode_maps(get("labels_png"), unl, "labels_png", directory)
    certain = decode_maps(get("certain_png"), unl, "certain_png", directory).astype(bool)
    return MCRows(kp2, kp3, labels, certain)
