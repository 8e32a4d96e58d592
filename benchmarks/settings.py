"""What every benchmark shares: the committed settings, the machine header, the timer and main.

A benchmark must measure the setting it names whatever the workspace holds (``dvc exp run``
rewrites the workspace's ``params.yaml`` with its own values), so the settings come from
``params.yaml`` as committed at ``HEAD`` (:func:`committed_params`). A benchmark module is a
``run(quick, **options) -> dict`` of figures, a ``show(record)`` printer and a ``main(argv)``
that hands both to :func:`bench_main`, which parses ``--quick`` (and the module's own options),
adds ``quick`` and :func:`environment` (versions, CPU, numerics mode) to the figures, prints
them and writes ``reports/bench/<name>.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REPORTS = ROOT / "reports" / "bench"
# The code before the speed work of the throughput and recursion issues (torch's dropout and
# AdamW, concatenated CoordConv channels, a cross-entropy per loss term, a one-thread search):
# bench_train and bench_recursion time it beside today's code.
REFERENCE = "02571a3"


class SkipBenchmark(SystemExit):
    """A benchmark that cannot run here yet; its message says in one line what to run first."""


def committed_params(dest_dir: Path) -> tuple[Path, str]:
    """Write ``params.yaml`` as committed at ``HEAD`` into ``dest_dir``; return it and its source.

    Outside a git checkout (an unpacked release) the workspace's file is used, and the source
    says so.
    """
    res = subprocess.run(
        ["git", "show", "HEAD:params.yaml"], cwd=ROOT, capture_output=True, text=True
    )
    rev = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    )
    dest_dir.mkdir(parents=True, exist_ok=True)
    path = dest_dir / "params.yaml"
    if res.returncode == 0 and rev.returncode == 0:
        path.write_text(res.stdout)
        return path, f"git {rev.stdout.strip()}:params.yaml"
    path.write_text((ROOT / "params.yaml").read_text())
    return path, "workspace params.yaml (no git checkout)"


@contextlib.contextmanager
def reference_checkout(dest: Path, rev: str = REFERENCE) -> Iterator[Path | None]:
    """A git worktree of ``rev`` at ``dest`` for the duration, or None without git or ``rev``."""
    res = subprocess.run(
        ["git", "worktree", "add", "--detach", "-f", str(dest), rev],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    if res.returncode != 0:
        yield None
        return
    try:
        yield dest
    finally:
        subprocess.run(
            ["git", "worktree", "remove", "--force", str(dest)], cwd=ROOT, capture_output=True
        )


def timed_run(cmd: list[str], cwd: Path, env: dict[str, str], what: str) -> float:
    """Wall seconds of the command ``cmd``; a failure stops the benchmark, naming ``what``."""
    start = time.perf_counter()
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if res.returncode != 0:
        raise SystemExit(f"{what} failed:\n{res.stderr[-2000:]}")
    return seconds


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def environment() -> dict:
    """Library versions, the CPU and the numerics mode of this process, for a benchmark's JSON."""
    import cv2
    import numba
    import numpy as np
    import scipy
    import torch

    return {
        "versions": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "numba": numba.__version__,
            "opencv": cv2.__version__,
            "torch": torch.__version__,
        },
        "machine": cpu_name(),
        "numerics": os.environ.get("PPH_NUMERICS", "avx2"),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
    }


def best_of(fn: Callable[[], object], repeats: int) -> float:
    """The shortest wall time of ``repeats`` calls of ``fn``, seconds."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def bench_main(
    argv: list[str] | None,
    doc: str,
    run: Callable[..., dict],
    show: Callable[[dict], None],
    name: str | Callable[[dict], str],
    quick_help: str,
    extra_args: Callable[[argparse.ArgumentParser], None] | None = None,
) -> dict:
    """A benchmark's command line: parse, run, record, print, write; return the record.

    ``doc``'s first line is the ``--help`` description. ``extra_args`` adds the benchmark's own
    options to the parser; each reaches ``run`` as the keyword of its ``dest``, beside
    ``quick``. The record is ``run``'s figures, then ``quick``, then :func:`environment`'s keys;
    ``show`` prints it before it is written to ``reports/bench/<name>.json`` (``name`` may be a
    function of the record, for a benchmark whose file depends on its options).
    """
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=quick_help)
    if extra_args is not None:
        extra_args(parser)
    options = vars(parser.parse_args(argv))
    quick = options.pop("quick")
    record = {**run(quick=quick, **options), "quick": quick, **environment()}
    show(record)
    path = REPORTS / f"{name(record) if callable(name) else name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {path}")
    return record
