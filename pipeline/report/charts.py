"""Shared finish of the report's matplotlib charts: axis units and a legend off the data.

Every chart of a metric labels its y axis with the metric's unit (:data:`UNIT_LABELS`, from
:data:`pipeline.eval.evaluation.UNITS`) and puts one legend for all its panels below them,
where it covers no line.
"""

from __future__ import annotations

import io
from typing import Any

UNIT_LABELS = {
    "source-image pixels": "source-image px",
    "fraction (0-1)": "fraction (0-1)",
}


def unit_label(unit: str) -> str:
    """The y-axis label of a metric whose report unit is ``unit``."""
    return UNIT_LABELS.get(unit, unit)


def finish(fig: Any, axes: Any, dpi: int = 110, columns: int | None = None) -> bytes:
    """One legend of the labelled lines of ``axes`` (each label once, in order) below the
    panels, tight layout, PNG bytes without a software tag; the figure is closed."""
    import matplotlib.pyplot as plt

    handles, labels = [], []
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
    if handles:
        ncol = columns or min(len(handles), 8)
        rows = -(-len(handles) // ncol)
        height = fig.get_size_inches()[1]
        bottom = min(0.45, (0.22 * rows + 0.12) / height)  # legend rows of about 0.22 in
        fig.legend(handles, labels, loc="lower center", ncol=ncol, frameon=False, fontsize=9)
        fig.tight_layout(rect=(0, bottom, 1, 1))
    else:
        fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()
