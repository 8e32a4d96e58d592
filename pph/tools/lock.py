"""``python -m pph.tools.lock compile|check|record``: the environment lock's make targets.

* ``compile [--find-links DIR] [--upgrade]`` (``make lock``): ``uv pip compile`` of
  ``pyproject.toml`` with every extra and hashes, under ``requirements-pinned.txt``'s
  constraints, for Linux x86-64 / CPython 3.11, into ``requirements.lock``, headed by the
  digest of what it was made from. An existing lock's versions are kept where the spec still
  admits them; ``--upgrade`` takes the newest.
* ``check`` (``make check-lock``, CI): exit 1 with one line if the lock is not made from the
  current spec.
* ``record`` (``make repro``): write ``reports/environment.json`` for this environment.

Run from the repository root (the paths of :mod:`pph.tools.environment` are relative to it).
Standard library only, so it runs before any dependency is installed.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

from pipeline.errors import UserError
from pph.tools.environment import (
    LOCK,
    PINS,
    PYPROJECT,
    RECORD,
    TARGET,
    environment_record,
    installed_versions,
    lock_header,
    spec_digest,
    stale_lock,
)


def _read(path: str) -> str:
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{path}: missing (run from the repository root)")
    return p.read_text()


def _uv() -> str:
    beside = Path(sys.executable).parent / "uv"
    found = str(beside) if beside.is_file() else shutil.which("uv")
    if not found:
        raise UserError("uv: not installed (`make setup` installs it, with the dev extra)")
    return found


def uv_command(uv: str, find_links: list[str], upgrade: bool) -> list[str]:
    """The ``uv pip compile`` command line that makes the lock."""
    cmd = [uv, "pip", "compile", PYPROJECT, "--all-extras", "--generate-hashes"]
    cmd += ["--python-version", TARGET["python"], "--python-platform", TARGET["platform"]]
    cmd += ["--constraint", PINS, "--no-header", "--output-file", LOCK, "--quiet"]
    for folder in find_links:
        cmd += ["--find-links", folder]
    return cmd + (["--upgrade"] if upgrade else [])


def compile_lock(find_links: list[str], upgrade: bool) -> None:
    digest = spec_digest(_read(PYPROJECT), _read(PINS))
    uv = _uv()
    version = subprocess.run([uv, "--version"], capture_output=True, text=True, check=True)
    res = subprocess.run(uv_command(uv, find_links, upgrade), text=True)
    if res.returncode != 0:
        raise UserError(f"uv pip compile failed (exit {res.returncode}); {LOCK} not updated")
    body = Path(LOCK).read_text()
    tool = " ".join(version.stdout.split()[:2])  # "uv 0.13.15"
    Path(LOCK).write_text(lock_header(digest, tool) + body)
    print(f"{LOCK}: {sum(1 for line in body.splitlines() if '==' in line)} packages, {tool}")


def check_lock() -> int:
    lock = Path(LOCK)
    message = stale_lock(
        lock.read_text() if lock.is_file() else None, _read(PYPROJECT), _read(PINS)
    )
    if message:
        print(f"error: {message}", file=sys.stderr)
        return 1
    return 0


def write_record() -> None:
    record = environment_record(_read(LOCK), installed_versions())
    Path(RECORD).parent.mkdir(parents=True, exist_ok=True)
    Path(RECORD).write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    if record["not_as_locked"]:
        print(f"{RECORD}: {len(record['not_as_locked'])} package(s) not as in {LOCK}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pph.tools.lock", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    comp = sub.add_parser("compile", help=f"regenerate {LOCK} (make lock)")
    comp.add_argument("--find-links", action="append", default=[], metavar="DIR")
    comp.add_argument("--upgrade", action="store_true", help="the newest versions allowed")
    sub.add_parser("check", help=f"fail unless {LOCK} is made from the current spec")
    sub.add_parser("record", help=f"write {RECORD} for this environment (make repro)")
    args = parser.parse_args(argv)
    try:
        if args.command == "compile":
            compile_lock(args.find_links, args.upgrade)
        elif args.command == "check":
            return check_lock()
        else:
            write_record()
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
