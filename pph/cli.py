"""The ``pph`` command (``python -m pph``): one sub-command per DVC stage, plus the tools.

Stage modules import torch, numba and friends; to keep each DVC stage's start-up short the
group imports a sub-command's module when click asks for that command (:class:`LazyCommands`;
all of them for ``--help``). Before that, the CPU numerics are pinned
(:mod:`pipeline.runtime.numerics`; ``PPH_NUMERICS=native`` lifts it).
"""

from __future__ import annotations

import importlib

from pipeline.runtime.numerics import pin_cpu_numerics

pin_cpu_numerics()  # before any stage module loads torch, numpy, OpenCV or numba

import click  # noqa: E402
import typer  # noqa: E402
from typer.core import TyperGroup  # noqa: E402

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
    "suggest": "pph.tools.suggest",
}


def short_help(doc: str | None) -> str | None:
    """A command's line in ``pph --help``: its docstring's first paragraph on one line (the
    listing keeps the docstring's line breaks otherwise), double backticks made single."""
    if not doc:
        return None
    first = doc.strip().split("\n\n", 1)[0]
    return " ".join(first.split()).replace("``", "`")


def load_command(name: str) -> click.Command:
    """The click command of sub-command ``name``: its module exposes ``command`` (a single
    command) or ``app`` (a group of them)."""
    module = importlib.import_module(COMMANDS[name])
    wrapper = typer.Typer(add_completion=False)  # the completion options are the top level's
    if hasattr(module, "app"):
        for info in module.app.registered_commands:  # the group's own listing, likewise
            info.short_help = info.short_help or short_help(info.callback.__doc__)
        wrapper.add_typer(module.app, name=name)
    else:
        wrapper.command(name, short_help=short_help(module.command.__doc__))(module.command)
    return typer.main.get_group(wrapper).commands[name]


class LazyCommands(TyperGroup):
    """The command group that imports a sub-command's module only when that command is run
    or listed (``pph --help`` lists, so imports, them all): click's lazy-loading group."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        return load_command(cmd_name) if cmd_name in COMMANDS else None


app = typer.Typer(
    cls=LazyCommands,
    help="Piecewise Planar Hulls: semi-supervised 3D shape and pose, as a DVC pipeline.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


@app.callback()
def main() -> None:
    """Stage commands take --params FILE and repeatable --set section.key=value."""


if __name__ == "__main__":
    app()
