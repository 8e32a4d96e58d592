"""``pph baseline``: the trivial baseline (per-category mean shapes of the labeled samples, mean
2D keypoints; no segmentation) scored like a model (:mod:`pipeline.eval.baseline`), with the
same three files as ``pph evaluate``. No network code: its DVC stage depends on none."""

from __future__ import annotations

import typer

from pipeline.data.prepared import load_prepared
from pipeline.eval.baseline import evaluate_baseline
from pipeline.eval.evaluation import summary_line
from pipeline.eval.splits import write_evaluation
from pph import options as opt
from pph.data import build_hulls


@opt.user_errors
def command(
    recursion: opt.RecursionOpt = "baseline",
    params: opt.ParamsOpt = opt.PARAMS,
    set_: opt.SetOpt = None,
    train_data: opt.DataOpt = ...,
    test_data: opt.TestDataOpt = ...,
    metrics_out: opt.MetricsOutOpt = ...,
    detail_out: opt.DetailOutOpt = ...,
    predictions_out: opt.PredictionsOutOpt = ...,
    progress: opt.ProgressOpt = True,
) -> None:
    """Write the trivial baseline's ``metrics.json``, its detail and ``predictions.parquet``."""
    cfg, name = opt.config_from(params, set_), recursion
    hulls = build_hulls(cfg.data)
    train = load_prepared(train_data, hulls)
    test = load_prepared(test_data, hulls)
    evaluation = evaluate_baseline(train, test, hulls)
    write_evaluation(evaluation, metrics_out, detail_out, predictions_out, name, baseline=True)
    typer.echo(summary_line(name, evaluation.metrics["test"]))
