"""The ``pph`` command (``python -m pph``): one sub-command per DVC stage, plus the tools.

Stage modules import torch, numba and friends; to keep each DVC stage's start-up short only
the module of the sub-command being run is imported (all of them for ``--help``). Before that,
the CPU numerics are pinned (:mod:`pipeline.runtime.numerics`; ``PPH_NUMERICS=native`` lifts it).
"""

from __future__ import annotations

import importlib
import sys

from pipeline.runtime.numerics import pin_cpu_numerics

pin_cpu_numerics()  # before any stage module loads torch, numpy, OpenCV or numba

import typer  # noqa: E402

# sub-command -> module: the DVC stages (stages/), then the tools (pph/tools/)
COMMANDS = {
    "prepare": "stages.prepare",
    "train": "stages.train",
    "evaluate": "stages.evaluate",
    "baseline": "stages.baseline",
    "infer": "stages.infer",
    "filter": "stages.filter",
    "search": "stages.search",
    "report": "stages.report",
    "hulls": "pph.tools.hulls",
    "show": "pph.tools.show",
    "labels": "pph.tools.labels",
    "benchmark": "pph.tools.benchmark",
    "reproduce": "pph.tools.reproduce",
    "predict": "pph.tools.predict",
}

app = typer.Typer(
    help="Piecewise Planar Hulls: semi-supervised 3D shape and pose, as a DVC pipeline.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


@app.callback()
def main() -> None:
    """Stage commands take --params FILE and repeatable --set section.key=value."""


def short_help(doc: str | None) -> str | None:
    """A command's line in ``pph --help``: its docstring's first paragraph on one line (the
    listing keeps the docstring's line breaks otherwise), double backticks made single."""
    if not doc:
        return None
    first = doc.strip().split("\n\n", 1)[0]
    return " ".join(first.split()).replace("``", "`")


def _register(names: list[str]) -> None:
    """Each module exposes ``command`` (a single command) or ``app`` (a group)."""
    for name in names:
        module = importlib.import_module(COMMANDS[name])
        if hasattr(module, "app"):
            for info in module.app.registered_commands:  # the group's own listing, likewise
                info.short_help = info.short_help or short_help(info.callback.__doc__)
            app.add_typer(module.app, name=name)
        else:
            app.command(name, short_help=short_help(module.command.__doc__))(module.command)


_wanted = next((a for a in sys.argv[1:] if not a.startswith("-")), None)
_register([_wanted] if _wanted in COMMANDS else list(COMMANDS))

if __name__ == "__main__":
    app()
