"""What the stage commands share: the ``--params``/``--set``/``--recursion`` options, the shard
options of the sharded stages (infer, filter, search), the data / artifact / progress options
several stages take, and error handling."""

from __future__ import annotations

import functools
import inspect
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, NamedTuple, TypeVar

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


class Common(NamedTuple):
    """The options every stage command shares, as :func:`stage_command` parsed them."""

    recursion: str  # "" for a stage without --recursion
    params: Path
    overrides: list[str]
    progress: bool
    shards: tuple[int | None, int | None, bool]  # --shard-index, --shard-count, --merge

    def config(self) -> Config:
        return config_from(self.params, self.overrides)


def _option(name: str, default: Any, annotation: Any) -> inspect.Parameter:
    return inspect.Parameter(
        name, inspect.Parameter.POSITIONAL_OR_KEYWORD, default=default, annotation=annotation
    )


def stage_command(
    recursion: str | None = None, progress: bool = True, shards: bool = False
) -> Callable[[F], F]:
    """Give a stage command ``fn(common: Common, <its own options>)`` the shared options:
    ``--recursion`` (default ``recursion``; none when None), ``--params`` and ``--set`` first,
    ``--progress`` and, with ``shards``, ``--shard-index``/``--shard-count``/``--merge`` last;
    :func:`user_errors` around it. Written once here instead of in every stage's signature."""

    def wrap(fn: F) -> F:
        own = list(inspect.signature(fn, eval_str=True).parameters.values())[1:]
        head = [_option("recursion", recursion, RecursionOpt)] if recursion is not None else []
        head += [_option("params", Path("params.yaml"), ParamsOpt), _option("set_", None, SetOpt)]
        tail = [_option("progress", True, ProgressOpt)] if progress else []
        if shards:
            tail += [
                _option("shard_index", None, ShardIndexOpt),
                _option("shard_count", None, ShardCountOpt),
                _option("merge", False, MergeOpt),
            ]

        @functools.wraps(fn)
        def command(**kwargs: Any) -> Any:
            common = Common(
                kwargs.pop("recursion", ""),
                kwargs.pop("params"),
                kwargs.pop("set_") or [],
                kwargs.pop("progress", True),
                (kwargs.pop("shard_index", None), kwargs.pop("shard_count", None),
                 kwargs.pop("merge", False)),
            )
            return fn(common, **kwargs)

        parameters = head + own + tail
        command.__signature__ = inspect.Signature(parameters)  # type: ignore[attr-defined]
        command.__annotations__ = {p.name: p.annotation for p in parameters}
        return user_errors(command)  # type: ignore[return-value]

    return wrap
