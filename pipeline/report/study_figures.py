"""The benchmark report's figures: the test metrics and the unlabeled samples' metrics against
recursion, one line per labeled fraction, from :func:`pipeline.report.study.summarise`'s
summary."""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.eval.evaluation import UNITS
from pipeline.eval.metrics import SOURCE_PX
from pipeline.report.charts import finish, unit_label
from pipeline.report.study import RunSpec
from pipeline.report.tables import LABELS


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
