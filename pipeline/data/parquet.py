"""Self-describing Parquet artifacts: a schema name and version in the file metadata.

Every artifact the pipeline writes is a Parquet table whose key-value metadata carries
``pph.schema`` (what it is), ``pph.schema_version`` and any extra facts (hull set, image
size). :func:`read_table` refuses a file that is truncated, corrupted, of another schema or of
another version, with one line naming the file and what was expected.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.errors import DataError
from pipeline.runtime.atomic import atomic_path

COMPRESSION = "zstd"


ROW_GROUP_ROWS = 4096


def _with_metadata(
    schema: pa.Schema, schema_name: str, version: int, extra: dict[str, Any]
) -> pa.Schema:
    meta = dict(schema.metadata or {})
    meta[b"pph.schema"] = schema_name.encode()
    meta[b"pph.schema_version"] = str(version).encode()
    meta[b"pph.extra"] = json.dumps(extra, sort_keys=True).encode()
    return schema.with_metadata(meta)


def write_table(
    path: str | Path, table: pa.Table, schema_name: str, version: int, extra: dict[str, Any]
) -> None:
    """Atomically write ``table`` with the schema name/version and ``extra`` (JSON) metadata."""
    table = table.replace_schema_metadata(
        _with_metadata(table.schema, schema_name, version, extra).metadata
    )
    with atomic_path(path) as tmp:
        pq.write_table(
            table,
            tmp,
            compression=COMPRESSION,
            row_group_size=ROW_GROUP_ROWS,
            write_statistics=False,
        )


class RowGroupWriter:
    """Appends tables to an open Parquet file, one row group per :data:`ROW_GROUP_ROWS` rows or
    per ``max_bytes`` of buffered data, whichever comes first (so memory stays bounded).

    Row groups of at most :data:`ROW_GROUP_ROWS` rows come out byte-identical to
    :func:`write_table` of the concatenated table.
    """

    def __init__(self, writer: pq.ParquetWriter, max_bytes: int) -> None:
        self._writer, self._max_bytes = writer, max_bytes
        self._buffer: list[pa.Table] = []
        self.num_rows = 0

    def write(self, table: pa.Table) -> None:
        self._buffer.append(table)
        self.num_rows += table.num_rows
        rows = sum(t.num_rows for t in self._buffer)
        if rows >= ROW_GROUP_ROWS or sum(t.nbytes for t in self._buffer) >= self._max_bytes:
            self.flush()

    def flush(self) -> None:
        if not self._buffer:
            return
        table = pa.concat_tables(self._buffer).combine_chunks()
        self._buffer = []
        n = table.num_rows
        full = n if n <= ROW_GROUP_ROWS else n - n % ROW_GROUP_ROWS
        self._writer.write_table(table.slice(0, full), row_group_size=ROW_GROUP_ROWS)
        if full < table.num_rows:  # keep the tail for the next group (same cuts as write_table)
            self._buffer = [table.slice(full)]


@contextlib.contextmanager
def open_table(
    path: str | Path,
    schema: pa.Schema,
    schema_name: str,
    version: int,
    extra: dict[str, Any],
    max_bytes: int = 32 << 20,
) -> Iterator[RowGroupWriter]:
    """Stream tables of ``schema`` into ``path`` (atomically: the file appears complete or not at
    all), with the metadata of :func:`write_table`."""
    with atomic_path(path) as tmp:
        schema = _with_metadata(schema, schema_name, version, extra)
        with pq.ParquetWriter(
            tmp, schema, compression=COMPRESSION, write_statistics=False
        ) as writer:
            rows = RowGroupWriter(writer, max_bytes)
            yield rows
            rows.flush()


def check_columns(table: pa.Table, required: pa.Schema, where: str) -> None:
    """Every column of ``required`` is in ``table`` with its type (one-line DataError)."""
    for fld in required:
        if fld.name not in table.schema.names:
            raise DataError(f"{where}: column {fld.name}: missing (expected {fld.type})")
        have = table.schema.field(fld.name).type
        if have != fld.type:
            raise DataError(f"{where}: column {fld.name}: expected type {fld.type}, got {have}")


def read_table(
    path: str | Path,
    schema_name: str,
    version: int | tuple[int, ...],
    required: pa.Schema | None = None,
) -> tuple[pa.Table, dict[str, Any]]:
    """Read and check a table written by :func:`write_table`; returns (table, extra).
    ``version``: the schema version expected, or a tuple of those accepted (a reader of an
    older version then checks what that version holds itself)."""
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
    accepted = (version,) if isinstance(version, int) else version
    if got_version not in {str(v) for v in accepted}:
        expected = " or ".join(str(v) for v in accepted)
        raise DataError(
            f"{path}: field pph.schema_version: expected {expected}, got {got_version or 'none'}"
        )
    if required is not None:
        check_columns(table, required, str(path))
    try:
        extra = json.loads(meta.get(b"pph.extra", b"{}").decode())
    except json.JSONDecodeError:
        raise DataError(f"{path}: field pph.extra: not valid JSON") from None
    return table, extra
