"""Claims across seeds for the benchmark report: the full method and plain self-training at the
ablation fraction, run with several seeds; per-seed finals, their mean and spread, the paired
per-seed difference, and the seed noise of every recursion-to-recursion change.

``found`` is :func:`pipeline.report.study.summarise`'s ``{run name: curves(run)}``. The seed runs
of the full method are the reference run (seed 0) and the specs of group ``"seed"``; those of
plain self-training are its ablation run (seed 0) and the specs of group
:data:`SELF_TRAINING_SEED`. Runs pair by their spec's ``seed``.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

SELF_TRAINING_SEED = "seed-self-training"
LEVER_SEED = "lever-seed"  # an ablation repeated at another seed (RunSpec.repeats names it)
PAIRED_METRICS = ("mpjpe", "l2_all")


def sample_std(values: list[float]) -> float | None:
    """Sample standard deviation; None with fewer than two values."""
    return float(np.std(values, ddof=1)) if len(values) >= 2 else None


def mean_or_none(values: list[float]) -> float | None:
    """The mean, or None for no values."""
    return float(np.mean(values)) if values else None


def last_value(values: list[float | None]) -> float | None:
    """The last value that is not None (a run's final recursion), or None."""
    kept = [v for v in values if v is not None]
    return kept[-1] if kept else None


def seed_runs(specs: list, found: dict, reference: str, self_training: str
              ) -> dict[str, dict[int, str]]:
    """``{"full": {seed: run}, "self_training": {seed: run}}`` of the runs found."""
    out: dict[str, dict[int, str]] = {"full": {}, "self_training": {}}
    for s in specs:
        if s.name not in found:
            continue
        if s.name == reference or s.group == "seed":
            out["full"].setdefault(s.seed, s.name)
        elif s.name == self_training or s.group == SELF_TRAINING_SEED:
            out["self_training"].setdefault(s.seed, s.name)
    return out


def seed_table(runs: dict[str, dict[int, str]], found: dict) -> dict[str, Any]:
    """Per metric: each method's final test value per seed with mean and std, and the paired
    difference self-training minus full method per seed (positive: the full method is better),
    with its mean, std and whether every seed favours the full method."""
    table: dict[str, Any] = {"runs": runs}
    for m in PAIRED_METRICS:
        row: dict[str, Any] = {}
        for method, by_seed in runs.items():
            finals = {seed: last_value(found[name]["test"][m]) for seed, name in by_seed.items()}
            finals = {k: v for k, v in sorted(finals.items()) if v is not None}
            row[method] = {"per_seed": finals, "mean": mean_or_none(list(finals.values())),
                           "std": sample_std(list(finals.values()))}
        full, st = row["full"]["per_seed"], row["self_training"]["per_seed"]
        paired = {seed: st[seed] - full[seed] for seed in sorted(full) if seed in st}
        diffs = list(paired.values())
        row["paired"] = {"per_seed": paired, "mean": mean_or_none(diffs), "std": sample_std(diffs),
                         "all_favour_full": all(d > 0 for d in diffs) if diffs else None}
        table[m] = row
    return table


def step_changes(names: list[str], found: dict, split: str, metric: str) -> list[dict[str, Any]]:
    """Recursion ``k-1 -> k`` for every ``k``: each seed run's change of ``metric`` on
    ``split``, their mean and their std (the seed noise of that step)."""
    per_run = []
    for name in names:
        values = found[name][split][metric]
        per_run.append([None if a is None or b is None else b - a
                        for a, b in itertools.pairwise(values)])
    steps = []
    for k in range(max((len(c) for c in per_run), default=0)):
        changes = [c[k] for c in per_run if k < len(c) and c[k] is not None]
        steps.append({"step": f"r{k}->r{k + 1}", "changes": changes, "mean": mean_or_none(changes),
                      "std": sample_std(changes)})
    return steps


def worst_step(steps: list[dict[str, Any]], higher_is_better: bool = False
               ) -> dict[str, Any] | None:
    """The step whose mean change is most against the metric, measured in its own seed noise:
    ``{"step", "mean", "std", "met"}`` with ``met`` when no step's mean change goes the wrong way
    by more than its std (None when a step has fewer than two seeds)."""
    sign = -1.0 if higher_is_better else 1.0
    rated = [s for s in steps if s["mean"] is not None]
    if not rated:
        return None
    worst = max(rated, key=lambda s: sign * s["mean"] - (s["std"] or 0.0))
    met = None
    if all(s["std"] is not None for s in rated):
        met = all(sign * s["mean"] <= s["std"] for s in rated)
    return {"step": worst["step"], "mean": worst["mean"], "std": worst["std"], "met": met}


def mean_curve(names: list[str], found: dict, part: str, metric: str) -> list[float | None]:
    """Per recursion, the mean over ``names`` of ``found[name][part][metric]``."""
    columns = [found[n][part][metric] for n in names]
    out = []
    for k in range(max((len(c) for c in columns), default=0)):
        values = [c[k] for c in columns if k < len(c) and c[k] is not None]
        out.append(mean_or_none(values))
    return out


def improves_every_step(values: list[float | None], higher_is_better: bool = True
                        ) -> bool | None:
    """Whether each recursion improves on the one before (None with fewer than two values)."""
    kept = [v for v in values if v is not None]
    if len(kept) < 2:
        return None
    return all((b > a) if higher_is_better else (b < a) for a, b in itertools.pairwise(kept))
