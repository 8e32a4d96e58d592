"""The semi-supervised benchmark's report: the paper's Table 1 (MPJPE, Stress per labeled
fraction, recursion 0 against the final one) and Table 3 (2D L2 all / visible), the ablations
at one fraction, the seed-to-seed spread, the goals, and the recursion figures.

Input is one dictionary per experiment run, ``{recursion: {"metrics": ..., "filter": ...,
"search": ...}}``, with the JSON the ``evaluate``, ``filter`` and ``search`` stages write
(``reports/<rK>/{per_category,filter,search}.json``); :func:`summarise` turns a set of runs
into one JSON-able summary of their :func:`curves`; :mod:`pipeline.report.study_markdown` and
:mod:`pipeline.report.study_figures` present it (the search's plane choices:
:mod:`pipeline.report.search_choices`). Nothing here runs DVC or reads files: ``pph benchmark
report`` collects the runs (pph/tools/bench_runs.py).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

from pipeline.report.seeds import (
    LEVER_SEED,
    improves_every_step,
    last_value,
    mean_curve,
    sample_std,
    seed_runs,
    seed_table,
    step_changes,
    worst_step,
)

TEST_METRICS = ("mpjpe", "stress", "l2_all", "l2_vis", "miou")
UNLABELED_METRICS = ("l2_all", "mpjpe", "miou")


@dataclass(frozen=True)
class RunSpec:
    """One experiment of the benchmark: its DVC experiment name, role and setting."""

    name: str
    group: str  # "fraction" | "ablation" | "seed" | "training" (see summarise)
    label: str  # what a reader sees in a table
    labeled_fraction: float
    seed: int = 0
    overrides: tuple[str, ...] = ()  # ``-S key=value`` beyond the benchmark profile
    targets: tuple[str, ...] = ()  # stages to reproduce; empty: the whole DAG
    repeats: str = ""  # group "lever-seed": the seed-0 ablation this run repeats at ``seed``


def recursion_order(run: dict[str, dict]) -> list[str]:
    """``r0, r1, ...`` present in a run, numerically ordered."""
    keys = [k for k in run if k.startswith("r") and k[1:].isdigit()]
    return sorted(keys, key=lambda k: int(k[1:]))


def _mean(d: dict | None, *path: str) -> float | None:
    for key in path:
        if not isinstance(d, dict) or key not in d:
            return None
        d = d[key]
    if isinstance(d, dict):
        d = d.get("mean")
    return None if d is None else float(d)


REGION_KEYS = ("object_certain_fraction", "object_certain_accuracy", "background_certain_accuracy")


def curves(run: dict[str, dict]) -> dict[str, Any]:
    """Per-recursion means of one run: test metrics, unlabeled-train metrics, pseudo-labels.

    ``pseudo`` rows describe the pseudo-labels *made for* recursion ``rK`` (from model
    ``r(K-1)``), so they start at ``r1``.
    """
    order = recursion_order(run)
    out: dict[str, Any] = {"recursions": order, "test": {}, "unlabeled": {}, "pseudo": {}}
    for m in TEST_METRICS:
        out["test"][m] = [_mean(run[r].get("metrics"), "test", m) for r in order]
    for m in UNLABELED_METRICS:
        out["unlabeled"][m] = [_mean(run[r].get("metrics"), "unlabeled", m) for r in order]
    for key, stage, field in (
        ("certain_fraction", "filter", "certain_fraction"),
        ("certain_accuracy", "filter", "certain_accuracy"),
        *((key, "filter", key) for key in REGION_KEYS),
        ("direction_accuracy", "filter", "direction_accuracy"),
        ("moved_fraction", "search", "moved_fraction"),
        ("target_error_before_px", "search", "error_before_px"),
        ("target_error_after_px", "search", "error_after_px"),
    ):
        out["pseudo"][key] = [_mean(run[r].get(stage), field) for r in order]
    for key in REGION_KEYS:  # reported by the filter since d7de0b8: absent from older runs
        if all(v is None for v in out["pseudo"][key]):
            del out["pseudo"][key]
    # correctly labeled certain pixels as a share of all pixels (product of the two means)
    out["pseudo"]["correct_certain_fraction"] = [
        None if f is None or a is None else f * a
        for f, a in zip(out["pseudo"]["certain_fraction"], out["pseudo"]["certain_accuracy"],
                        strict=True)]
    return out


def _first(values: list[float | None]) -> float | None:
    return values[0] if values else None


def gap_closed(r0: float | None, final: float | None, full: float | None) -> float | None:
    """Share of the recursion-0-to-100 %-model gap the final recursion closes (1 = all)."""
    if r0 is None or final is None or full is None or math.isclose(r0, full):
        return None
    return (r0 - final) / (r0 - full)


def summarise(specs: list[RunSpec], runs: dict[str, dict], ablation_fraction: float,
              self_training: str, reference: str) -> dict[str, Any]:
    """The benchmark summary (JSON-able) from the runs found, by experiment name.

    Args:
        specs: the planned experiments (missing runs are listed as such).
        runs: experiment name -> :func:`curves` of its
            ``{recursion: {"metrics"|"filter"|"search": dict}}`` (the per-recursion means, which
            is all the summary reads: ``pph benchmark`` keeps them in its committed records).
        ablation_fraction: the labeled fraction of the ablations and seed runs.
        self_training: name of the no-search ablation (plain self-training).
        reference: name of the full-method run at ``ablation_fraction``, seed 0.
    """
    found = {s.name: runs[s.name] for s in specs if s.name in runs}
    missing = [s.name for s in specs if s.name not in runs]
    full_model = next(
        (s.name for s in specs if s.group == "fraction" and s.labeled_fraction >= 1.0), None
    )
    full_test = found.get(full_model, {}).get("test", {}) if full_model else {}
    full_vals = {m: _first(full_test.get(m, [])) for m in TEST_METRICS}

    table = []
    for s in specs:
        if s.group != "fraction" or s.name not in found:
            continue
        t = found[s.name]["test"]
        row = {"name": s.name, "labeled_fraction": s.labeled_fraction,
               "recursions": len(found[s.name]["recursions"]) - 1}
        for m in TEST_METRICS:
            row[f"{m}_r0"], row[f"{m}_final"] = _first(t[m]), last_value(t[m])
        table.append(row)
    table.sort(key=lambda r: r["labeled_fraction"])

    ablations = []
    for s in specs:
        at_fraction = s.group == "training" and s.labeled_fraction == ablation_fraction
        if s.name not in found or not (s.group == "ablation" or s.name == reference
                                       or at_fraction):
            continue
        t = found[s.name]["test"]
        ablations.append({"name": s.name, "label": s.label,
                          **{m: last_value(t[m]) for m in TEST_METRICS}})

    seeds = seed_runs(specs, found, reference, self_training)
    full_seeds = list(seeds["full"].values())
    spread: dict[str, Any] = {"runs": full_seeds}
    for m in ("mpjpe", "l2_all"):
        finals = [last_value(found[n]["test"][m]) for n in full_seeds]
        r0s = [_first(found[n]["test"][m]) for n in full_seeds]
        steps = [b - a for n in full_seeds for a, b in itertools.pairwise(found[n]["test"][m])
                 if a is not None and b is not None]
        gains = [b - a for a, b in zip(r0s, finals, strict=True)
                 if a is not None and b is not None]
        spread[m] = {"final_std": sample_std([v for v in finals if v is not None]),
                     "r0_std": sample_std([v for v in r0s if v is not None]),
                     "gain_std": sample_std(gains), "gains": gains, "steps": steps}

    paired = seed_table(seeds, found)
    goals = _goals(found, seeds, paired, full_vals)
    return {"runs": found, "missing": missing, "table": table, "ablations": ablations,
            "seeds": paired, "levers": _levers(specs, found, seeds, full_vals),
            "training": _training_rows(specs, found),
            "full_model": full_model, "reference": reference, "self_training": self_training,
            "ablation_fraction": ablation_fraction, "spread": spread, "goals": goals}


def _levers(specs: list[RunSpec], found: dict, seeds: dict[str, dict[int, str]],
            full_vals: dict) -> dict[str, Any]:
    """Each ablation that has repeats at other seeds (group ``lever-seed``): its seed runs
    against the full method's, paired per seed (``seed_table``'s "self_training" side is the
    full method here: positive differences favour the lever), and the goals measured with the
    lever as the method."""
    out: dict[str, Any] = {}
    for s in specs:
        if s.group != "ablation" or s.name not in found:
            continue
        runs = {r.seed: r.name for r in specs
                if r.group == LEVER_SEED and r.repeats == s.name and r.name in found}
        if not runs:
            continue
        runs = dict(sorted({s.seed: s.name, **runs}.items()))
        as_method = {"full": runs, "self_training": seeds["self_training"]}
        out[s.name] = {
            "label": s.label,
            "vs_full": seed_table({"full": runs, "self_training": seeds["full"]}, found),
            "goals": _goals(found, as_method, seed_table(as_method, found), full_vals),
        }
    return out


def _training_rows(specs: list[RunSpec], found: dict) -> list[dict[str, Any]]:
    """Each "training" run (another way to train the recursions) beside the "fraction" run of
    the same labeled fraction and seed: recursion 0, the default's final and its final."""
    rows = []
    for s in specs:
        if s.group != "training" or s.name not in found:
            continue
        base = next((b.name for b in specs if b.group == "fraction" and b.name in found
                     and b.labeled_fraction == s.labeled_fraction and b.seed == s.seed), None)
        if base is None:
            continue
        row = {"name": s.name, "label": s.label, "default": base,
               "labeled_fraction": s.labeled_fraction}
        for m in ("mpjpe", "l2_all"):
            row[f"{m}_r0"] = _first(found[base]["test"][m])
            row[f"{m}_default"] = last_value(found[base]["test"][m])
            row[f"{m}_variant"] = last_value(found[s.name]["test"][m])
        rows.append(row)
    return sorted(rows, key=lambda r: r["labeled_fraction"])


def _goal(goal: str, measured: Any, shown: str, met: bool | None, **extra: Any
          ) -> dict[str, Any]:
    return {"goal": goal, "measured": measured, "shown": shown, "met": met, **extra}


def _goals(found: dict, seeds: dict[str, dict[int, str]], paired: dict[str, Any],
           full_vals: dict) -> list[dict[str, Any]]:
    """#19's goals, on the full method's seed runs (means over seeds; one run: its values)."""
    names = list(seeds["full"].values())
    goals: list[dict[str, Any]] = []
    for m, label in (("mpjpe", "MPJPE"), ("l2_all", "2D L2 (all)")):
        r0 = mean_curve(names, found, "test", m)[:1]
        final = paired[m]["full"]["mean"]
        closed = gap_closed(r0[0] if r0 else None, final, full_vals[m])
        goals.append(_goal(f"final recursion closes >= 50 % of the {label} gap (recursion 0 "
                           "-> 100 % model), mean over seeds", closed, cell(closed, pct=True),
                           None if closed is None else closed >= 0.5))
    for m, label, higher in (("mpjpe", "MPJPE", False), ("l2_all", "2D L2 (all)", False),
                             ("miou", "mIoU (segmentation branch)", True)):
        worst = worst_step(step_changes(names, found, "test", m), higher_is_better=higher)
        shown = "–" if worst is None else (
            f"worst mean step {worst['step']} {worst['mean']:+.3f}, seed std of that step "
            f"{cell(worst['std'], digits=3)}")
        goals.append(_goal(f"no recursion worse than the one before on {label} by more than "
                           "the seed std of that step's change", worst, shown,
                           None if worst is None else worst["met"]))
    full, st = paired["mpjpe"]["full"]["mean"], paired["mpjpe"]["self_training"]["mean"]
    rel = None if full is None or st is None else (st - full) / st
    favour = paired["mpjpe"]["paired"]["all_favour_full"]
    n_pairs = len(paired["mpjpe"]["paired"]["per_seed"])
    shown = (f"{cell(rel, pct=True)}; better on every seed: "
             f"{'–' if favour is None else 'yes' if favour else 'no'} ({n_pairs} paired)")
    goals.append(_goal(">= 10 % better relative MPJPE than plain self-training (means over "
                       "seeds), and better on every seed (paired)", rel, shown,
                       None if rel is None else rel >= 0.10 and favour is not False))
    checks = {
        "certain-pixel accuracy": improves_every_step(
            mean_curve(names, found, "pseudo", "certain_accuracy")[1:]),
        "unlabeled mIoU": improves_every_step(mean_curve(names, found, "unlabeled", "miou")),
        "2D target error": improves_every_step(
            mean_curve(names, found, "pseudo", "target_error_after_px")[1:],
            higher_is_better=False),
    }
    shown = "; ".join(f"{k}: {'yes' if v else 'no' if v is not None else '–'}"
                      for k, v in checks.items())
    known = [v for v in checks.values() if v is not None]
    goals.append(_goal("pseudo-label quality on the unlabeled samples improves every "
                       "recursion (means over seeds)", checks, shown,
                       all(known) if known else None))
    return goals


# --------------------------------------------------------------------------------------------
# Presentation
# --------------------------------------------------------------------------------------------


def cell(v: float | None, pct: bool = False, digits: int = 2) -> str:
    if v is None:
        return "–"
    return f"{v:.1%}" if pct else f"{v:.{digits}f}"
