"""The environment lock: made from the current dependency spec, parsed, and compared with the
environment that made the committed results (``pph.tools.environment``; no network)."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from pph.tools.environment import (
    LOCK,
    PINS,
    PYPROJECT,
    RECORD,
    describe_environment,
    environment_differences,
    environment_record,
    lock_header,
    lock_pins,
    not_as_locked,
    recorded_digest,
    spec_digest,
    stale_lock,
)
from pph.tools.lock import uv_command

ROOT = Path(__file__).resolve().parents[1]

PYPROJECT_TEXT = """\
[project]
name = "x"
requires-python = ">=3.11"
dependencies = ["numpy>=1.26", "torch>=2.2"]

[project.optional-dependencies]
dev = ["pytest>=8"]

[tool.ruff]
line-length = 100
"""

LOCK_BODY = """\
numpy==2.4.6 \\
    --hash=sha256:aa \\
    --hash=sha256:bb
    # via x (pyproject.toml)
torch==2.13.0+cpu \\
    --hash=sha256:cc
    # via
    #   -c requirements-pinned.txt
zc-lockfile==4.1 \\
    --hash=sha256:dd
moto[server]==5.2.7 ; python_version >= '3.11' \\
    --hash=sha256:ee
"""


def test_the_committed_lock_is_made_from_pyproject_and_the_pins():
    """Fails, in one line naming the command, when a dependency changed without `make lock`."""
    lock = ROOT / LOCK
    message = stale_lock(
        lock.read_text() if lock.is_file() else None,
        (ROOT / PYPROJECT).read_text(),
        (ROOT / PINS).read_text(),
    )
    if message:
        pytest.fail(message, pytrace=False)


def test_the_digest_covers_the_dependencies_and_pins_and_nothing_else():
    base = spec_digest(PYPROJECT_TEXT, "torch==2.13.0+cpu\n")
    assert base == spec_digest(PYPROJECT_TEXT, "# a comment\ntorch==2.13.0+cpu  # why\n\n")
    assert base == spec_digest(
        PYPROJECT_TEXT.replace("line-length = 100", "line-length = 99"), "torch==2.13.0+cpu\n"
    )
    swapped = PYPROJECT_TEXT.replace('"numpy>=1.26", "torch>=2.2"', '"torch>=2.2", "numpy>=1.26"')
    assert base == spec_digest(swapped, "torch==2.13.0+cpu\n")
    for other in (
        PYPROJECT_TEXT.replace("numpy>=1.26", "numpy>=2"),
        PYPROJECT_TEXT.replace('dev = ["pytest>=8"]', 'dev = ["pytest>=8", "ruff"]'),
        PYPROJECT_TEXT.replace(">=3.11", ">=3.12"),
    ):
        assert spec_digest(other, "torch==2.13.0+cpu\n") != base
    assert spec_digest(PYPROJECT_TEXT, "torch==2.14.0\n") != base


def test_a_range_edited_without_make_lock_is_named_in_one_line():
    pins = "torch==2.13.0+cpu\n"
    lock = lock_header(spec_digest(PYPROJECT_TEXT, pins), "uv 0.13.15") + LOCK_BODY
    assert recorded_digest(lock) == spec_digest(PYPROJECT_TEXT, pins)
    assert stale_lock(lock, PYPROJECT_TEXT, pins) is None
    message = stale_lock(lock, PYPROJECT_TEXT.replace("numpy>=1.26", "numpy>=2"), pins)
    assert message is not None and "\n" not in message and "`make lock`" in message
    assert stale_lock(LOCK_BODY, PYPROJECT_TEXT, pins) is not None  # no digest at all
    assert stale_lock(None, PYPROJECT_TEXT, pins) == f"{LOCK}: missing; run `make lock`"


def test_lock_check_command_prints_one_line_and_fails_on_a_stale_lock(tmp_path):
    pins = "torch==2.13.0+cpu\n"
    (tmp_path / PYPROJECT).write_text(PYPROJECT_TEXT)
    (tmp_path / PINS).write_text(pins)
    (tmp_path / LOCK).write_text(lock_header(spec_digest(PYPROJECT_TEXT, pins), "uv") + LOCK_BODY)
    cmd = [sys.executable, "-m", "pph.tools.lock", "check"]
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    ok = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True)
    assert ok.returncode == 0 and ok.stdout == ok.stderr == ""
    text = (tmp_path / PYPROJECT).read_text()
    (tmp_path / PYPROJECT).write_text(text.replace('"numpy>=1.26"', '"numpy>=1.27"', 1))
    bad = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True)
    assert bad.returncode == 1
    assert bad.stderr.splitlines() == [
        f"error: {LOCK}: not made from the dependencies in {PYPROJECT} and {PINS} as they "
        "are now; run `make lock` and commit it"
    ]


def test_lock_pins_reads_every_name_and_version_in_normal_form():
    assert lock_pins(LOCK_BODY) == {
        "numpy": "2.4.6",
        "torch": "2.13.0+cpu",
        "zc-lockfile": "4.1",
        "moto": "5.2.7",
    }


def test_the_committed_lock_holds_torchs_cpu_wheel_and_a_hash_for_every_package():
    text = (ROOT / LOCK).read_text()
    pins = lock_pins(text)
    assert pins["torch"].endswith("+cpu")
    assert not any(name.startswith("nvidia-") for name in pins)  # no CUDA build's parts
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if "==" in line and not line.startswith("#"):
            assert line.endswith(" \\") and lines[i + 1].strip().startswith("--hash=sha256:")


def test_the_committed_results_name_the_committed_lock():
    """reports/environment.json records the lock that made the results: after `make lock`,
    `make repro` rewrites it (and must reproduce the results) before both are committed."""
    record = json.loads((ROOT / RECORD).read_text())
    lock_sha = hashlib.sha256((ROOT / LOCK).read_text().encode()).hexdigest()
    if record.get("lock_sha256") != lock_sha:
        pytest.fail(
            f"{RECORD}: made with another {LOCK} than this one; run `make repro` and commit both",
            pytrace=False,
        )


def test_uv_command_targets_linux_x86_64_cpython_311_with_every_extra():
    cmd = uv_command("uv", ["/opt/wheels"], upgrade=False)
    joined = " ".join(cmd)
    for part in (
        "pip compile pyproject.toml",
        "--all-extras",
        "--generate-hashes",
        "--python-version 3.11",
        "--python-platform x86_64-manylinux_2_28",
        f"--constraint {PINS}",
        f"--output-file {LOCK}",
        "--find-links /opt/wheels",
    ):
        assert part in joined
    assert "--upgrade" not in cmd and uv_command("uv", [], upgrade=True)[-1] == "--upgrade"


def _record(lock: str, **changes) -> str:
    record = environment_record(lock, lock_pins(lock))
    record.update(changes)
    return json.dumps(record)


def test_environment_record_names_what_is_not_as_locked():
    installed = {"numpy": "2.4.6", "torch": "2.13.0+cpu", "zc-lockfile": "4.1", "pip": "26"}
    record = environment_record(LOCK_BODY, installed)
    assert record["lock_sha256"] == hashlib.sha256(LOCK_BODY.encode()).hexdigest()
    assert record["not_as_locked"] == {"moto": None}  # missing; pip is not locked: ignored
    assert not_as_locked(lock_pins(LOCK_BODY), {**installed, "moto": "5.2.7"}) == {}


def test_describe_environment_same_other_version_other_python_and_unrecorded():
    pins = lock_pins(LOCK_BODY)
    record = _record(LOCK_BODY, python="3.11.7")
    same = describe_environment("HEAD", record, LOCK_BODY, pins, "3.11.7")
    assert same.startswith("environment: the one that made HEAD's results (requirements.lock")

    other = describe_environment("HEAD", record, LOCK_BODY, {**pins, "numpy": "2.5.0"}, "3.11.7")
    assert other.startswith(
        "environment DIFFERS from the one that made HEAD's results: numpy 2.5.0 (made with 2.4.6)"
    )
    assert "\n" not in other

    diffs = environment_differences(json.loads(record), LOCK_BODY, {}, "3.12.1")
    assert [d.what for d in diffs] == ["python", "moto", "numpy", "torch", "zc-lockfile"]
    line = describe_environment("HEAD", record, LOCK_BODY, {}, "3.12.1")
    assert "python 3.12.1 (made with 3.11.7)" in line and "and 2 more" in line
    assert "moto not installed (made with 5.2.7)" in line

    # a package the record says was not as locked is compared with what was really there
    record = _record(LOCK_BODY, python="3.11.7", not_as_locked={"numpy": "2.5.0"})
    line = describe_environment("HEAD", record, LOCK_BODY, {**pins, "numpy": "2.5.0"}, "3.11.7")
    assert line.startswith("environment: the one that made")

    assert describe_environment("HEAD", None, LOCK_BODY, pins, "3.11.7").startswith(
        "environment: not recorded at HEAD"
    )
    stale = describe_environment("HEAD", record, LOCK_BODY + "x==1\n", pins, "3.11.7")
    assert "made with another requirements.lock than HEAD's" in stale
