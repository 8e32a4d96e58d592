"""The run report's tables and plot: the summary table in the paper's form, per-category
tables, pseudo-label quality, and metrics against recursion (CSV rows and a PNG). Inputs are
the per-recursion metrics dictionaries written by the ``evaluate``/``filter``/``search``
stages; nothing here trains or predicts."""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.eval.evaluation import METRICS, UNITS
from pipeline.report.charts import finish, unit_label

LABELS = {
    "mpjpe": "MPJPE",
    "stress": "Stress",
    "l2_all": "2D L2 (all)",
    "l2_vis": "2D L2 (vis)",
    "miou": "mIoU",
}


def _fmt(v: Any, metric: str = "") -> str:
    if v is None:
        return "–"
    return f"{v:.3f}" if metric == "miou" else f"{v:.2f}"


def summary_table(results: dict[str, dict], split: str = "test") -> str:
    """Markdown table: one row per recursion (and the baseline), the five metrics (means)."""
    lines = [
        "| model | " + " | ".join(LABELS[m] for m in METRICS) + " |",
        "|---|" + "---|" * len(METRICS),
    ]
    for name, res in results.items():
        r = res.get(split) if res else None
        if not r:
            continue
        lines.append(f"| {name} | " + " | ".join(_fmt(r[m]["mean"], m) for m in METRICS) + " |")
    return "\n".join(lines)


def per_category_table(results: dict[str, dict], metric: str, split: str = "test") -> str:
    cats = sorted(
        {
            c
            for res in results.values()
            if res and res.get(split)
            for c in res[split][metric]["per_category"]
        }
    )
    lines = ["| model | " + " | ".join(cats) + " | mean |", "|---|" + "---|" * (len(cats) + 1)]
    for name, res in results.items():
        r = res.get(split) if res else None
        if not r:
            continue
        pc = r[metric]["per_category"]
        lines.append(
            f"| {name} | "
            + " | ".join(_fmt(pc.get(c), metric) for c in cats)
            + f" | {_fmt(r[metric]['mean'], metric)} |"
        )
    return "\n".join(lines)


def pseudo_table(pseudo: dict[str, dict]) -> str:
    """Pseudo-label quality per recursion (filter and search metrics, category means); 2D
    errors in source-image pixels like the metric tables. The certain-pixel accuracy also per
    true region (object: the planes; background), whose mix the pooled figure follows."""
    cols = [
        ("filter", "certain_fraction", "certain px"),
        ("filter", "certain_accuracy", "certain-px acc."),
        ("filter", "object_certain_fraction", "object px certain"),
        ("filter", "object_certain_accuracy", "object acc."),
        ("filter", "background_certain_accuracy", "background acc."),
        ("search", "moved_fraction", "moved kp"),
        ("search", "error_before_px", "2D err before (px)"),
        ("search", "error_after_px", "2D err after (px)"),
    ]
    lines = ["| recursion | " + " | ".join(c[2] for c in cols) + " |", "|---|" + "---|" * len(cols)]
    for name, d in pseudo.items():
        vals = []
        for stage, key, _ in cols:
            v = (d.get(stage) or {}).get(key, {}).get("mean")
            vals.append(
                "–"
                if v is None
                else (f"{v:.1%}" if "fraction" in key or "acc" in key else f"{v:.2f}")
            )
        lines.append(f"| {name} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def recursion_rows(results: dict[str, dict]) -> list[dict]:
    """One row per recursion (baseline left out): test and unlabeled-train means."""
    rows = []
    for i, (name, res) in enumerate((k, v) for k, v in results.items() if k != "baseline"):
        row: dict[str, Any] = {"recursion": i, "name": name}
        for split, prefix in (("test", ""), ("unlabeled", "unlabeled_")):
            r = res.get(split) if res else None
            for m in METRICS:
                row[prefix + m] = None if not r else r[m]["mean"]
        rows.append(row)
    return rows


def rows_to_csv(rows: list[dict]) -> str:
    if not rows:
        return ""
    keys = list(rows[0])
    out = [",".join(keys)]
    for r in rows:
        out.append(
            ",".join(
                "" if r[k] is None else (f"{r[k]:.6g}" if isinstance(r[k], float) else str(r[k]))
                for k in keys
            )
        )
    return "\n".join(out) + "\n"


def plot_recursions(rows: list[dict]) -> bytes:
    """PNG: each metric against recursion, test (solid) and unlabeled train (dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METRICS), figsize=(3.2 * len(METRICS), 3.2), dpi=100)
    x = [r["recursion"] for r in rows]
    for ax, m in zip(axes, METRICS, strict=True):
        for prefix, style, label in (("", "-o", "test"), ("unlabeled_", "--s", "unlabeled train")):
            y = [np.nan if r[prefix + m] is None else r[prefix + m] for r in rows]
            ax.plot(x, y, style, label=label)
        ax.set_title(LABELS[m])
        ax.set_xlabel("recursion")
        ax.set_ylabel(unit_label(UNITS[m]))
        ax.set_xticks(x)
        ax.grid(alpha=0.3)
    return finish(fig, axes, dpi=100)
