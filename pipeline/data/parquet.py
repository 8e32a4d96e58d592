"""Self-describing Parquet artifacts: a schema name and version in the file metadata.

Every artifact the pipeline writes is a Parquet table whose key-value metadata carries
``pph.schema`` (what it is), ``pph.schema_version`` and any extra facts (hull set, image
size). :func:`read_table` refuses a file that is truncated, corrupted, of another schema or of
another version, with one line naming the file and what was expected.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.errors import DataError
from pipeline.runtime.atomic import atomic_path

COMPRESSION = "zstd"


def write_table(
    path: str | Path, table: pa.Table, schema_name: str, version: int, extra: dict[str, Any]
) -> None:
    """Atomically write ``table`` with the schema name/version and ``extra`` (JSON) metadata."""
    meta = dict(table.schema.metadata or {})
    meta[b"pph.schema"] = schema_name.encode()
    meta[b"pph.schema_version"] = str(version).encode()
    meta[b"pph.extra"] = json.dumps(extra, sort_keys=True).encode()
    table = table.replace_schema_metadata(meta)
    with atomic_path(path) as tmp:
        pq.write_table(
            table, tmp, compression=COMPRESSION, row_group_size=4096, write_statistics=False
        )


def read_table(
    path: str | Path, schema_name: str, version: int, required: pa.Schema | None = None
) -> tuple[pa.Table, dict[str, Any]]:
    """Read and check a table written by :func:`write_table`; returns (table, extra)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found (run the stage that writes it)")
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, pa.ArrowException, OSError) as exc:
        msg = str(exc).splitlines()[0][:160]
        raise DataError(
            f"{path}: not a readable Parquet file (truncated or corrupted: {msg})"
        ) from None
    meta = table.schema.metadata or {}
    got = meta.get(b"pph.schema", b"").decode()
    if got != schema_name:
        raise DataError(
            f"{path}: field pph.schema: expected {schema_name!r}, got {got or 'none'!r}"
        )
    got_version = meta.get(b"pph.schema_version", b"").decode()
    if got_version != str(version):
        raise DataError(
            f"{path}: field pph.schema_version: expected {version}, got {got_version or 'none'}"
        )
    if required is not None:
        for fld in required:
            if fld.name not in table.schema.names:
                raise DataError(f"{path}: column {fld.name}: missing (expected {fld.type})")
            have = table.schema.field(fld.name).type
            if have != fld.type:
                raise DataError(f"{path}: column {fld.name}: expected type {fld.type}, got {have}")
    try:
        extra = json.loads(meta.get(b"pph.extra", b"{}").decode())
    except json.JSONDecodeError:
        raise DataError(f"{path}: field pph.extra: not valid JSON") from None
    return table, extra
