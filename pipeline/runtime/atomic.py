"""Atomic artifacts: write to a temporary sibling, then rename into place.

A stage that fails or is killed mid-write leaves at most a ``.<name>.tmp-<pid>-*`` (or, for a
directory being replaced, ``.<name>.old-<pid>``) sibling, never a half-written artifact at the
output path. Such leftovers are ignored by DVC (``.dvcignore``) and removed by the next write
of the same path once their writer process is gone.

Permissions are those ``open()`` and ``mkdir()`` would give the artifact itself: files
``0o666``, directories ``0o777``, less the process umask (and as a default ACL allows), so a
DVC cache or workspace shared by a group stays readable (and, with umask 002, writable) by it.
``tempfile.mkstemp``/``mkdtemp`` would make every artifact private (0600 / 0700) instead.
"""

from __future__ import annotations

import contextlib
import glob
import os
import re
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

_LEFTOVER = re.compile(r"\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)(?:-.*)?")
_TRIES = 100


def _temp_sibling(path: Path, make_dir: bool) -> Path:
    """Create a new ``.<name>.tmp-<pid>-<random>`` sibling of ``path``: an empty file (mode
    0o666) or a directory (0o777), both less the umask, exactly as ``open``/``mkdir`` create."""
    for _ in range(_TRIES):
        tmp = path.parent / f".{path.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}"
        try:
            if make_dir:
                os.mkdir(tmp, 0o777)
            else:
                os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return tmp
    raise FileExistsError(f"{path}: no free temporary name after {_TRIES} tries")


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this host (a leftover's writer may still be writing)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except PermissionError:  # exists, owned by someone else
        return True
    except (ProcessLookupError, OverflowError):
        return False
    return True


def remove_leftovers(path: str | Path) -> list[Path]:
    """Remove the temporary siblings of ``path`` whose writer process no longer runs."""
    path = Path(path)
    removed = []
    for sibling in path.parent.glob(f".{glob.escape(path.name)}.*-*"):
        m = _LEFTOVER.fullmatch(sibling.name)
        if m is None or m["name"] != path.name or _alive(int(m["pid"])):
            continue
        if sibling.is_dir() and not sibling.is_symlink():
            shutil.rmtree(sibling, ignore_errors=True)
        else:
            sibling.unlink(missing_ok=True)
        removed.append(sibling)
    return removed


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary file path next to ``path``; on success rename it onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_leftovers(path)
    tmp_path = _temp_sibling(path, make_dir=False)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
        _fsync_dir(path.parent)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield a temporary directory next to ``path``; on success it replaces ``path`` whole."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_leftovers(path)
    tmp_path = _temp_sibling(path, make_dir=True)
    try:
        yield tmp_path
        for child in tmp_path.rglob("*"):
            if child.is_file():
                with open(child, "rb+") as fh:
                    os.fsync(fh.fileno())
        if path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp_path, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp_path, path)
        _fsync_dir(path.parent)
    finally:
        if tmp_path.exists():
            shutil.rmtree(tmp_path, ignore_errors=True)


def write_text(path: str | Path, text: str) -> None:
    """Atomically write a text file."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_bytes(path: str | Path, data: bytes) -> None:
    """Atomically write a binary file."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
