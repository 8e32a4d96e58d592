"""Digests of a run's inputs: what a resumable or sharded run is keyed by.

:func:`hash_paths` feeds files into a hash in a fixed order (a folder's files sorted by path;
each file as its name then its bytes), so the same inputs give the same digest on any machine.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any


def hash_paths(h: Any, paths: list[Path]) -> None:
    """Update ``h`` (a :mod:`hashlib` object) with every file of ``paths`` (files or folders)."""
    for p in map(Path, paths):
        files = sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else [p]
        for f in files:
            h.update(f.name.encode())
            h.update(f.read_bytes())


def fingerprint(facts: dict, paths: list[Path] = ()) -> str:
    """sha256 hex digest of ``facts`` (JSON, sorted keys) followed by the files of ``paths``."""
    h = hashlib.sha256()
    h.update(json.dumps(facts, sort_keys=True, default=str).encode())
    hash_paths(h, list(paths))
    return h.hexdigest()
