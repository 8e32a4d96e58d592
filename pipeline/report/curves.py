"""The benchmark report's learning curves: a table per curve and one figure, from the records
``pph benchmark curve`` writes (:func:`pph.tools.benchmark.curve_record`: ``labeled_fraction``,
``settings``, ``points`` of :func:`pipeline.train.curve.learning_curve`, ``choice``)."""

from __future__ import annotations

from typing import Any

COLUMNS = (("val", "l2_all", "val 2D L2"), ("val", "mpjpe", "val MPJPE"),
           ("test", "l2_all", "test 2D L2"), ("test", "mpjpe", "test MPJPE"),
           ("test", "miou", "test mIoU"))


def _cell(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _change(record: dict[str, Any], split: str, steps: int) -> str:
    change = record.get("choice", {}).get(f"doubling_change_{split}_l2", {}).get(str(steps))
    return "-" if change is None else f"{100 * change:+.1f} %"


def curve_table(record: dict[str, Any]) -> list[str]:
    """Markdown lines: one row per budget, with the change of 2D L2 when it is doubled."""
    head = ["steps", *(label for _, _, label in COLUMNS), "val L2 on doubling",
            "test L2 on doubling"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in record["points"]:
        cells = [str(p["steps"])]
        cells += [_cell(p[split].get(m), 3 if m == "miou" else 2) for split, m, _ in COLUMNS]
        cells += [_change(record, "val", p["steps"]), _change(record, "test", p["steps"])]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def schedule(record: dict[str, Any]) -> str:
    """The curve's learning-rate schedule (records without one were made at a constant
    rate, before the key existed)."""
    return record["settings"].get("lr_schedule", "constant")


def curves_markdown(records: list[dict[str, Any]]) -> str:
    """The report section: how the curves were made, a table per curve and its choices."""
    if not records:
        return "No learning curve recorded (`pph benchmark curve NAME --fraction F`)."
    out = [
        "Labeled-only models (recursion 0), trained on the labeled training samples minus a "
        "validation split carved from them and evaluated after each budget on that split and "
        "on the test split (`pph benchmark curve`: one run per budget, or at a constant "
        "learning rate one run evaluated after each, which gives the same models). Budgets "
        "are chosen on the validation split only; the test columns are for reading. Figure: "
        "`benchmark/curves.png`."]
    for record in sorted(records, key=lambda r: (schedule(r), r["labeled_fraction"])):
        s = record["settings"]
        choice = record.get("choice", {})
        out += ["", f"**{record['name']}**: {record['labeled_fraction']:.0%} labels, "
                f"{s['n_train_labeled']} samples trained on, {s['n_val']} validated, batch "
                f"{s['batch_size']}, lr {s['lr']} ({schedule(record)})"
                + ("" if record.get("complete") else " (incomplete: the run was stopped)"), ""]
        out += curve_table(record)
        if choice:
            converged = choice.get("converged_val_l2_steps")
            out += ["", f"Lowest validation 2D L2 at {choice['best_val_l2_steps']} steps; "
                    f"doubling first changes it by less than {choice['tolerance']:.0%} at "
                    + (f"{converged} steps." if converged else "no budget on this curve.")]
    return "\n".join(out)


def plot_learning_curves(records: list[dict[str, Any]]) -> bytes:
    """PNG: validation (dashed) and test (solid) 2D L2 and MPJPE against steps, one colour per
    curve; the legend names each curve once and the two line styles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from pipeline.eval.evaluation import UNITS
    from pipeline.report.charts import finish, unit_label

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.9))
    for i, record in enumerate(sorted(records,
                                      key=lambda r: (schedule(r), r["labeled_fraction"]))):
        colour = f"C{i}"
        steps = [p["steps"] for p in record["points"]]
        for ax, metric in zip(axes, ("l2_all", "mpjpe"), strict=True):
            for split, style in (("test", "-"), ("val", "--")):
                values = [p[split].get(metric) for p in record["points"]]
                label = f"{record['labeled_fraction']:.0%} {schedule(record)}"
                ax.plot(steps, [float("nan") if v is None else v for v in values], style,
                        marker="o", color=colour, label=label if split == "test" else None)
    for style, split in (("-", "test"), ("--", "validation")):
        axes[0].add_line(Line2D([], [], color="k", ls=style, label=split))
    budgets = sorted({p["steps"] for record in records for p in record["points"]})
    for ax, metric, title in zip(axes, ("l2_all", "mpjpe"), ("2D L2 (all)", "MPJPE"),
                                 strict=True):
        ax.set_xscale("log", base=2)
        ax.set_xticks(budgets, [str(b) for b in budgets])
        ax.minorticks_off()
        ax.set_xlabel("training steps")
        ax.set_ylabel(unit_label(UNITS[metric]))
        ax.set_title(title)
        ax.grid(alpha=0.3)
    return finish(fig, axes, columns=4)
