"""What the stage commands share: the ``--params``/``--set``/``--recursion`` options, the shard
options of the sharded stages (infer, filter, search) and error handling."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from pipeline.errors import UserError
from pph.config import Config, load_config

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

F = TypeVar("F", bound=Callable[..., Any])


def config_from(params: Path, overrides: list[str] | None) -> Config:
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
