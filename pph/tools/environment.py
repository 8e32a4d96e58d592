"""The locked environment: what `make lock` resolves, what `make setup` installs, and what made
the committed results.

Three files, all at the repository root's relative paths below:

* :data:`LOCK` (``requirements.lock``): every package, transitive ones included, with hashes,
  for :data:`TARGET` (Linux x86-64, CPython 3.11), every extra. Its header records
  :func:`spec_digest` of what it was resolved from, so a dependency edit that was not
  followed by ``make lock`` is caught (:func:`stale_lock`) without the network.
* :data:`PINS` (``requirements-pinned.txt``): constraints the resolution obeys (torch's CPU
  build on disk, where a range would pick a multi-GB CUDA build).
* :data:`RECORD` (``reports/environment.json``): the Python and the lock digest of the
  environment that made the committed results (:func:`environment_record`, written by
  ``make repro``); ``pph reproduce`` compares it with the running one
  (:func:`describe_environment`). It is no DVC dependency or output.

Names compare in PEP 503's normal form (``zc.lockfile`` = ``zc-lockfile``).
"""

from __future__ import annotations

import hashlib
import json
import platform
import re
import sysconfig
import tomllib
from collections.abc import Mapping
from importlib import metadata
from typing import Any, NamedTuple

from pipeline.errors import UserError

LOCK = "requirements.lock"
PINS = "requirements-pinned.txt"
PYPROJECT = "pyproject.toml"
RECORD = "reports/environment.json"
# what the lock is resolved for: uv's --python-version and --python-platform
TARGET = {"python": "3.11", "platform": "x86_64-manylinux_2_28"}
DIGEST_PREFIX = "# spec-sha256: "

_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)(?:\[[^\]]*\])?==([^\s;\\]+)")


def normal_name(name: str) -> str:
    """PEP 503's normal form of a distribution name."""
    return re.sub(r"[-_.]+", "-", name).lower()


def spec_digest(pyproject_text: str, pins_text: str) -> str:
    """sha256 hex digest of what the lock is resolved from: ``pyproject.toml``'s
    ``requires-python``, ``dependencies`` and ``optional-dependencies`` (each list sorted, so
    other sections and the order of entries do not count), the constraint lines of
    ``requirements-pinned.txt`` (comments and blank lines dropped) and :data:`TARGET`."""
    try:
        project = tomllib.loads(pyproject_text).get("project") or {}
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{PYPROJECT}: not valid TOML ({exc})") from None
    spec = {
        "requires-python": project.get("requires-python"),
        "dependencies": sorted(project.get("dependencies") or []),
        "optional-dependencies": {
            extra: sorted(reqs)
            for extra, reqs in (project.get("optional-dependencies") or {}).items()
        },
        "pins": sorted(
            line.split("#", 1)[0].strip()
            for line in pins_text.splitlines()
            if line.split("#", 1)[0].strip()
        ),
        "target": TARGET,
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()


def recorded_digest(lock_text: str) -> str | None:
    """The spec digest in a lock's header, or None where it has none."""
    for line in lock_text.splitlines():
        if line.startswith(DIGEST_PREFIX):
            return line[len(DIGEST_PREFIX) :].split()[0]
    return None


def stale_lock(lock_text: str | None, pyproject_text: str, pins_text: str) -> str | None:
    """One line saying why the lock does not match the dependency spec, or None if it does."""
    if lock_text is None:
        return f"{LOCK}: missing; run `make lock`"
    if recorded_digest(lock_text) != spec_digest(pyproject_text, pins_text):
        return (
            f"{LOCK}: not made from the dependencies in {PYPROJECT} and {PINS} as they are now; "
            "run `make lock` and commit it"
        )
    return None


def lock_header(digest: str, tool: str) -> str:
    """The comment lines ``make lock`` puts above uv's output."""
    return (
        f"# The whole environment for Linux x86-64, CPython {TARGET['python']}, every extra;\n"
        f"# `make setup` installs exactly this (pip --require-hashes). Made by `make lock`\n"
        f"# ({tool} pip compile) from {PYPROJECT} and {PINS}: edit those, then\n"
        f"# `make lock`, never this file. The digest of what it was made from:\n"
        f"{DIGEST_PREFIX}{digest}\n"
    )


def lock_pins(lock_text: str) -> dict[str, str]:
    """``{normal name: version}`` of every ``name==version`` line of a lock."""
    pins = {}
    for line in lock_text.splitlines():
        m = _PIN.match(line)
        if m:
            pins[normal_name(m.group(1))] = m.group(2)
    return pins


def installed_versions() -> dict[str, str]:
    """``{normal name: version}`` of the distributions this interpreter sees (first wins)."""
    found: dict[str, str] = {}
    for dist in metadata.distributions():
        name = dist.metadata["Name"]
        if name:
            found.setdefault(normal_name(name), dist.version)
    return found


def not_as_locked(locked: Mapping[str, str], installed: Mapping[str, str]) -> dict[str, str | None]:
    """``{name: installed version, None if missing}`` for each locked package installed at
    another version or not at all (packages outside the lock are not compared)."""
    return {
        name: installed.get(name)
        for name, version in sorted(locked.items())
        if installed.get(name) != version
    }


def python_version() -> str:
    return platform.python_version()


def environment_record(lock_text: str, installed: Mapping[str, str]) -> dict[str, Any]:
    """What ``reports/environment.json`` holds: this interpreter, the lock's sha256 and the
    locked packages this environment does not have as locked (empty after ``make setup``).
    Nothing machine-specific beyond the platform, so every x86-64 Linux machine with the
    locked environment writes the same bytes."""
    return {
        "about": (
            "the environment that made the committed results: written by `make repro`, "
            "read by `pph reproduce`"
        ),
        "python": python_version(),
        "implementation": platform.python_implementation(),
        "platform": sysconfig.get_platform(),
        "lock": LOCK,
        "lock_sha256": hashlib.sha256(lock_text.encode()).hexdigest(),
        "not_as_locked": not_as_locked(lock_pins(lock_text), installed),
    }


class Difference(NamedTuple):
    """One way the running environment differs from the one that made the results."""

    what: str  # a package name, or "python"
    here: str | None  # None: not installed
    there: str | None  # None: not installed there

    def describe(self) -> str:
        here = self.here if self.here is not None else "not installed"
        there = self.there if self.there is not None else "none"
        return f"{self.what} {here} (made with {there})"


def environment_differences(
    record: Mapping[str, Any],
    lock_text: str,
    installed: Mapping[str, str],
    python: str,
) -> list[Difference]:
    """How this environment differs from the one ``record`` describes: the Python version
    first, then each package of ``lock_text`` (adjusted by the record's ``not_as_locked``)
    installed at another version, by name."""
    made_with: dict[str, str | None] = dict(lock_pins(lock_text))
    made_with.update(record.get("not_as_locked") or {})
    out = []
    if record.get("python") != python:
        out.append(Difference("python", python, record.get("python")))
    for name, version in sorted(made_with.items()):
        if installed.get(name) != version:
            out.append(Difference(name, installed.get(name), version))
    return out


def describe_environment(
    rev: str,
    record_text: str | None,
    lock_text: str | None,
    installed: Mapping[str, str],
    python: str,
    shown: int = 3,
) -> str:
    """One line: is this the environment that made ``rev``'s results?

    Args:
        rev: the git revision holding the results.
        record_text, lock_text: ``rev``'s :data:`RECORD` and :data:`LOCK` (None: absent).
        installed: :func:`installed_versions`; python: :func:`python_version`.
        shown: how many differences to name before counting the rest.
    """
    if record_text is None:
        return (
            f"environment: not recorded at {rev} (no {RECORD}), so a moved figure may come "
            "from the code or from the environment"
        )
    try:
        record = json.loads(record_text)
    except json.JSONDecodeError as exc:
        raise UserError(f"{RECORD} at {rev}: not valid JSON ({exc})") from None
    if not isinstance(record, dict):
        raise UserError(f"{RECORD} at {rev}: expected a JSON object")
    lock_name = record.get("lock", LOCK)
    if lock_text is None:
        return f"environment: {rev} has no {lock_name}, which its {RECORD} names"
    lock_sha = hashlib.sha256(lock_text.encode()).hexdigest()
    if record.get("lock_sha256") != lock_sha:
        return (
            f"environment: {rev}'s results were made with another {lock_name} than {rev}'s "
            f"(sha256 {str(record.get('lock_sha256'))[:12]}, now {lock_sha[:12]}): "
            "`make repro` with the committed lock, then commit "
            f"{RECORD}"
        )
    diffs = environment_differences(record, lock_text, installed, python)
    if not diffs:
        return (
            f"environment: the one that made {rev}'s results ({lock_name} sha256 "
            f"{lock_sha[:12]}, {record.get('implementation', 'Python')} {python})"
        )
    named = ", ".join(d.describe() for d in diffs[:shown])
    more = f" and {len(diffs) - shown} more" if len(diffs) > shown else ""
    return (
        f"environment DIFFERS from the one that made {rev}'s results: {named}{more}; "
        f"what moved may come from that, not from the code (`make setup` installs {lock_name})"
    )
