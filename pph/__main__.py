"""``python -m pph ...``: the same command line as the ``pph`` script (and every DVC stage cmd)."""

from pph.cli import app

app()
