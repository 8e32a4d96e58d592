"""The benchmark report as Markdown: ``reports/benchmark.md`` (:func:`render_markdown`, the
tables and figures a reader needs first) and ``reports/benchmark_runs.md``
(:func:`render_detail`, every run), from :func:`pipeline.report.study.summarise`'s summary."""

from __future__ import annotations

from typing import Any

from pipeline.report.seeds import (
    PAIRED_METRICS,
)
from pipeline.report.study import TEST_METRICS, cell
from pipeline.report.tables import LABELS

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
        values = " | ".join(cell(r[k]) for k in ("mpjpe_r0", "mpjpe_final", "stress_r0",
                                                  "stress_final"))
        lines.append(f"| {r['labeled_fraction']:.0%} | {r['recursions']} | {values} |")
    lines += ["", "## Table 3: 2D keypoint L2 (test split, pixels of the 64 px image)", "",
              "| labeled | L2 all r0 | L2 all final | L2 vis r0 | L2 vis final | mIoU r0 | "
              "mIoU final |", "|---|---|---|---|---|---|---|"]
    for r in s["table"]:
        values = [cell(r[k]) for k in ("l2_all_r0", "l2_all_final", "l2_vis_r0", "l2_vis_final")]
        values += [cell(r[k], digits=3) for k in ("miou_r0", "miou_final")]
        lines.append(f"| {r['labeled_fraction']:.0%} | " + " | ".join(values) + " |")
    lines += ["", f"Per recursion and run: [{DETAIL}]({DETAIL}).", ""]
    lines += [f"## Ablations at {s['ablation_fraction']:.0%} labels (final recursion, test)",
              "", "| variant | " + " | ".join(LABELS[m] for m in TEST_METRICS) + " |",
              "|---|" + "---|" * len(TEST_METRICS)]
    for a in s["ablations"]:
        lines.append(f"| {a['label']} | " + " | ".join(
            cell(a[m], digits=3 if m == "miou" else 2) for m in TEST_METRICS) + " |")
    if s.get("training"):
        lines += ["", "## Recursion training per labeled fraction (final recursion, test)", "",
                  "| labeled | variant | MPJPE r0 | MPJPE default | MPJPE variant | L2 all r0 | "
                  "L2 all default | L2 all variant |", "|---|---|---|---|---|---|---|---|"]
        for r in s["training"]:
            lines.append(f"| {r['labeled_fraction']:.0%} | {r['label']} | " + " | ".join(
                cell(r[f"{m}_{k}"]) for m in ("mpjpe", "l2_all")
                for k in ("r0", "default", "variant")) + " |")
    lines += ["", "## Seed-to-seed spread", ""]
    sp = s["spread"]
    lines.append(f"Runs at {s['ablation_fraction']:.0%} labels with different seeds: "
                 f"{', '.join(sp['runs']) or '–'}.")
    for m in ("mpjpe", "l2_all"):
        lines.append(f"- {LABELS[m]}: std over seeds of recursion 0 {cell(sp[m]['r0_std'])}, of "
                     f"the final recursion {cell(sp[m]['final_std'])}, of the gain (final - r0) "
                     f"{cell(sp[m]['gain_std'])}; gains "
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
            cells = [cell(row["per_seed"].get(k)) for k in seeds]
            lines.append(f"| {LABELS[m]} | {label} | " + " | ".join(cells)
                         + f" | {cell(row['mean'])} | {cell(row['std'])} |")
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
                cell(v, digits=3 if m == "miou" else 2) for v, m in zip(vals, metrics,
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
                vals.append(cell(v, pct=pct, digits=3 if key == "miou" else 2))
            lines.append(f"| {name} | {r} | " + " | ".join(vals) + " |")
    return lines
