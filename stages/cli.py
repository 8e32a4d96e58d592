"""The ``pph`` command: one sub-command per DVC stage, plus tools (hulls, show, labels)."""

from __future__ import annotations

import typer

from stages import hulls

app = typer.Typer(
    help="Piecewise Planar Hulls: semi-supervised 3D shape and pose, as a DVC pipeline.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
app.add_typer(hulls.app, name="hulls")


def _register() -> None:
    """Stage commands live in their own modules; each exposes ``command``."""
    import importlib

    for name in ("prepare", "show", "train", "evaluate", "infer", "filter", "search", "report",
                 "labels"):
        try:
            module = importlib.import_module(f"stages.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"stages.{name}":
                continue
            raise
        if hasattr(module, "app"):
            app.add_typer(module.app, name=name)
        else:
            app.command(name)(module.command)


_register()

if __name__ == "__main__":
    app()
