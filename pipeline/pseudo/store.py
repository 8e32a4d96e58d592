"""Artifact directories of a recursion's pseudo-labelling (``data/<rK>/{mc,filtered,targets}/``)
on disk: each kind's schema, its Parquet parts, the shards and their merge.

Each artifact is a directory of Parquet parts ``part-00000.parquet``, ... (one per shard;
a single-process run writes one part), rows sorted by ``sample_id`` within the merged
dataset. Keypoint arrays are the sample's category-local keypoints, flattened row-major,
in pixels; maps are PNG (lossless); p-values are float16 bytes. Every row carries
``image_digest``, the digest of the sample's prepared image (:mod:`pipeline.pseudo.io` checks it).

``mc`` (stage ``infer``): sample_id, category, image_digest, keypoints_2d (k_z*2),
keypoints_3d (k_z*3), labels_png (most probable class M by mean softmax), certain_png (1 where
Welch p < alpha), p_value_f16 (H*W float16 little-endian), mean_prob_png (mean softmax of M,
x255).

``filtered`` (stage ``filter``): sample_id, category, image_digest, pseudo_label_png (255
uncertain), search_label_png (the same before plane agreement: what the search scores against),
direction (int8: +1 predicted depth, -1 reversed), plane_visible (s_z bools), agreement
(2 floats: predicted, reversed).

``targets`` (stage ``search``): sample_id, category, image_digest, targets_2d (k_z*2 pixels),
chosen_plane (k_z int16, local plane index or -1), chosen_candidate (k_z int16; 0 = the
reference map, -1 none), iou (k_z float32, NaN none), moved (k_z bools).

All kinds share one schema version (:data:`VERSION`); :func:`read_artifact` reads back to
:data:`OLDEST_READABLE` (:data:`V2_SCHEMAS`, for ``pph labels diff``).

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
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from pipeline.data.parquet import check_columns, read_table, write_table
from pipeline.errors import DataError
from pipeline.runtime.atomic import atomic_dir

if TYPE_CHECKING:
    from pipeline.runtime.distributed import Shard

#: The first columns of every kind: the row's sample, its category, its prepared image's digest.
ROW_KEYS = [("sample_id", pa.string()), ("category", pa.string()), ("image_digest", pa.string())]
_FLOATS, _INT16S, _BOOLS = pa.list_(pa.float32()), pa.list_(pa.int16()), pa.list_(pa.bool_())
MC_SCHEMA = pa.schema(
    [
        *ROW_KEYS,
        ("keypoints_2d", _FLOATS),
        ("keypoints_3d", _FLOATS),
        ("labels_png", pa.binary()),
        ("certain_png", pa.binary()),
        ("p_value_f16", pa.binary()),
        ("mean_prob_png", pa.binary()),
    ]
)
FILTERED_SCHEMA = pa.schema(
    [
        *ROW_KEYS,
        ("pseudo_label_png", pa.binary()),
        ("search_label_png", pa.binary()),
        ("direction", pa.int8()),
        ("plane_visible", _BOOLS),
        ("agreement", _FLOATS),
    ]
)
TARGETS_SCHEMA = pa.schema(
    [
        *ROW_KEYS,
        ("targets_2d", _FLOATS),
        ("chosen_plane", _INT16S),
        ("chosen_candidate", _INT16S),
        ("iou", _FLOATS),
        ("moved", _BOOLS),
    ]
)
SCHEMAS = {"mc": MC_SCHEMA, "filtered": FILTERED_SCHEMA, "targets": TARGETS_SCHEMA}
VERSION = 3  # v2: filtered gained search_label_png; v3: every kind gained image_digest
OLDEST_READABLE = 2  # read_artifact(oldest=...): what pph labels diff still compares
#: The columns of each kind at schema v2 (before image_digest).
V2_SCHEMAS = {
    kind: pa.schema([f for f in schema if f.name != "image_digest"])
    for kind, schema in SCHEMAS.items()
}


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


def read_artifact(directory: Path, kind: str, oldest: int = VERSION) -> tuple[pa.Table, dict]:
    """All parts of an artifact directory, concatenated and sorted by sample_id. ``oldest``:
    the oldest schema version accepted (:data:`OLDEST_READABLE` at most); a v2 part has the
    columns of :data:`V2_SCHEMAS` (no ``image_digest``)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise DataError(f"{directory}: artifact directory not found (run the stage that writes it)")
    parts = sorted(directory.glob("part-*.parquet"))
    if not parts:
        raise DataError(f"{directory}: no part-*.parquet files")
    if not OLDEST_READABLE <= oldest <= VERSION:
        raise ValueError(f"read_artifact: oldest {oldest} not in {OLDEST_READABLE}..{VERSION}")
    tables, extra = [], {}
    for path in parts:
        table, extra = read_table(path, kind, tuple(range(oldest, VERSION + 1)))
        version = int(table.schema.metadata[b"pph.schema_version"])
        schema = SCHEMAS[kind] if version == VERSION else V2_SCHEMAS[kind]
        check_columns(table, schema, str(path))
        tables.append(table.select(schema.names))
    if len({tuple(t.schema.names) for t in tables}) > 1:
        raise DataError(f"{directory}: parts of different schema versions (expected one run's "
                        "parts); re-run the stage that writes it")
    table = pa.concat_tables(tables)
    order = pc.sort_indices(table, [("sample_id", "ascending")])
    return table.take(order), extra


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


def write_artifact(out: Path, kind: str, columns: dict[str, list], extra: dict,
                   shard: Shard | None) -> Path:
    """Artifact ``out`` (``shard`` None or a single process), else ``shard``'s staged part."""
    if shard is None or shard.single:
        with atomic_dir(out) as tmp:
            write_part(tmp, kind, columns, extra)
        return Path(out)
    return write_shard(out, kind, columns, extra, shard.index, shard.count, shard.key)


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
