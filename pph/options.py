"""What the stage commands share, as named option types each command lists in its own signature
(typer reads them as they are written): ``--recursion``, ``--params`` and ``--set`` first, the
data / artifact options several stages take, ``--progress`` and the shard options of the sharded
stages (infer, filter, search; :class:`pipeline.runtime.distributed.ShardOptions`) last; and
:func:`user_errors`, the one-line error handling around every command."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from pipeline.errors import UserError
from pph.config import Config, load_config

PARAMS = Path("params.yaml")
ParamsOpt = Annotated[Path, typer.Option("--params", help="params file (YAML)")]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="override: section.key=value (repeatable)", show_default=False),
]
RecursionOpt = Annotated[str, typer.Option("--recursion", "-r", help="recursion name, e.g. r1")]
# The shard options: the parameter names shard_index, shard_count and merge give the option
# names (--shard-index, --shard-count, --merge/--no-merge); see pipeline.runtime.distributed.
ShardIndexOpt = Annotated[
    int | None, typer.Option(help="run shard I of --shard-count N (separate processes)")
]
ShardCountOpt = Annotated[int | None, typer.Option(help="number of shards N")]
MergeOpt = Annotated[bool, typer.Option(help="merge the N staged shards into --out")]
# Options several stages take alike (the parameter name gives the option name; the path ones are
# read by tests/test_dvc_deps.py as well, so a stage's cmd must still pass each of them).
DataOpt = Annotated[Path, typer.Option(help="prepared train Parquet")]
McOpt = Annotated[Path, typer.Option(help="MC artifact directory")]
OutDirOpt = Annotated[Path, typer.Option(help="output artifact directory")]
MetricsOutOpt = Annotated[Path, typer.Option(help="metrics JSON")]
TestDataOpt = Annotated[Path, typer.Option(help="prepared test Parquet")]
DetailOutOpt = Annotated[
    Path, typer.Option(help="metrics.json's detail: every metric per category, counts, units")
]
PredictionsOutOpt = Annotated[Path, typer.Option(help="per-sample predictions Parquet")]
ProgressOpt = Annotated[bool, typer.Option(help="progress bars")]

F = TypeVar("F", bound=Callable[..., Any])


def config_from(params: Path, overrides: list[str] | None) -> Config:
    """The configuration a stage runs with: ``--params`` and its ``--set`` overrides."""
    return load_config(params, overrides or [])


def user_errors(fn: F) -> F:
    """Turn :class:`UserError` into one line on stderr and exit code 2 (no traceback)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except UserError as exc:
            for line in str(exc).splitlines() or ["error"]:
                print(f"error: {line}", file=sys.stderr)
            raise typer.Exit(code=2) from None

    return wrapper  # type: ignore[return-value]
