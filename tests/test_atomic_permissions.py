"""Artifacts honour the umask: what ``open()`` / ``mkdir()`` would create, never 0600 / 0700.

A DVC cache or workspace shared by a group needs group-readable artifacts;
``pipeline.runtime.atomic`` creates its temporary siblings itself (not with ``tempfile.mkstemp`` /
``mkdtemp``, which are private whatever the umask), so the renamed artifact keeps the mode a plain
``open`` gives.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from pipeline.runtime.atomic import atomic_dir, atomic_path, write_bytes, write_text


@pytest.fixture
def umask():
    """``os.umask`` for one test: the process umask is restored afterwards."""
    old = os.umask(0o022)
    yield os.umask
    os.umask(old)


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def plain(tmp_path: Path) -> tuple[int, int]:
    """The modes that ``open()`` and ``mkdir()`` give under the current umask."""
    f, d = tmp_path / "plain.txt", tmp_path / "plain-dir"
    f.write_text("x")
    d.mkdir()
    return mode(f), mode(d)


@pytest.mark.parametrize(
    "mask, file_mode, dir_mode",
    [
        (0o022, 0o644, 0o755),
        (0o002, 0o664, 0o775),
        (0o077, 0o600, 0o700),
    ],
)
def test_artifacts_get_the_modes_open_and_mkdir_give(tmp_path, umask, mask, file_mode, dir_mode):
    umask(mask)
    assert plain(tmp_path) == (file_mode, dir_mode)
    write_text(tmp_path / "a" / "metrics.json", "{}\n")
    write_bytes(tmp_path / "a" / "model.pt", b"\0")
    with atomic_path(tmp_path / "a" / "curve.csv") as tmp:
        assert mode(tmp) == file_mode  # already while it is written
        tmp.write_text("epoch\n")
    with atomic_dir(tmp_path / "a" / "mc") as tmp:
        assert mode(tmp) == dir_mode
        (tmp / "part-00000.parquet").write_bytes(b"PAR1")
    for name in ("metrics.json", "model.pt", "curve.csv", "mc/part-00000.parquet"):
        assert mode(tmp_path / "a" / name) == file_mode, name
    assert mode(tmp_path / "a") == dir_mode  # the parent made on the way
    assert mode(tmp_path / "a" / "mc") == dir_mode


def test_replacing_an_artifact_takes_the_current_umask(tmp_path, umask):
    umask(0o077)
    write_text(tmp_path / "m.json", "1")
    with atomic_dir(tmp_path / "d") as tmp:
        (tmp / "f").write_text("1")
    umask(0o002)
    write_text(tmp_path / "m.json", "2")
    with atomic_dir(tmp_path / "d") as tmp:
        (tmp / "f").write_text("2")
    assert mode(tmp_path / "m.json") == 0o664
    assert mode(tmp_path / "d") == 0o775 and mode(tmp_path / "d" / "f") == 0o664
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "m.json"]  # no leftover


def test_temporary_names_stay_unique_and_recognisable(tmp_path):
    seen = set()
    for _ in range(20):
        with atomic_path(tmp_path / "x.bin") as tmp:
            assert tmp.name.startswith(f".x.bin.tmp-{os.getpid()}-") and tmp.parent == tmp_path
            seen.add(tmp.name)
            tmp.write_bytes(b"1")
    assert len(seen) == 20
