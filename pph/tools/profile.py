"""``python -m pph.tools.profile NAME [STAGE...]``: run the DVC pipeline on a params profile.

``default`` is ``params.yaml`` as it stands: plain ``dvc repro``. Any other profile
(``profiles/NAME.yaml``, an overlay) runs as a DVC experiment, ``dvc exp run -S key=value``
for each overlay key, so no tracked file is edited by hand; DVC applies the values to
``params.yaml`` in the workspace and records the experiment (``git checkout params.yaml``
returns to the default profile; ``dvc exp show`` lists the runs). Stage names after the
profile run those stages and what they need only (``make repro PROFILE=pascal3d
TARGETS=prepare``).
"""

from __future__ import annotations

import os
import re
import sys
from typing import Any

from pph.config import ConfigError, load_config, profile_overrides

_PLAIN = re.compile(r"^[A-Za-z0-9_./-]+$")


def hydra_value(value: Any) -> str:
    """A value in DVC's ``-S`` (Hydra override) syntax."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list):
        return "[" + ",".join(hydra_value(v) for v in value) + "]"
    if isinstance(value, str):
        return (
            value if _PLAIN.match(value) and value not in ("true", "false", "null") else repr(value)
        )
    raise ConfigError(f"profile value {value!r}: unsupported type {type(value).__name__}")


def command_for(name: str, targets: tuple[str, ...] = ()) -> list[str]:
    if name == "default":
        return ["dvc", "repro", *targets]
    pairs = profile_overrides(name)
    # validate the overlay against the schema before DVC touches params.yaml: as the profile
    # (a bad value is named by the profile's file), then as the -S values DVC will be given
    load_config("params.yaml", profile=name)
    load_config("params.yaml", [f"{k}={hydra_value(v)}" for k, v in pairs])
    args = ["dvc", "exp", "run"]
    for key, value in pairs:
        args += ["-S", f"{key}={hydra_value(value)}"]
    return [*args, *targets]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0].startswith("-"):
        print("usage: python -m pph.tools.profile PROFILE [STAGE...]", file=sys.stderr)
        return 2
    try:
        cmd = command_for(argv[0], tuple(argv[1:]))
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("+ " + " ".join(cmd), flush=True)
    os.execvp(cmd[0], cmd)
    return 0  # pragma: no cover


if __name__ == "__main__":
    raise SystemExit(main())
