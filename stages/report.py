"""``pph report``: ``reports/summary.md`` (the paper's table per recursion, per category),
``summary.json``, ``recursions.csv`` (for ``dvc plots``) and ``reports/galleries/`` (metrics
against recursion, and per recursion a gallery of pseudo-labels and targets), built by
:func:`pipeline.report.summary.build_report`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.data.prepared import load_unlabeled
from pipeline.report.summary import build_report, read_metrics, read_pseudo_metrics
from pipeline.runtime.atomic import atomic_dir, write_text
from pph import options as opt
from pph.data import build_hulls


@opt.user_errors
def command(
    params: opt.ParamsOpt = opt.PARAMS,
    set_: opt.SetOpt = None,
    reports: Annotated[Path, typer.Option("--out", help="reports directory")] = ...,
    data_dir: Annotated[Path, typer.Option(help="data directory")] = ...,
    progress: opt.ProgressOpt = True,
) -> None:
    """Summarise every recursion's metrics and pseudo-labels."""
    cfg = opt.config_from(params, set_)
    hulls = build_hulls(cfg.data)
    names = cfg.recursion_names()
    results = read_metrics(reports, names)
    pseudo = read_pseudo_metrics(reports, names[1:])
    report = build_report(
        results,
        pseudo,
        load_unlabeled(data_dir / "prepared" / "train.parquet", hulls),
        hulls,
        data_dir,
        cfg.data.source,
        cfg.data.labeled_fraction,
        cfg.report.gallery_samples,
    )
    write_text(reports / "recursions.csv", report.recursions_csv)
    write_text(reports / "summary.json", report.summary_json)
    with atomic_dir(reports / "galleries") as tmp:
        for file_name, png in report.galleries.items():
            (tmp / file_name).write_bytes(png)
    write_text(reports / "summary.md", report.summary_md)
    typer.echo(report.test_table)
