"""The defaults the suite tests: ``params.yaml`` as committed, whatever the workspace holds.

A profile run (``make repro PROFILE=tiny``) leaves its values in the workspace's
``params.yaml``, as DVC experiments do, so tests that check or start from the shipped
defaults read the file at ``HEAD`` instead, with ``HEAD``'s ``profiles/`` beside it (the
overlays are found next to the params file), extracted once per session to a temporary
folder. Outside a git checkout it is the workspace's file.
"""

from __future__ import annotations

import atexit
import functools
import io
import shutil
import subprocess
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@functools.cache
def committed_params() -> Path:
    """Path of ``HEAD``'s ``params.yaml`` with ``HEAD``'s profiles beside it (the workspace's
    file without a HEAD)."""
    res = subprocess.run(["git", "archive", "--format=tar", "HEAD", "params.yaml", "profiles"],
                         cwd=ROOT, capture_output=True)
    if res.returncode != 0:
        return ROOT / "params.yaml"
    folder = Path(tempfile.mkdtemp(prefix="pph-committed-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    with tarfile.open(fileobj=io.BytesIO(res.stdout)) as tar:
        tar.extractall(folder, filter="data")
    return folder / "params.yaml"
