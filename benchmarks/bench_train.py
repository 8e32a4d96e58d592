"""Training throughput: images per second of the real ``train`` stage, beside a reference commit.

* **throughput**: ``pph train -r r0`` with the committed ``params.yaml``'s model, batch and
  image size (``HEAD:params.yaml``) on a small prepared set, run for ``SHORT`` and ``LONG``
  steps; a step's time is the difference over ``LONG - SHORT``, so the stage's start-up and
  data loading do not count; images per second = batch / step time. The same commands run from
  a git worktree of ``REFERENCE`` (the code before the throughput work: torch's dropout and
  AdamW, concatenated CoordConv channels, a cross-entropy per loss term) on that commit's own
  ``params.yaml`` (its config refuses keys added since), interleaved with today's,
  ``REPEATS`` times (medians; the machine's load varies). Without git or that commit
  the reference is skipped, and the JSON says so.
* **where the time goes**: in this process, the same model and batch, each step split into
  batch assembly, forward, loss, backward and optimizer (wall time; medians over the steps),
  and the operators of largest self time (``torch.profiler``).

Run as ``python -m benchmarks.bench_train [--quick]``; writes ``reports/bench/train.json``.
"""

from __future__ import annotations

import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.bench_numerics import (
    DATA_SETS,
    LONG,
    SETTINGS,
    SHORT,
    prepare,
    stage_env,
    step_seconds,
)
from benchmarks.settings import REFERENCE, bench_main, committed_params, reference_checkout
from pipeline.data.prepared import load_prepared
from pipeline.hulls import load_hulls
from pipeline.nets import build_model
from pipeline.train.engine import make_optimizer, to_tensors
from pipeline.train.losses import Criterion, weighted_total
from pipeline.train.trainset import labeled_trainset
from pph.build import build_model_args, build_train_args, set_threads
from pph.config import load_config

GOAL = 2.0
REPEATS = 3
PHASES = ("batch", "forward", "loss", "backward", "optimizer")


def throughput(tmp: Path, data: Path, batch: int, repeats: int) -> dict:
    """Seconds per step of today's code and of ``REFERENCE``'s, interleaved."""
    with reference_checkout(tmp / "reference") as reference:
        envs, params = {"today": stage_env("avx2")}, {}
        if reference:
            envs["reference"] = stage_env("avx2", {"PYTHONPATH": str(reference)})
            params["reference"] = reference / "params.yaml"  # its config knows only its keys
        per_step = step_seconds(tmp, data, envs, repeats, params)
    med = {side: statistics.median(v) for side, v in per_step.items()}
    out = {
        "seconds_per_step": per_step,
        "median_seconds_per_step": med,
        "images_per_second": {side: batch / s for side, s in med.items()},
        "reference": REFERENCE if reference else None,
    }
    if reference:
        out["speedup"] = med["reference"] / med["today"]
        out["goal_speedup"] = GOAL
        out["goal_met"] = out["speedup"] >= GOAL
    return out


def where_time_goes(params: Path, data: Path, steps: int) -> dict:
    """Median wall time per phase of a step, and the operators of largest self CPU time."""
    cfg = load_config(params)
    hulls = load_hulls(cfg.data.hulls, cfg.data.categories)
    trainset = labeled_trainset(load_prepared(data, hulls), hulls)
    train_args = build_train_args(cfg, "r0")
    set_threads(cfg)
    torch.manual_seed(0)
    model = build_model(build_model_args(cfg, hulls)).train()
    optimizer = make_optimizer(model, train_args)
    criterion = Criterion()
    rng = np.random.default_rng(0)
    device = torch.device("cpu")

    def step(times: dict[str, list[float]] | None) -> None:
        marks = [time.perf_counter()]
        index = rng.choice(len(trainset.images), train_args.batch_size)
        images, targets = to_tensors(trainset, index, device)
        marks.append(time.perf_counter())
        outputs = model(images, targets.class_mask)
        marks.append(time.perf_counter())
        total = weighted_total(criterion(outputs, targets), train_args.weights)
        marks.append(time.perf_counter())
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        marks.append(time.perf_counter())
        optimizer.step()
        marks.append(time.perf_counter())
        if times is not None:
            for name, a, b in zip(PHASES, marks[:-1], marks[1:], strict=True):
                times[name].append(b - a)

    for _ in range(3):  # warm-up
        step(None)
    times: dict[str, list[float]] = {name: [] for name in PHASES}
    for _ in range(steps):
        step(times)
    phases = {name: statistics.median(v) for name, v in times.items()}
    with torch.profiler.profile() as prof:
        for _ in range(3):
            step(None)
    ops = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)[:12]
    return {
        "phase_seconds": phases,
        "step_seconds": sum(phases.values()),
        "top_ops_ms_per_step": {e.key: e.self_cpu_time_total / 3e3 for e in ops},
    }


def run(quick: bool = False) -> dict:
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        params, source = committed_params((tmp / SETTINGS).parent)
        batch = load_config(params).train.batch_size
        data = prepare(tmp / "s64", params, 64)
        result = {
            "benchmark": "train",
            "settings": {
                "params": source,
                "batch_size": batch,
                "image_size": 64,
                "steps": [SHORT, LONG],
                "data": list(DATA_SETS),
            },
            **throughput(tmp, data, batch, 1 if quick else REPEATS),
            **where_time_goes(params, data, 5 if quick else 20),
        }
        shutil.rmtree(tmp / ".pph-resume", ignore_errors=True)
    return result


def show(r: dict) -> None:
    """Print both sides' step time and images per second, then the split of a step."""
    print(f"train step, batch {r['settings']['batch_size']}, 64 px, 2 threads")
    for side, s in r["median_seconds_per_step"].items():
        label = f"reference {r['reference']}" if side == "reference" else "today"
        print(f"  {label:20s} {s * 1e3:7.1f} ms/step  {r['images_per_second'][side]:6.1f} images/s")
    if r.get("reference"):
        met = "met" if r["goal_met"] else "NOT met"
        print(f"  speed-up {r['speedup']:.2f}x (goal >= {GOAL}x: {met})")
    else:
        print(f"  reference {REFERENCE} not available (no git checkout of it): not timed")
    print(f"  where a step goes ({r['step_seconds'] * 1e3:.1f} ms, this process):")
    for name, s in r["phase_seconds"].items():
        print(f"    {name:10s} {s * 1e3:7.1f} ms")
    print("  largest operators (self CPU, ms per step):")
    for op, ms in r["top_ops_ms_per_step"].items():
        print(f"    {op[:48]:48s} {ms:7.1f}")


def main(argv: list[str] | None = None) -> None:
    bench_main(argv, __doc__, run, show, "train", "one timing repeat, 5 profiled steps")


if __name__ == "__main__":
    main()
