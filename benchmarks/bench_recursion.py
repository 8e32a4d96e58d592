"""Wall time of one recursion's stages at the committed profile, beside the code before the
speed work, and the share of ``search``.

This runs the stage commands of recursion ``r1`` exactly as ``dvc.yaml`` spells them (infer,
filter, search, train, evaluate) on the artifacts of a finished ``dvc repro``
(``data/prepared``, ``models/r0``), each side writing into its own temporary directory, and
times each: today's code with ``HEAD:params.yaml``, and the same commands from a git worktree of
:data:`benchmarks.settings.REFERENCE` with that commit's ``params.yaml``, stage by stage in turn
(the machine's load drifts; interleaving shares it out). Goals: the recursion takes at most
``GOAL_SECONDS``, and ``search`` at most ``GOAL_SHARE`` of it. ``--quick`` times today's side
only; without git or the reference commit the JSON says it was not timed.

Run after ``make repro``: ``python -m benchmarks.bench_recursion``; writes
``reports/bench/recursion.json``.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

from benchmarks.settings import (
    REFERENCE,
    ROOT,
    SkipBenchmark,
    bench_main,
    committed_params,
    reference_checkout,
    timed_run,
)

GOAL_SECONDS = 120.0
GOAL_SHARE = 0.10
STAGES = ("infer", "filter", "search", "train", "evaluate")


def stage_commands(out: Path, params: Path, detail: bool = True) -> list[tuple[str, list[str]]]:
    """Recursion r1's stage commands as dvc.yaml spells them, reading ``params``, writing
    under ``out`` and reading the workspace's prepared data and ``models/r0`` (absolute paths,
    so they run from any directory). ``detail``: evaluate writes its per-category detail
    beside metrics.json (code before that split has no ``--detail-out``)."""
    cli = [sys.executable, "-m", "pph"]
    train = str(ROOT / "data/prepared/train.parquet")
    data = ["--data", train]
    common = ["-r", "r1", "--no-progress", "--params", str(params)]
    mc, filtered, targets, model = (
        str(out / name) for name in ("mc", "filtered", "targets", "model.pt")
    )
    return [
        (
            "infer",
            [
                *cli,
                "infer",
                *common,
                "--model",
                str(ROOT / "models/r0/model.pt"),
                *data,
                "--out",
                mc,
            ],
        ),
        (
            "filter",
            [
                *cli,
                "filter",
                *common,
                "--mc",
                mc,
                *data,
                "--out",
                filtered,
                "--metrics-out",
                str(out / "filter.json"),
            ],
        ),
        (
            "search",
            [
                *cli,
                "search",
                *common,
                "--mc",
                mc,
                "--labels",
                filtered,
                *data,
                "--out",
                targets,
                "--metrics-out",
                str(out / "search.json"),
            ],
        ),
        (
            "train",
            [
                *cli,
                "train",
                *common,
                *data,
                "--init",
                str(ROOT / "models/r0/model.pt"),
                "--labels",
                filtered,
                "--targets",
                targets,
                "--out",
                model,
                "--curve",
                str(out / "curve.csv"),
            ],
        ),
        (
            "evaluate",
            [
                *cli,
                "evaluate",
                *common,
                "--model",
                model,
                "--train-data",
                train,
                "--test-data",
                str(ROOT / "data/prepared/test.parquet"),
                "--metrics-out",
                str(out / "metrics.json"),
                *(["--detail-out", str(out / "per_category.json")] if detail else []),
                "--predictions-out",
                str(out / "predictions.parquet"),
            ],
        ),
    ]


def _timed(cmd: list[str], cwd: Path, code: Path) -> float:
    """Seconds that ``cmd`` takes with ``code`` first on the path (it runs from ``cwd``)."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    return timed_run(cmd, cwd, env, f"bench_recursion: {' '.join(cmd[2:5])} ({code})")


def _summary(times: dict[str, float]) -> dict:
    total = sum(times.values())
    return {"stage_seconds": times, "total_seconds": total, "search_share": times["search"] / total}


def run(quick: bool = False) -> dict:
    """Each stage's wall time on both sides (``quick``: today's only)."""
    if not (ROOT / "models" / "r0" / "model.pt").is_file():
        raise SkipBenchmark("bench_recursion: run `make repro` first (needs models/r0/model.pt)")
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        params, source = committed_params(tmp / "settings")
        sides: dict[str, tuple[Path, Path]] = {"today": (ROOT, params)}
        sources = {"today": source}
        with reference_checkout(tmp / "reference-code") as reference:
            if reference is not None and not quick:
                sides["reference"] = (reference, reference / "params.yaml")
                sources["reference"] = f"git {REFERENCE}:params.yaml"
            commands = {}
            for side, (code, side_params) in sides.items():
                (tmp / side).mkdir()
                detail = "detail_out" in (code / "stages/evaluate.py").read_text()
                commands[side] = dict(stage_commands(tmp / side, side_params, detail))
            times: dict[str, dict[str, float]] = {side: {} for side in sides}
            for stage in STAGES:
                for side, (code, _) in sides.items():
                    times[side][stage] = _timed(commands[side][stage], tmp / side, code)
    today = _summary(times["today"])
    out = {
        "benchmark": "recursion",
        "settings": {"params": sources, "recursion": "r1", "stages": list(STAGES)},
        **today,
        "goal_seconds": GOAL_SECONDS,
        "goal_seconds_met": today["total_seconds"] <= GOAL_SECONDS,
        "goal_share": GOAL_SHARE,
        "goal_met": today["search_share"] <= GOAL_SHARE,
        "reference": REFERENCE if "reference" in times else None,
    }
    if "reference" in times:
        ref = _summary(times["reference"])
        out["reference_figures"] = ref
        out["speedup"] = ref["total_seconds"] / today["total_seconds"]
    return out


def show(r: dict) -> None:
    """Print each stage's wall time on both sides, the total and the share of ``search``."""
    ref = r.get("reference_figures")
    head = f"  {'stage':9s} {'today':>8s}" + (f" {'ref ' + r['reference']:>12s}" if ref else "")
    print(head)
    for name, t in r["stage_seconds"].items():
        line = f"  {name:9s} {t:7.1f}s"
        if ref:
            line += f" {ref['stage_seconds'][name]:11.1f}s"
        print(line)
    total = f"  {'total':9s} {r['total_seconds']:7.1f}s"
    if ref:
        total += f" {ref['total_seconds']:11.1f}s   speed-up {r['speedup']:.2f}x"
    print(total)
    met = "met" if r["goal_seconds_met"] else "NOT met"
    print(
        f"  recursion goal <= {r['goal_seconds']:.0f} s: {met}; search share "
        f"{r['search_share']:.1%} (goal <= {GOAL_SHARE:.0%}: "
        f"{'met' if r['goal_met'] else 'NOT met'})"
    )
    if not ref:
        print(f"  reference {REFERENCE} not timed (--quick, or no git checkout of it)")


def main(argv: list[str] | None = None) -> None:
    bench_main(argv, __doc__, run, show, "recursion", "today's side only")


if __name__ == "__main__":
    main()
