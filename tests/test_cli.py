"""``pph --help``: one line of help per command, whatever the docstrings' line breaks."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from pph.cli import COMMANDS, short_help

ROOT = Path(__file__).resolve().parents[1]


def test_short_help_is_the_first_paragraph_on_one_line():
    doc = """Write ``metrics.json`` (test and
        unlabeled-train) and its rows.

        Details that stay on the command's own page."""
    assert short_help(doc) == "Write `metrics.json` (test and unlabeled-train) and its rows."
    assert short_help(None) is None and short_help("") is None


def _help_lines(*command: str) -> list[str]:
    """``pph COMMAND... --help`` on a 250-column terminal, line by line."""
    res = subprocess.run(
        [sys.executable, "-m", "pph", *command, "--help"],
        cwd=ROOT,
        env={**os.environ, "COLUMNS": "250", "TERM": "dumb"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    return res.stdout.splitlines()


def test_the_command_listing_wraps_each_summary_as_one_paragraph():
    """With room for it, a summary that its docstring breaks over three lines (evaluate's)
    comes out on one line of the listing."""
    rows = [line for line in _help_lines() if line.strip(" │").split(" ")[0] in COMMANDS]
    assert {line.strip(" │").split(" ")[0] for line in rows} == set(COMMANDS)
    evaluate = next(line for line in rows if line.strip(" │").startswith("evaluate"))
    assert "overall and per category) and `predictions.parquet`." in evaluate


def test_a_group_lists_its_commands_the_same_way():
    curve = next(line for line in _help_lines("benchmark") if line.strip(" │").startswith("curve"))
    assert "for each budget and evaluate it on a" in curve
