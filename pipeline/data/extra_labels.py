"""``data.extra_labeled``: a file naming training samples whose labels join the labeled set
(``pph suggest``'s ``suggested.csv``, or any CSV with a ``sample_id`` column).

:func:`read_extra_labeled` reads the ids; :class:`ExtraLabels` marks them labeled in the
stream of training records prepare writes and checks that every one was found.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from pipeline.data.prepared import CategoryRecords
from pipeline.errors import UserError

COLUMN = "sample_id"


def read_extra_labeled(path: str | Path) -> frozenset[str]:
    """The sample ids of the CSV ``path`` (its ``sample_id`` column; other columns ignored)."""
    path = Path(path)
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or COLUMN not in reader.fieldnames:
                found = ", ".join(reader.fieldnames or []) or "none"
                raise UserError(f"{path}: data.extra_labeled: expected a CSV with a {COLUMN} "
                                f"column (pph suggest's suggested.csv), found columns {found}")
            ids = []
            for row in reader:  # blank lines are skipped; line_num counts them
                value = (row.get(COLUMN) or "").strip()
                if not value:
                    raise UserError(f"{path}: line {reader.line_num}: field {COLUMN}: expected "
                                    "a sample id, got an empty value")
                ids.append(value)
    except FileNotFoundError:
        raise UserError(f"{path}: data.extra_labeled: file not found") from None
    except UnicodeDecodeError:
        raise UserError(f"{path}: data.extra_labeled: expected a UTF-8 CSV file") from None
    return frozenset(ids)


class ExtraLabels:
    """Marks the samples named in ``ids`` labeled in a stream of training records
    (:meth:`apply`); ``where`` names the file in errors. After the stream, :attr:`added` is
    how many were not labeled already."""

    def __init__(self, ids: frozenset[str], where: str) -> None:
        self.ids, self.where, self.added = ids, where, 0

    def apply(self, records: Iterable[CategoryRecords]) -> Iterator[CategoryRecords]:
        """``records`` with the named samples labeled; after the last one, a
        :class:`UserError` if some id is not among them."""
        found: set[str] = set()
        for chunk in records:
            hit = np.array([s in self.ids for s in chunk.sample_ids], dtype=bool)
            found.update(s for s, h in zip(chunk.sample_ids, hit, strict=True) if h)
            self.added += int((hit & ~chunk.is_labeled).sum())
            yield chunk._replace(is_labeled=chunk.is_labeled | hit) if hit.any() else chunk
        missing = sorted(self.ids - found)
        if missing:
            raise UserError(f"{self.where}: field sample_id: {missing[0]} is not a sample of "
                            f"the training split ({len(missing)} of {len(self.ids)} ids "
                            "unknown); expected ids like train/<category>/<index> from this "
                            "data's pph suggest")
