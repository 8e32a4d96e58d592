"""What one PASCAL3D+ recursion costs, measured here and projected onto one GPU node.

``pph benchmark cost --profile pascal3d`` (or ``python -m benchmarks.cost``) runs the pipeline's
stages (:mod:`benchmarks.rehearsal`) at the profile's settings (224 px, ResNet-50, N_D = 50, the
search's candidates and rounds) on a generated C3DPO-format fixture at two small sizes, and
projects each stage to the real data's size (19,134 train / 1,950 test entries):

- **time**: each stage's process is timed at both sizes, after a discarded warm-up run at a
  tiny one (numba compiles into its on-disk cache once); ``t(n) = a + b n`` through the two
  points gives its fixed cost ``a`` (imports, model build, numba compilation) and its cost per
  item ``b`` (a sample, or a training view: steps x batch), so the growth with ``n`` is
  measured, not assumed; ``a + b N`` is the projection on this machine (a ``b`` below zero is
  noise over ``a``: projected as no growth and flagged "noisy");
- **FLOPs per item**: torch's own ``FlopCounterMode`` around the library call the stage makes
  (one training step of the profile's batch, one MC batch, one evaluation batch); the numba and
  OpenCV stages (prepare, filter, search) run no torch operator and have none;
- **host memory**: each process's peak RSS at both sizes, ``m(n) = m0 + m1 n`` over the samples
  it loads, projected to the full size;
- **device memory**: the peak of live tensor bytes (torch's profiler, every allocation and free
  in order) during that same call, plus the parameters and buffers resident before it: what the
  network stages would hold on a GPU, from the tensors' sizes;
- **the node** (one H100 plus its CPU cores): a network stage takes its FLOPs at a sustained
  share of the GPU's peak (fp32 without ``train.amp``, bf16 with it; inference and evaluation
  never autocast) plus its host work, which stays on the CPU: the stage's time per item here
  times the share of its library call spent outside torch operators (torch's profiler); a CPU
  stage takes its measured time, divided by ``cores / this machine's cores`` where the stage
  shards (filter, search: ``--shard-count`` processes or, for the search, ``train.num_threads``
  threads), and as measured where it does not (prepare). Every assumption is written into the
  table and the JSON beside the figures.

It writes ``reports/bench/cost.json`` (per stage ``projected_seconds``; the recursion's
``projected_recursion_hours``) and prints the table.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from benchmarks import rehearsal
from benchmarks.settings import REPORTS, ROOT, environment

# C3DPO's pre-processed PASCAL3D+ (shared/reference): training entries per class and the test
# (val) split's size.
P3D_TRAIN = {"aeroplane": 1953, "car": 5627, "tvmonitor": 1374, "sofa": 669, "motorbike": 725,
             "diningtable": 751, "chair": 1186, "bus": 1185, "bottle": 1601, "boat": 2046,
             "bicycle": 904, "train": 1113}
P3D_TEST = 1950
# The two measured sizes: fixture (train, val) entries and training steps per training stage.
# At both, every batch of every stage is full (evaluate's 64 on the test and the unlabeled
# samples, infer's 8, train's 32), so what grows between them grows with the data, not with a
# batch that fills up. The warm-up only has to run every code path once.
SIZES = ((96, 72, 2), (288, 72, 6))
WARM_UP = (24, 6, 1)
# docs/pascal3d.md's budget check: pph benchmark curve ... --epochs 15,30,60,120 (validation
# split: pph benchmark curve's default share of the labeled samples)
CURVE_EPOCHS = (15, 30, 60, 120)
CURVE_VAL_FRACTION = 0.2
GOAL_HOURS = 2.0  # one full recursion on one H100 (the paper's supplement: 2 GPU-days)
NETWORK_STAGES = ("train_r0", "evaluate_r0", "infer", "train", "evaluate")


@dataclasses.dataclass(frozen=True)
class Node:
    """The projection's machine and what is assumed of it."""

    gpu: str = "NVIDIA H100 SXM"
    fp32_tflops: float = 66.9  # dense FP32 (no tensor cores): the data sheet's peak
    bf16_tflops: float = 989.4  # dense BF16 tensor cores
    sustained_share: float = 0.4  # of peak, over a stage's network work
    cores: int = 16
    host_speedup: float = 1.0  # a node core against one of this machine's


@dataclasses.dataclass(frozen=True)
class Fit:
    """``y(n) = intercept + slope * n`` through two measured points."""

    intercept: float
    slope: float

    def at(self, n: float) -> float:
        return self.intercept + self.slope * n


def fit_two(n: tuple[float, float], y: tuple[float, float]) -> Fit:
    """The line through ``(n[0], y[0])`` and ``(n[1], y[1])``; ``n`` must differ."""
    if n[1] == n[0]:
        raise ValueError(f"fit_two: the two sizes must differ, got {n}")
    slope = (y[1] - y[0]) / (n[1] - n[0])
    return Fit(y[0] - slope * n[0], slope)


class _Global:
    """FlopCounterMode's module tracker, reduced to its one global scope: the tracker's
    per-module backward hooks fail on the decoder's expanded query parameters under autograd
    (torch 2.13: "Expected gradient function to be set"), and only the total is needed."""

    parents = frozenset({"Global"})

    def __enter__(self) -> _Global:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


def counted_flops(fn: Callable[[], object]) -> int:
    """FLOPs of the torch operators ``fn`` runs, forward and backward, counted by torch's own
    ``torch.utils.flop_counter.FlopCounterMode`` (its formulas per operator)."""
    from torch.utils.flop_counter import FlopCounterMode

    mode = FlopCounterMode(display=False)
    mode.mod_tracker = _Global()
    with mode:
        fn()
    return int(mode.get_total_flops())


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """Silence file descriptor 2 (the profiler's native start and stop lines)."""
    sys.stderr.flush()
    saved = os.dup(2)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def _outermost_op(event: Any) -> bool:
    """A torch operator (``aten::``) not inside another one (record_function scopes and
    autograd's engine nodes may hold it)."""
    if not event.name.startswith("aten::"):
        return False
    parent = event.cpu_parent
    while parent is not None:
        if parent.name.startswith("aten::"):
            return False
        parent = parent.cpu_parent
    return True


def torch_op_share(fn: Callable[[], object]) -> float:
    """The share of ``fn``'s wall time spent inside torch operators (the outermost ones, on
    every thread, autograd's included), from torch's profiler: what moves to the GPU; the rest
    (Python, numpy, numba kernels, copies) stays on the host."""
    from torch.profiler import ProfilerActivity, profile

    with _quiet_stderr(), profile(activities=[ProfilerActivity.CPU]) as prof:
        start = time.perf_counter()
        fn()
        wall_us = (time.perf_counter() - start) * 1e6
    inside = sum(e.cpu_time_total for e in prof.events() if _outermost_op(e))
    return min(1.0, inside / wall_us) if wall_us > 0 else 0.0


def peak_tensor_bytes(fn: Callable[[], object]) -> int:
    """The peak of live tensor bytes allocated while ``fn`` runs, above those live before it:
    torch's profiler records every allocation (at its operator's start) and every free; their
    running sum in time order peaks here."""
    from torch.profiler import ProfilerActivity, profile

    with _quiet_stderr(), profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        fn()
    live = peak = 0
    for event in sorted(prof.events(), key=lambda e: e.time_range.start):
        live += event.cpu_memory_usage if event.name == "[memory]" else (
            event.self_cpu_memory_usage)
        peak = max(peak, live)
    return int(peak)


def resident_bytes(net: Any) -> int:
    """Bytes of a module's parameters and buffers."""
    return int(sum(t.numel() * t.element_size()
                   for t in (*net.parameters(), *net.buffers())))


def full_sizes(labeled_fraction: float, seed: int, train_cfg: Any) -> dict[str, int]:
    """The real data's item counts per stage at ``labeled_fraction``: samples (labeled,
    unlabeled, test) and training views (epochs x steps x batch)."""
    from pipeline.data.split import choose_validation, relabel

    categories = [name for name, n in P3D_TRAIN.items() for _ in range(n)]
    labeled = relabel(categories, labeled_fraction, seed)
    n_labeled = int(labeled.sum())
    held = choose_validation(categories, labeled, CURVE_VAL_FRACTION, seed)
    n_train = len(categories)
    batch = train_cfg.batch_size

    def views(epochs: int, n_samples: int) -> int:
        steps = train_cfg.steps_per_epoch or math.ceil(n_samples / batch)
        return epochs * steps * batch

    return {
        "train": n_train, "labeled": n_labeled, "unlabeled": n_train - n_labeled,
        "test": P3D_TEST,
        "train_r0_views": views(train_cfg.epochs, n_labeled),
        "train_views": views(train_cfg.recursion_epochs, n_train),
        # the budget check (docs/pascal3d.md): recursion 0 on the labeled samples less the
        # validation split, once per budget of CURVE_EPOCHS (full passes)
        "curve_labeled": int((labeled & ~held).sum()),
        "curve_views": sum(e * math.ceil(int((labeled & ~held).sum()) / batch) * batch
                           for e in CURVE_EPOCHS),
    }


def stage_items(stage: str, counts: dict[str, int], r0_views: int, views: int
                ) -> tuple[int, int]:
    """``(items processed, samples loaded)`` of ``stage`` at sizes ``counts`` (train, test,
    unlabeled entries) with ``r0_views`` / ``views`` training views in recursion 0 / a
    recursion: the items its time grows with and the samples its memory grows with."""
    entries = counts["train"] + counts["test"]
    if stage == "prepare":
        return entries, entries
    if stage == "train_r0":
        return r0_views, counts["train"]
    if stage == "train":
        return views, counts["train"]
    if stage in ("infer", "filter", "search"):
        return counts["unlabeled"], counts["unlabeled"]
    return counts["test"] + counts["unlabeled"], entries  # evaluate: test and unlabeled train


@dataclasses.dataclass(frozen=True)
class NetworkProbe:
    """One network stage's library call on one batch: FLOPs per item, the share of its time
    inside torch operators, and the device memory it holds."""

    flops_per_item: float
    op_share: float  # of the call's time, inside torch operators (the rest stays on the host)
    device_bytes: int  # resident parameters and buffers plus the call's peak live tensors
    batch: int


def probe_networks(cfg: Any, prepared_dir: Path, threads: int) -> dict[str, NetworkProbe]:
    """FLOPs, network time and device memory of a training step, an MC batch and an evaluation
    batch at the profile's batch sizes, on the rehearsal's prepared data (CPU, this process)."""
    import numpy as np
    import torch

    from pipeline.data.prepared import class_masks, load_prepared
    from pipeline.nets import build_model
    from pipeline.nets.inference import predict
    from pipeline.pseudo.inference import mc_predict
    from pipeline.train.engine import make_optimizer, train
    from pipeline.train.trainset import recursion_trainset
    from pph.build import build_model_args, build_train_args
    from pph.data import build_hulls

    torch.set_num_threads(threads)
    hulls = build_hulls(cfg.data)
    data = load_prepared(prepared_dir / "train.parquet", hulls)
    model_args = build_model_args(cfg, hulls)
    train_args = dataclasses.replace(build_train_args(cfg, "r0"), epochs=1, steps_per_epoch=1,
                                     device="cpu", amp=False)

    def batch_of(n: int) -> tuple[np.ndarray, np.ndarray]:
        index = np.resize(np.arange(len(data)), n)  # the fixture's samples, repeated
        return data.images[index], class_masks(data, hulls)[index]

    probes: dict[str, NetworkProbe] = {}
    torch.manual_seed(0)
    net = build_model(model_args)
    trainset = recursion_trainset(data.replace(is_labeled=np.ones(len(data), bool)), hulls,
                                  None, "cost probe")

    def step() -> None:
        train(net, trainset, train_args, make_optimizer(net, train_args), progress=False)

    step()  # warm-up: first-call allocations and kernel selection
    flops = counted_flops(step)
    memory = resident_bytes(net) + peak_tensor_bytes(step)
    b = train_args.batch_size
    probes["train"] = NetworkProbe(flops / b, torch_op_share(step), memory, b)

    images, masks = batch_of(cfg.infer.batch_size)
    n_dropout = cfg.infer.n_dropout

    def mc() -> None:
        mc_predict(net, images, masks, n_dropout, cfg.infer.alpha, len(images), "cpu", False, 0)

    mc()
    b = len(images)
    probes["infer"] = NetworkProbe(counted_flops(mc) / b, torch_op_share(mc),
                                   resident_bytes(net) + peak_tensor_bytes(mc), b)

    images, masks = batch_of(cfg.evaluate.batch_size)

    def evaluate() -> None:
        predict(net, images, masks, len(images), "cpu", False)

    evaluate()
    b = len(images)
    probes["evaluate"] = NetworkProbe(counted_flops(evaluate) / b, torch_op_share(evaluate),
                                      resident_bytes(net) + peak_tensor_bytes(evaluate), b)
    return probes


def probe_for(stage: str) -> str | None:
    """Which network probe stands for ``stage`` (None: a CPU stage)."""
    return {"train_r0": "train", "train": "train", "infer": "infer",
            "evaluate_r0": "evaluate", "evaluate": "evaluate"}.get(stage)


SHARDED = ("filter", "search")  # CPU stages that split their samples over processes


def project_stage(
    stage: str,
    time_fit: Fit,
    n_full: int,
    probe: NetworkProbe | None,
    node: Node,
    here_cores: int,
    amp: bool,
) -> dict[str, Any]:
    """One stage's projection: seconds here, then on the node, and how they split."""
    # a slope below zero is noise over a fixed cost that dominates at the measured sizes:
    # projected as no growth, and flagged
    noisy = time_fit.slope < 0
    time_fit = Fit(time_fit.intercept, max(0.0, time_fit.slope))
    here_s = time_fit.at(n_full)
    if probe is not None:
        tflops = node.bf16_tflops if (amp and stage.startswith("train")) else node.fp32_tflops
        gpu_s = probe.flops_per_item * n_full / (tflops * 1e12 * node.sustained_share)
        host_per_item = time_fit.slope * (1.0 - probe.op_share)
        host_s = host_per_item * n_full / node.host_speedup
        return {"here_seconds": here_s, "gpu_seconds": gpu_s, "host_seconds": host_s,
                "fixed_seconds": time_fit.intercept,
                "projected_seconds": max(0.0, time_fit.intercept) + gpu_s + host_s,
                # CUDA runs asynchronously: where the host work is the launching of the same
                # step's kernels, the two overlap (the optimistic bound)
                "overlapped_seconds": max(0.0, time_fit.intercept) + max(gpu_s, host_s),
                "noisy": noisy,
                "where": f"GPU ({'bf16' if tflops == node.bf16_tflops else 'fp32'}) + host"}
    scale = (here_cores / node.cores) if stage in SHARDED else 1.0
    cpu_s = time_fit.slope * n_full * scale / node.host_speedup
    return {"here_seconds": here_s, "gpu_seconds": 0.0, "host_seconds": cpu_s,
            "fixed_seconds": time_fit.intercept,
            "projected_seconds": max(0.0, time_fit.intercept) + cpu_s,
            "single_process_seconds": max(0.0, time_fit.intercept)
            + time_fit.slope * n_full / node.host_speedup,
            "noisy": noisy,
            "where": (f"CPU, {node.cores} shards" if stage in SHARDED else "CPU, one process")}


def measure(
    profile: str,
    sizes: tuple[tuple[int, int, int], ...] = SIZES,
    extra: dict[str, Any] | None = None,
    work: Path | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run the rehearsal at each of ``sizes`` (fixture train / val entries, training steps) and
    probe the networks once; returns the raw measurements."""
    from pph.config import load_config, profile_overrides

    if len(sizes) != 2:
        raise ValueError(f"measure: expected two sizes, got {len(sizes)}")
    profile_overrides(profile, ROOT / "profiles")  # an unknown profile stops before any work
    commands = rehearsal.stage_commands()
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="pph-cost-") as tmp:
        base = Path(tmp) if work is None else work
        # a warm-up first: numba compiles its kernels into its on-disk cache on the first run
        # only, which would put the compilation into one size and not the other
        for warm, (n_train, n_val, steps) in ((True, WARM_UP), *((False, s) for s in sizes)):
            here = base / ("warm-up" if warm else f"n{n_train}")
            fixture = rehearsal.write_fixture(here / "fixture", n_train, n_val)
            params = rehearsal.write_params(
                here, profile, rehearsal.rehearsal_overrides(fixture, steps, "cpu", extra))
            stages = {}
            for stage in rehearsal.STAGES:
                run = rehearsal.run_stage(stage, commands[stage], params, here)
                stages[stage] = {"run_s": run.run_s, "import_s": run.import_s,
                                 "peak_rss_bytes": run.peak_rss_bytes}
                log(f"  {n_train} entries{' (warm-up)' if warm else ''}: {stage} "
                    f"{run.run_s:.1f} s, {run.peak_rss_bytes / 2**20:.0f} MiB")
                if stage == "prepare":
                    counts = rehearsal.count_samples(here / "data/prepared")
            if warm:
                continue
            runs.append({"n_train": n_train, "n_val": n_val, "steps": steps, "counts": counts,
                         "stages": stages})
        cfg = load_config(params)
        # the real run's settings: the profile and ``extra``, without the rehearsal's keys
        profile_cfg = load_config(rehearsal.write_params(base / "profile", profile, extra or {}))
        log("  probing the networks (FLOPs, device memory)")
        probes = probe_networks(cfg, base / f"n{sizes[0][0]}" / "data/prepared",
                                cfg.train.num_threads)
    return {"profile": profile, "runs": runs, "config": profile_cfg,
            "probes": {k: dataclasses.asdict(v) for k, v in probes.items()}}


def project(measured: dict[str, Any], node: Node = Node(), here_cores: int | None = None
            ) -> dict[str, Any]:
    """The per-stage table and the recursion's projected hours from :func:`measure`'s output."""
    cfg = measured["config"]
    here_cores = here_cores or len(os.sched_getaffinity(0))
    full = full_sizes(cfg.data.labeled_fraction, cfg.data.seed, cfg.train)
    probes = {k: NetworkProbe(**v) for k, v in measured["probes"].items()}
    batch = cfg.train.batch_size
    stages: dict[str, Any] = {}
    for stage in rehearsal.STAGES:
        items, loads, seconds, rss = [], [], [], []
        for run in measured["runs"]:
            views = run["steps"] * batch  # a rehearsal trains each stage for its steps
            n_items, n_loaded = stage_items(stage, run["counts"], views, views)
            items.append(n_items)
            loads.append(n_loaded)
            seconds.append(run["stages"][stage]["run_s"])
            rss.append(run["stages"][stage]["peak_rss_bytes"])
        time_fit = fit_two(tuple(items), tuple(seconds))
        rss_fit = fit_two(tuple(loads), tuple(rss)) if loads[0] != loads[1] else Fit(rss[1], 0.0)
        n_full, loaded_full = stage_items(stage, full, full["train_r0_views"],
                                          full["train_views"])
        probe_name = probe_for(stage)
        probe = probes.get(probe_name) if probe_name else None
        row = project_stage(stage, time_fit, n_full, probe, node, here_cores, cfg.train.amp)
        row |= {
            "items": n_full,
            "item": "view" if stage.startswith("train") else (
                "entry" if stage == "prepare" else "sample"),
            "measured_items": items,
            "measured_seconds": seconds,
            "seconds_per_item_here": time_fit.slope,
            "flops_per_item": probe.flops_per_item if probe else None,
            "device_bytes": probe.device_bytes if probe else None,
            "device_batch": probe.batch if probe else None,
            "host_bytes_per_sample": rss_fit.slope,
            "host_peak_bytes": rss_fit.at(loaded_full),
            "per_recursion": stage in rehearsal.RECURSION,
        }
        stages[stage] = row
    r0 = stages["train_r0"]
    per_view = (r0["projected_seconds"] - max(0.0, r0["fixed_seconds"])) / r0["items"]
    budget_check = {
        "epochs": list(CURVE_EPOCHS), "views": full["curve_views"],
        "labeled": full["curve_labeled"],
        "projected_seconds": len(CURVE_EPOCHS) * max(0.0, r0["fixed_seconds"])
        + per_view * full["curve_views"],
    }
    recursion = [stages[s] for s in rehearsal.RECURSION]
    total = sum(r["projected_seconds"] for r in recursion)
    dominant = max(rehearsal.RECURSION, key=lambda s: stages[s]["projected_seconds"])
    one_process = sum(r.get("single_process_seconds", r["projected_seconds"]) for r in recursion)
    overlapped = sum(r.get("overlapped_seconds", r["projected_seconds"]) for r in recursion)
    return {
        "profile": measured["profile"],
        "full_size": full,
        "node": dataclasses.asdict(node),
        "here_cores": here_cores,
        "stages": stages,
        "projected_recursion_seconds": total,
        "projected_recursion_hours": total / 3600,
        "projected_recursion_hours_cpu_stages_one_process": one_process / 3600,
        "projected_recursion_hours_overlapped": overlapped / 3600,
        "dominant_stage": dominant,
        "budget_check": budget_check,
        "goal_hours": GOAL_HOURS,
        "goal_met": bool(total / 3600 <= GOAL_HOURS),
        "assumptions": assumptions(node, here_cores, cfg),
        "measured_sizes": [{k: r[k] for k in ("n_train", "n_val", "steps", "counts")}
                           for r in measured["runs"]],
    }


def assumptions(node: Node, here_cores: int, cfg: Any) -> list[str]:
    """The projection's assumptions, in words (printed under the table, kept in the JSON)."""
    return [
        f"GPU: {node.gpu}, {node.fp32_tflops} TFLOPS FP32 / {node.bf16_tflops} BF16 dense peak, "
        f"sustained {node.sustained_share:.0%} of it over a stage's network work "
        f"(train.amp: {str(cfg.train.amp).lower()}; infer and evaluate run in FP32)",
        "host work of a network stage: its time per item here times the share of its library "
        "call (a training step, an MC batch, an evaluation batch) spent outside torch operators "
        "(torch's profiler: Python, numpy, the numba Welch kernel, copies), on the node's CPU at "
        f"{node.host_speedup:g}x this machine's per-core speed, not overlapped with the GPU "
        "(the goal is judged on this; the overlapped figure is the bound where all of it is "
        "the launching of kernels that run meanwhile); the operators' elementwise work (FLOPs "
        "not counted) is inside the sustained share",
        f"CPU stages: measured here on {here_cores} cores; filter and search split over "
        f"{node.cores} cores (--shard-count / train.num_threads), linear scaling; prepare as "
        "measured (one process; once per data set, not per recursion)",
        "fixed cost a of t = a + b n (imports, model build, numba compilation) as measured here",
        "the rehearsal's networks are a few steps old: time and FLOPs per item do not depend "
        "on the weights; the search's rendering grows a little with the predicted polygons' area",
    ]


def _si(x: float | None, unit: str = "") -> str:
    if x is None:
        return "-"
    for scale, prefix in ((1e12, "T"), (1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:.1f} {prefix}{unit}"
    return f"{x:.0f} {unit}".strip()


def _duration(seconds: float) -> str:
    if seconds >= 3600:
        return f"{seconds / 3600:.2f} h"
    if seconds >= 60:
        return f"{seconds / 60:.1f} min"
    return f"{seconds:.0f} s"


def show(record: dict[str, Any]) -> None:
    """Print the per-stage table, the recursion's total against the goal and the assumptions."""
    full = record["full_size"]
    print(f"cost of one PASCAL3D+ recursion, profile {record['profile']}: {full['train']:,} train "
          f"({full['unlabeled']:,} unlabeled) / {full['test']:,} test entries")
    head = (f"{'stage':<12}{'items':>10}{'FLOPs/item':>12}{'s/item here':>12}{'host/sample':>12}"
            f"{'host peak':>11}{'device':>10}{'here':>10}{'node':>10}  where")
    print(head)
    for stage in rehearsal.STAGES:
        r = record["stages"][stage]
        name = stage if r["per_recursion"] else f"({stage})"
        print(f"{name:<12}{r['items']:>10,}{_si(r['flops_per_item'], 'F'):>12}"
              f"{r['seconds_per_item_here']:>12.4f}{_si(r['host_bytes_per_sample'], 'B'):>12}"
              f"{_si(r['host_peak_bytes'], 'B'):>11}{_si(r['device_bytes'], 'B'):>10}"
              f"{_duration(r['here_seconds']):>10}{_duration(r['projected_seconds']):>10}"
              f"  {r['where']}{' (noisy: no growth measured)' if r['noisy'] else ''}")
    print(summary_line(record))
    print("(stage): once, not per recursion. Assumptions:")
    for line in record["assumptions"]:
        print(f"  - {line}")


def summary_line(record: dict[str, Any]) -> str:
    """The recursion's projected hours against the goal, its dominant stage, and the hours with
    the CPU stages in one process (the projection before they were sharded)."""
    met = "met" if record["goal_met"] else "NOT met"
    return (f"one recursion (infer, filter, search, train, evaluate) on the node: "
            f"{record['projected_recursion_hours']:.2f} h (goal <= {record['goal_hours']:g} h: "
            f"{met}); the dominant stage: {record['dominant_stage']}; with the host work "
            f"overlapping the GPU's: {record['projected_recursion_hours_overlapped']:.2f} h; with "
            f"the CPU stages in one process: "
            f"{record['projected_recursion_hours_cpu_stages_one_process']:.2f} h")


PLURAL = {"view": "views", "sample": "samples", "entry": "entries"}


def markdown(record: dict[str, Any]) -> str:
    """The table, the summary and the assumptions as Markdown (docs/pascal3d.md quotes it; a
    test checks the quote against ``reports/bench/cost.json``)."""
    full = record["full_size"]
    node = record["node"]
    sizes = " and ".join(str(m["counts"]["train"]) for m in record["measured_sizes"])
    lines = [
        f"Profile `{record['profile']}`, {full['train']:,} train ({full['labeled']:,} labeled, "
        f"{full['unlabeled']:,} unlabeled) / {full['test']:,} test entries; measured on "
        f"{record['here_cores']} cores at {sizes} training entries; projected onto one "
        f"{node['gpu']} and {node['cores']} CPU cores.",
        "",
        "| stage | items | FLOPs / item | s / item here | host memory, peak | device memory | "
        "here | node | where |",
        "|---|--:|--:|--:|--:|--:|--:|--:|---|",
    ]
    for stage in rehearsal.STAGES:
        r = record["stages"][stage]
        name = f"`{stage}`" if r["per_recursion"] else f"(`{stage}`, once)"
        device = "-" if r["device_bytes"] is None else (
            f"{_si(r['device_bytes'], 'B')} (batch {r['device_batch']})")
        lines.append(
            f"| {name} | {r['items']:,} {PLURAL[r['item']]} | {_si(r['flops_per_item'], 'F')} | "
            f"{r['seconds_per_item_here']:.4f} | {_si(r['host_peak_bytes'], 'B')} | {device} | "
            f"{_duration(r['here_seconds'])} | {_duration(r['projected_seconds'])} | "
            f"{r['where']}{' (noisy)' if r['noisy'] else ''} |")
    check = record["budget_check"]
    lines += ["", summary_line(record)[0].upper() + summary_line(record)[1:] + ".", "",
              f"The budget check (`--epochs {','.join(map(str, check['epochs']))}`, "
              f"{sum(check['epochs'])} passes over {check['labeled']:,} labeled entries, "
              f"{check['views']:,} views) at `train_r0`'s projected rate: "
              f"{_duration(check['projected_seconds'])} on the node (training only).", "",
              "Assumptions:", ""]
    lines += [f"- {line}" for line in record["assumptions"]]
    return "\n".join(lines) + "\n"


DOCS = ROOT / "docs" / "pascal3d.md"
BLOCK_START = ("<!-- cost: generated from reports/bench/cost.json by "
               "`python -m benchmarks.cost --docs` -->")
BLOCK_END = "<!-- end cost -->"


def with_table(text: str, record: dict[str, Any]) -> str:
    """``text`` (docs/pascal3d.md) with its generated block replaced by :func:`markdown`."""
    if text.count(BLOCK_START) != 1 or text.count(BLOCK_END) != 1:
        raise ValueError(f"{DOCS}: expected one block between {BLOCK_START} and {BLOCK_END}")
    head, rest = text.split(BLOCK_START)
    _, tail = rest.split(BLOCK_END)
    return f"{head}{BLOCK_START}\n{markdown(record)}{BLOCK_END}{tail}"


def run(profile: str = "pascal3d", out: Path = REPORTS / "cost.json",
        sizes: tuple[tuple[int, int, int], ...] = SIZES, extra: dict[str, Any] | None = None,
        node: Node = Node(), log: Callable[[str], None] = print) -> dict[str, Any]:
    """Measure, project, write ``out`` and return the record."""
    start = time.perf_counter()
    measured = measure(profile, sizes, extra, log=log)
    record = project(measured, node)
    record["measured_seconds_total"] = time.perf_counter() - start
    record["environment"] = environment()
    record["probes"] = measured["probes"]
    record["runs"] = measured["runs"]
    record["extra"] = extra or {}
    _write(out, record)
    return record


def reproject(path: Path, node: Node = Node()) -> dict[str, Any]:
    """:func:`project` again on the measurements a record at ``path`` holds (the assumptions or
    the projection changed, the measurements did not); rewrites ``path``."""
    old = json.loads(path.read_text())
    from pph.config import load_config

    with tempfile.TemporaryDirectory(prefix="pph-cost-") as tmp:
        cfg = load_config(rehearsal.write_params(Path(tmp), old["profile"], old.get("extra", {})))
    measured = {"profile": old["profile"], "runs": old["runs"], "probes": old["probes"],
                "config": cfg}
    record = project(measured, node, old["here_cores"])
    record |= {k: old[k] for k in ("measured_seconds_total", "environment", "probes", "runs")}
    record["extra"] = old.get("extra", {})
    _write(path, record)
    return record


def _write(path: Path, record: dict[str, Any]) -> None:
    from pipeline.runtime.atomic import write_text

    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps(record, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="pascal3d")
    parser.add_argument("--out", type=Path, default=REPORTS / "cost.json")
    parser.add_argument("--docs", action="store_true",
                        help=f"measure nothing: render --out's JSON into {DOCS.name}'s table")
    parser.add_argument("--reproject", action="store_true",
                        help="measure nothing: project --out's measurements again")
    args = parser.parse_args()
    if args.reproject:
        show(reproject(args.out))
        print(f"wrote {args.out}")
    elif args.docs:
        from pipeline.runtime.atomic import write_text

        write_text(DOCS, with_table(DOCS.read_text(), json.loads(args.out.read_text())))
        print(f"wrote {DOCS} from {args.out}")
    else:
        show(run(args.profile, args.out))
        print(f"wrote {args.out}")
