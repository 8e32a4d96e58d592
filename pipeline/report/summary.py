"""What ``pph report`` writes, from the per-recursion reports and pseudo-label artifacts.

:func:`read_metrics` and :func:`read_pseudo_metrics` read ``reports/<name>/per_category.json``
(evaluate's full tree beside the headline ``metrics.json``), ``filter.json`` and
``search.json``; :func:`build_report` returns the contents of
``summary.md`` (the paper's table per recursion and per category), ``summary.json`` (means),
``recursions.csv`` (for ``dvc plots``) and of ``galleries/`` (``recursions.png``, metrics
against recursion, and ``<rK>.png`` per recursion with pseudo-labels). Nothing is written.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

from pipeline.data.prepared import PreparedData
from pipeline.errors import DataError
from pipeline.eval.evaluation import METRICS, headline
from pipeline.hulls import HullSet
from pipeline.report.figures import encode_png
from pipeline.report.gallery import (
    gallery_indices,
    read_step_artifacts,
    recursion_gallery,
    samples_strip,
)
from pipeline.report.tables import (
    per_category_table,
    plot_recursions,
    pseudo_table,
    recursion_rows,
    rows_to_csv,
    summary_table,
)

SPLITS = ("test", "unlabeled")


class ReportFiles(NamedTuple):
    """File contents, by their path under the reports directory, and the test table."""

    recursions_csv: str
    summary_json: str
    summary_md: str
    galleries: dict[str, bytes]  # file name under galleries/ -> PNG
    test_table: str  # the markdown table of test means (also in summary.md)


def read_json(path: Path) -> dict | None:
    """``path``'s JSON; None when the file does not exist, :class:`DataError` when invalid."""
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        raise DataError(f"{path}: not valid JSON") from None


DETAIL = "per_category.json"  # evaluate's full tree beside the headline metrics.json


def read_metrics(reports: Path, names: Sequence[str]) -> dict[str, dict | None]:
    """``baseline`` (None when not evaluated) then each of ``names``' evaluation tree (its
    ``per_category.json``: every metric's mean and per-category figures); :class:`DataError`
    when a recursion's is missing."""
    results = {"baseline": read_json(reports / "baseline" / DETAIL)}
    for name in names:
        result = read_json(reports / name / DETAIL)
        if result is None:
            raise DataError(f"{reports / name / DETAIL}: missing (run evaluate for {name})")
        results[name] = result
    return results


def read_pseudo_metrics(reports: Path, names: Sequence[str]) -> dict[str, dict]:
    """Per recursion of ``names`` its ``filter`` and ``search`` metrics (None when missing)."""
    return {
        name: {
            "filter": read_json(reports / name / "filter.json"),
            "search": read_json(reports / name / "search.json"),
        }
        for name in names
    }


def summary_means(results: dict[str, dict | None]) -> dict[str, dict]:
    """``{model: {split: {metric: mean}}}`` of the evaluated models and splits."""
    return {
        name: headline({split: result.get(split) for split in SPLITS})
        for name, result in results.items()
        if result
    }


def summary_markdown(heading: str, results: dict[str, dict | None], pseudo: dict[str, dict]) -> str:
    """``summary.md``: the metric tables, pseudo-label quality and, per recursion of
    ``pseudo``, its gallery."""
    lines = [
        heading,
        "",
        "Test split, mean over categories (per category first). MPJPE, Stress and 2D L2 in "
        "source-image pixels; mIoU over each category's planes and background.",
        "",
        summary_table(results),
        "",
        "## Unlabeled training samples",
        "",
        summary_table(results, "unlabeled"),
        "",
        "## Pseudo-labels per recursion",
        "",
        "On the unlabeled training samples, against their ground truth. Certain-pixel accuracy "
        "pooled over all certain pixels, then on the true object (its planes) and on the true "
        "background; \"object px certain\" is the share of the object's pixels with a certain "
        "label. 2D errors of the search's targets before and after it, in source-image pixels.",
        "",
        pseudo_table(pseudo),
        "",
        "![metrics against recursion](galleries/recursions.png)",
        "",
    ]
    for metric in METRICS:
        lines += [f"## {metric} per category (test)", "", per_category_table(results, metric), ""]
    if pseudo:
        lines += [
            "## Pseudo-labels step by step",
            "",
            "The same unlabeled samples in every recursion, one row each. Columns: the image; "
            "the MC labels where the Welch test is certain; the labels after visibility; after "
            "plane agreement (what trains the segmentation); the planar map of the predicted "
            "keypoints; the search (predicted keypoints red, targets blue, an arrow where one "
            "moved); the ground truth. Uncertain pixels are green.",
            "",
            "![the same samples across recursions](galleries/samples.png)",
            "",
        ]
    for name in pseudo:
        lines += [f"### {name}", "", f"![{name} gallery](galleries/{name}.png)", ""]
    return "\n".join(lines)


def build_report(
    results: dict[str, dict | None],
    pseudo: dict[str, dict],
    unlabeled: PreparedData,
    hulls: HullSet,
    data_dir: Path,
    source: str,
    labeled_fraction: float,
    gallery_samples: int,
) -> ReportFiles:
    """The report of ``results`` (:func:`read_metrics`) and ``pseudo``
    (:func:`read_pseudo_metrics`); each recursion of ``pseudo`` gets a gallery of
    ``gallery_samples`` of ``unlabeled`` from its artifacts in ``data_dir/<name>``. ``source``
    and ``labeled_fraction`` (the run's data settings) go into the heading."""
    rows = recursion_rows(results)
    galleries = {"recursions.png": plot_recursions(rows)}
    if pseudo:  # each recursion's artifacts read once, for its gallery and for the strip
        shown = unlabeled.subset(gallery_indices(len(unlabeled), gallery_samples))
        steps = {name: read_step_artifacts(data_dir / name, shown, hulls) for name in pseudo}
        for name, artifacts in steps.items():
            galleries[f"{name}.png"] = encode_png(recursion_gallery(hulls, shown, artifacts))
        galleries["samples.png"] = encode_png(samples_strip(hulls, shown, steps))
    heading = f"# PPH results ({source}, {labeled_fraction:.0%} labels, hull set {hulls.name})"
    return ReportFiles(
        recursions_csv=rows_to_csv(rows),
        summary_json=json.dumps(summary_means(results), indent=2, sort_keys=True) + "\n",
        summary_md=summary_markdown(heading, results, pseudo),
        galleries=galleries,
        test_table=summary_table(results),
    )
