"""Wall time of one recursion's stages on the current profile, and the share of ``search``.

The paper's stated limitation is that its pseudo-target generation is slow. This runs the
stage commands of recursion ``r1`` exactly as ``dvc.yaml`` spells them (infer, filter, search,
train, evaluate), on the artifacts of a finished ``dvc repro`` (``data/prepared``,
``models/r0``), writing into a temporary directory, and times each. Goal: ``search`` takes at
most 10 % of the recursion's wall time.

Run after ``make repro``: ``python -m benchmarks.bench_recursion``; writes
``reports/bench/recursion.json``.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.settings import ROOT, SkipBenchmark, bench_main, committed_params

GOAL_SHARE = 0.10


def stage_commands(tmp: Path, params: Path) -> list[tuple[str, list[str]]]:
    """Recursion r1's stage commands as dvc.yaml spells them, reading ``params``."""
    return [(name, [*cmd, "--params", str(params)]) for name, cmd in _commands(tmp)]


def _commands(tmp: Path) -> list[tuple[str, list[str]]]:
    cli = [sys.executable, "-m", "pph"]
    data = ["--data", "data/prepared/train.parquet"]
    return [
        (
            "infer",
            [
                *cli,
                "infer",
                "-r",
                "r1",
                "--no-progress",
                "--model",
                "models/r0/model.pt",
                *data,
                "--out",
                str(tmp / "mc"),
            ],
        ),
        (
            "filter",
            [
                *cli,
                "filter",
                "-r",
                "r1",
                "--no-progress",
                "--mc",
                str(tmp / "mc"),
                *data,
                "--out",
                str(tmp / "filtered"),
                "--metrics-out",
                str(tmp / "filter.json"),
            ],
        ),
        (
            "search",
            [
                *cli,
                "search",
                "-r",
                "r1",
                "--no-progress",
                "--mc",
                str(tmp / "mc"),
                "--labels",
                str(tmp / "filtered"),
                *data,
                "--out",
                str(tmp / "targets"),
                "--metrics-out",
                str(tmp / "search.json"),
            ],
        ),
        (
            "train",
            [
                *cli,
                "train",
                "-r",
                "r1",
                "--no-progress",
                *data,
                "--init",
                "models/r0/model.pt",
                "--labels",
                str(tmp / "filtered"),
                "--targets",
                str(tmp / "targets"),
                "--out",
                str(tmp / "model.pt"),
                "--curve",
                str(tmp / "curve.csv"),
            ],
        ),
        (
            "evaluate",
            [
                *cli,
                "evaluate",
                "-r",
                "r1",
                "--no-progress",
                "--model",
                str(tmp / "model.pt"),
                "--train-data",
                "data/prepared/train.parquet",
                "--test-data",
                "data/prepared/test.parquet",
                "--metrics-out",
                str(tmp / "metrics.json"),
                "--predictions-out",
                str(tmp / "predictions.parquet"),
            ],
        ),
    ]


def run(quick: bool = False) -> dict:
    """Each stage's wall time (``quick`` changes nothing: the stages are the profile's)."""
    if not (ROOT / "models" / "r0" / "model.pt").is_file():
        raise SkipBenchmark("bench_recursion: run `make repro` first (needs models/r0/model.pt)")
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        params, source = committed_params(Path(tmp) / "settings")
        for name, cmd in stage_commands(Path(tmp), params):
            t0 = time.perf_counter()
            subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
            times[name] = time.perf_counter() - t0
    total = sum(times.values())
    return {
        "benchmark": "recursion",
        "settings": {"params": source, "recursion": "r1"},
        "stage_seconds": times,
        "total_seconds": total,
        "search_share": times["search"] / total,
        "goal_share": GOAL_SHARE,
        "goal_met": times["search"] / total <= GOAL_SHARE,
    }


def show(r: dict) -> None:
    """Print each stage's wall time and the share of ``search``."""
    for name, t in r["stage_seconds"].items():
        print(f"  {name:9s} {t:8.1f} s")
    print(
        f"  total     {r['total_seconds']:8.1f} s; search share {r['search_share']:.1%} "
        f"(goal <= {GOAL_SHARE:.0%}: {'met' if r['goal_met'] else 'NOT met'})"
    )


def main(argv: list[str] | None = None) -> None:
    bench_main(argv, __doc__, run, show, "recursion", "accepted for the aggregate runner")


if __name__ == "__main__":
    main()
