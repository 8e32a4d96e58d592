"""The semi-supervised benchmark's report: the paper's Table 1 (MPJPE, Stress per labeled
fraction, recursion 0 against the final one) and Table 3 (2D L2 all / visible), the ablations
at one fraction, the seed-to-seed spread, the goals, and the recursion figures.

Input is one dictionary per experiment run, ``{recursion: {"metrics": ..., "filter": ...,
"search": ...}}``, with the JSON the ``evaluate``, ``filter`` and ``search`` stages write
(``reports/<rK>/{metrics,filter,search}.json``); :func:`summarise` turns a set of runs into one
JSON-able summary of their :func:`curves`, :func:`render_markdown` and :func:`plot_test_curves` /
:func:`plot_unlabeled_curves` present it. Nothing here runs DVC or reads files: ``pph
benchmark report`` collects the runs (pph/tools/bench_runs.py).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.eval.evaluation import UNITS
from pipeline.eval.metrics import SOURCE_PX
from pipeline.report.charts import finish, unit_label
from pipeline.report.seeds import (
    LEVER_SEED,
    PAIRED_METRICS,
    improves_every_step,
    last_value,
    mean_curve,
    sample_std,
    seed_runs,
    seed_table,
    step_changes,
    worst_step,
)
from pipeline.report.tables import LABELS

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
                           "-> 100 % model), mean over seeds", closed, _f(closed, pct=True),
                           None if closed is None else closed >= 0.5))
    for m, label, higher in (("mpjpe", "MPJPE", False), ("l2_all", "2D L2 (all)", False),
                             ("miou", "mIoU (segmentation branch)", True)):
        worst = worst_step(step_changes(names, found, "test", m), higher_is_better=higher)
        shown = "–" if worst is None else (
            f"worst mean step {worst['step']} {worst['mean']:+.3f}, seed std of that step "
            f"{_f(worst['std'], digits=3)}")
        goals.append(_goal(f"no recursion worse than the one before on {label} by more than "
                           "the seed std of that step's change", worst, shown,
                           None if worst is None else worst["met"]))
    full, st = paired["mpjpe"]["full"]["mean"], paired["mpjpe"]["self_training"]["mean"]
    rel = None if full is None or st is None else (st - full) / st
    favour = paired["mpjpe"]["paired"]["all_favour_full"]
    n_pairs = len(paired["mpjpe"]["paired"]["per_seed"])
    shown = (f"{_f(rel, pct=True)}; better on every seed: "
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


def _f(v: float | None, pct: bool = False, digits: int = 2) -> str:
    if v is None:
        return "–"
    return f"{v:.1%}" if pct else f"{v:.{digits}f}"


DETAIL = "benchmark_runs.md"  # beside benchmark.md: every run's tables
NOTES = "benchmark_notes.md"  # beside benchmark.md: the narrative, measured by hand


def render_markdown(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    """``reports/benchmark.md`` from :func:`summarise`'s summary: the tables and figures a
    reader needs first; ``meta`` carries the title, intro and generated sections. Every run's
    tables are :func:`render_detail`'s, the narrative is :data:`NOTES`."""
    s = summary
    lines = [f"# {meta.get('title', 'Semi-supervised benchmark')}", ""]
    lines += [meta.get("intro", ""), ""]
    lines += ["## Table 1: MPJPE and Stress (test split, mean over categories)", "",
              "| labeled | recursions | MPJPE r0 | MPJPE final | Stress r0 | Stress final |",
              "|---|---|---|---|---|---|"]
    for r in s["table"]:
        lines.append(f"| {r['labeled_fraction']:.0%} | {r['recursions']} | {_f(r['mpjpe_r0'])} | "
                     f"{_f(r['mpjpe_final'])} | {_f(r['stress_r0'])} | {_f(r['stress_final'])} |")
    lines += ["", "## Table 3: 2D keypoint L2 (test split, pixels of the 64 px image)", "",
              "| labeled | L2 all r0 | L2 all final | L2 vis r0 | L2 vis final | mIoU r0 | "
              "mIoU final |", "|---|---|---|---|---|---|---|"]
    for r in s["table"]:
        lines.append(f"| {r['labeled_fraction']:.0%} | {_f(r['l2_all_r0'])} | "
                     f"{_f(r['l2_all_final'])} | {_f(r['l2_vis_r0'])} | {_f(r['l2_vis_final'])} | "
                     f"{_f(r['miou_r0'], digits=3)} | {_f(r['miou_final'], digits=3)} |")
    lines += ["", f"Per recursion and run: [{DETAIL}]({DETAIL}).", ""]
    lines += [f"## Ablations at {s['ablation_fraction']:.0%} labels (final recursion, test)",
              "", "| variant | " + " | ".join(LABELS[m] for m in TEST_METRICS) + " |",
              "|---|" + "---|" * len(TEST_METRICS)]
    for a in s["ablations"]:
        lines.append(f"| {a['label']} | " + " | ".join(
            _f(a[m], digits=3 if m == "miou" else 2) for m in TEST_METRICS) + " |")
    if s.get("training"):
        lines += ["", "## Recursion training per labeled fraction (final recursion, test)", "",
                  "| labeled | variant | MPJPE r0 | MPJPE default | MPJPE variant | L2 all r0 | "
                  "L2 all default | L2 all variant |", "|---|---|---|---|---|---|---|---|"]
        for r in s["training"]:
            lines.append(f"| {r['labeled_fraction']:.0%} | {r['label']} | " + " | ".join(
                _f(r[f"{m}_{k}"]) for m in ("mpjpe", "l2_all")
                for k in ("r0", "default", "variant")) + " |")
    lines += ["", "## Seed-to-seed spread", ""]
    sp = s["spread"]
    lines.append(f"Runs at {s['ablation_fraction']:.0%} labels with different seeds: "
                 f"{', '.join(sp['runs']) or '–'}.")
    for m in ("mpjpe", "l2_all"):
        lines.append(f"- {LABELS[m]}: std over seeds of recursion 0 {_f(sp[m]['r0_std'])}, of "
                     f"the final recursion {_f(sp[m]['final_std'])}, of the gain (final - r0) "
                     f"{_f(sp[m]['gain_std'])}; gains "
                     f"{', '.join(f'{x:+.2f}' for x in sp[m]['gains']) or '–'}; every "
                     f"recursion-to-recursion change "
                     f"{', '.join(f'{x:+.2f}' for x in sp[m]['steps']) or '–'}")
    lines += _seed_lines(s["seeds"])
    lines += ["", "## Goals", ""]
    lines += _goal_rows(s["goals"])
    if s.get("levers"):
        lines += ["", "Each lever across seeds: [" + DETAIL + "](" + DETAIL + ")."]
    lines += ["", "## Figures", "",
              "![test metrics against recursion](benchmark/recursions.png)", "",
              "![unlabeled training samples against recursion](benchmark/unlabeled.png)", ""]
    for title, body in meta.get("sections", []):
        lines += [f"## {title}", "", body.strip(), ""]
    lines += ["## More", "",
              f"- [{DETAIL}]({DETAIL}) (generated with this file): every run per recursion, the "
              "levers across seeds, the pseudo-labels on the unlabeled samples, time per run "
              "and the search's plane choices.",
              f"- [{NOTES}]({NOTES}) (written by hand, each figure with the command that "
              "measured it): where we depart from the paper and why, what limits the gain, "
              "the levers tried, the throughput levers.", ""]
    if s["missing"]:
        stale = s.get("stale", {})
        absent = [m for m in s["missing"] if m not in stale]
        lines += ["## Not run", ""]
        if absent:
            lines += ["Planned but without results: " + ", ".join(absent) + ".", ""]
        if stale:
            lines += ["Run, but with other params than the plan's (HEAD's `params.yaml` with "
                      "the experiment's overrides), so left out until rerun:", ""]
            lines += [f"- {name}: {'; '.join(found)}" for name, found in stale.items()]
            lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def render_detail(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    """``reports/benchmark_runs.md``: every run's test metrics per recursion, each lever across
    seeds, the pseudo-label tables and ``meta``'s ``detail_sections``."""
    s = summary
    lines = [f"# {meta.get('title', 'Semi-supervised benchmark')}: every run", "",
             "Generated with `benchmark.md` by `pph benchmark report`, from the same records.", "",
             "## Per recursion (test)", ""]
    lines += _recursion_table(s, "test", TEST_METRICS)
    for name, lever in s.get("levers", {}).items():
        lines += _lever_lines(name, lever)
    lines += ["", "## Pseudo-labels on the unlabeled training samples", ""]
    lines += _pseudo_tables(s)
    lines.append("")
    for title, body in meta.get("detail_sections", []):
        lines += [f"## {title}", "", body.strip(), ""]
    return "\n".join(lines).rstrip() + "\n"


def _goal_rows(goals: list[dict[str, Any]]) -> list[str]:
    lines = ["| goal | measured | met |", "|---|---|---|"]
    for g in goals:
        met = "–" if g["met"] is None else ("yes" if g["met"] else "**no**")
        lines.append(f"| {g['goal']} | {g['shown']} | {met} |")
    return lines


def _paired_table(t: dict[str, Any], method: str, other: str) -> list[str]:
    """A :func:`seed_table` as markdown rows: per metric the "full" side (labelled
    ``method``), the "self_training" side (``other``) and their paired difference, per seed
    with mean and std."""
    seeds = sorted(set(t["runs"]["full"]) | set(t["runs"]["self_training"]))
    lines = ["| metric | method | " + " | ".join(f"seed {k}" for k in seeds)
             + " | mean | std |", "|---|---|" + "---|" * (len(seeds) + 2)]
    for m in PAIRED_METRICS:
        for key, label in (("full", method), ("self_training", other),
                           ("paired", "paired difference")):
            row = t[m][key]
            cells = [_f(row["per_seed"].get(k)) for k in seeds]
            lines.append(f"| {LABELS[m]} | {label} | " + " | ".join(cells)
                         + f" | {_f(row['mean'])} | {_f(row['std'])} |")
    return lines


def _lever_lines(name: str, lever: dict[str, Any]) -> list[str]:
    """One lever across seeds: its finals beside the full method's, paired, and the goals."""
    t = lever["vs_full"]
    runs, full = t["runs"]["full"], t["runs"]["self_training"]
    lines = ["", f"## Across seeds: {name} ({lever['label']})", "",
             f"Runs: {', '.join(runs.values())}; the full method: {', '.join(full.values())}. "
             "Paired difference = full method - this run on the same seed (positive: the lever "
             "is better).", ""]
    lines += _paired_table(t, name, "full method")
    lines += ["", f"Goals with {name} as the method (against plain self-training's seeds):", ""]
    return lines + _goal_rows(lever["goals"])


def _seed_lines(t: dict[str, Any]) -> list[str]:
    """The seed table: final test values per seed of both methods, mean, std, paired."""
    full, st = t["runs"]["full"], t["runs"]["self_training"]
    lines = ["", "## Seeds: full method and plain self-training (final recursion, test)", "",
             f"Full method: {', '.join(full.values()) or '–'}; plain self-training: "
             f"{', '.join(st.values()) or '–'}. Paired difference = self-training - full "
             "method on the same seed (positive: the full method is better).", ""]
    return lines + _paired_table(t, "full method", "self-training")


def _recursion_table(s: dict, split: str, metrics: tuple[str, ...]) -> list[str]:
    lines = ["| run | recursion | " + " | ".join(LABELS[m] for m in metrics) + " |",
             "|---|---|" + "---|" * len(metrics)]
    for name, c in s["runs"].items():
        for i, r in enumerate(c["recursions"]):
            vals = [c[split][m][i] for m in metrics]
            if all(v is None for v in vals):
                continue
            lines.append(f"| {name} | {r} | " + " | ".join(
                _f(v, digits=3 if m == "miou" else 2) for v, m in zip(vals, metrics,
                                                                       strict=True)) + " |")
    return lines


def _pseudo_tables(s: dict) -> list[str]:
    cols = [("unlabeled", "l2_all", "2D err (model)", False),
            ("unlabeled", "mpjpe", "MPJPE", False),
            ("unlabeled", "miou", "mIoU", False),
            ("pseudo", "certain_fraction", "certain px", True),
            ("pseudo", "certain_accuracy", "certain-px acc.", True),
            ("pseudo", "correct_certain_fraction", "correct certain px", True),
            ("pseudo", "object_certain_fraction", "object px certain", True),
            ("pseudo", "object_certain_accuracy", "object acc.", True),
            ("pseudo", "direction_accuracy", "depth dir. acc.", True),
            ("pseudo", "moved_fraction", "kp moved", True),
            ("pseudo", "target_error_before_px", "target err before", False),
            ("pseudo", "target_error_after_px", "target err after", False)]
    lines = ["Model metrics are those of recursion rK's model on the unlabeled samples; the "
             "pseudo-label columns describe the labels made *for* rK from model r(K-1). "
             "\"object px certain\" and \"object acc.\": the certain share and the "
             "certain-pixel accuracy on the true object's pixels (runs made before the filter "
             "reported them show –).", "",
             "| run | recursion | " + " | ".join(c[2] for c in cols) + " |",
             "|---|---|" + "---|" * len(cols)]
    for name, c in s["runs"].items():
        if all(v is None for v in c["unlabeled"]["l2_all"]):
            continue
        for i, r in enumerate(c["recursions"]):
            vals = []
            for part, key, _, pct in cols:
                # a record of its means only, kept from before a column existed, lacks it
                v = c[part].get(key, [None] * len(c["recursions"]))[i]
                vals.append(_f(v, pct=pct, digits=3 if key == "miou" else 2))
            lines.append(f"| {name} | {r} | " + " | ".join(vals) + " |")
    return lines


def _style_recursion_axis(ax) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.set_xlabel("recursion")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(alpha=0.3)


def plot_test_curves(summary: dict[str, Any], specs: list[RunSpec]) -> bytes:
    """PNG, the paper's recursion figure: each test metric against recursion, one line per
    labeled fraction; the 100 % model as a dashed horizontal line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = ("mpjpe", "stress", "l2_all", "l2_vis")
    fig, axes = plt.subplots(1, len(metrics), figsize=(4 * len(metrics), 3.4))
    full = summary["full_model"]
    for ax, m in zip(axes, metrics, strict=True):
        for s in specs:
            c = summary["runs"].get(s.name)
            if c is None or s.group != "fraction" or s.name == full:
                continue
            x = [int(r[1:]) for r in c["recursions"]]
            ax.plot(x, [np.nan if v is None else v for v in c["test"][m]], marker="o",
                    label=f"{s.labeled_fraction:.0%}")
        if full and full in summary["runs"]:
            v = summary["runs"][full]["test"][m][0]
            if v is not None:
                ax.axhline(v, ls="--", color="k", lw=1, label="100 % (r0)")
        ax.set_title(LABELS[m])
        ax.set_ylabel(unit_label(UNITS[m]))
        _style_recursion_axis(ax)
    return finish(fig, axes)


def plot_unlabeled_curves(summary: dict[str, Any], specs: list[RunSpec]) -> bytes:
    """PNG, the paper's figure on unlabeled samples: the models' 2D error, MPJPE and mIoU on
    the unlabeled training samples, and the certain-pixel accuracy and 2D target error of the
    pseudo-labels, against recursion, one line per labeled fraction below 100 %."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("unlabeled", "l2_all", "2D L2 (all), model", UNITS["l2_all"]),
              ("unlabeled", "mpjpe", "MPJPE", UNITS["mpjpe"]),
              ("unlabeled", "miou", "mIoU", UNITS["miou"]),
              ("pseudo", "certain_accuracy", "certain-pixel accuracy", UNITS["miou"]),
              ("pseudo", "target_error_after_px", "2D target error (after search)", SOURCE_PX)]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.7 * len(panels), 3.4))
    for ax, (part, key, title, unit) in zip(axes, panels, strict=True):
        for s in specs:
            c = summary["runs"].get(s.name)
            if c is None or s.group != "fraction" or s.labeled_fraction >= 1.0:
                continue
            x = [int(r[1:]) for r in c["recursions"]]
            y = [np.nan if v is None else v for v in c[part][key]]
            ax.plot(x, y, marker="o", label=f"{s.labeled_fraction:.0%}")
        ax.set_title(title, fontsize=10)
        ax.set_ylabel(unit_label(unit))
        _style_recursion_axis(ax)
    return finish(fig, axes)


def plane_choice_stats(categories: list[str], chosen_plane: list[np.ndarray],
                       chosen_candidate: list[np.ndarray],
                       planes_per_category: dict[str, int]) -> dict[str, Any]:
    """How the search's eq. 6-7 choices fall, from a ``targets`` artifact's columns.

    Per keypoint: ``chosen_plane`` (local plane, -1 none) and ``chosen_candidate`` of its
    plane in the last round (0 reference, > 0 an exploratory candidate won). Returns the share
    of keypoints without a plane, the share whose plane was won by an exploratory candidate,
    and per category the share of keypoints choosing each plane (sums to 1 - no-plane), the
    categories in name order (as ``benchmark.json`` stores them, so a table rendered from the
    JSON reads the same).
    """
    plane = np.concatenate([np.asarray(p) for p in chosen_plane]) if chosen_plane else np.empty(0)
    cand = (np.concatenate([np.asarray(c) for c in chosen_candidate]) if chosen_candidate
            else np.empty(0))
    with_plane = plane >= 0
    out: dict[str, Any] = {
        "no_plane": float((~with_plane).mean()) if plane.size else None,
        "exploratory_win": float((cand[with_plane] > 0).mean()) if with_plane.any() else None,
        "plane_share": {},
    }
    cats = np.asarray(categories)
    for cat, n_planes in sorted(planes_per_category.items()):
        rows = np.flatnonzero(cats == cat)
        if len(rows) == 0:
            continue
        p = np.concatenate([np.asarray(chosen_plane[i]) for i in rows])
        out["plane_share"][cat] = [round(float((p == j).mean()), 4) for j in range(n_planes)]
    return out


def diagnostics_markdown(diag: dict[str, dict]) -> str:
    """The search's choices per recursion of one run (from :func:`plane_choice_stats`)."""
    lines = ["| recursion | kp without plane | plane won by an exploratory candidate "
             "(last round) | plane shares per category |", "|---|---|---|---|"]
    for r, d in diag.items():
        shares = "; ".join(f"{c}: " + " ".join(f"{v:.2f}" for v in s)
                           for c, s in d["plane_share"].items())
        lines.append(f"| {r} | {_f(d['no_plane'], pct=True)} | "
                     f"{_f(d['exploratory_win'], pct=True)} | {shares} |")
    return "\n".join(lines)
