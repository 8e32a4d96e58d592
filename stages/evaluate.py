"""``pph evaluate -r rK``: metrics of a recursion's model on the test split and on the unlabeled
training samples, plus a per-sample predictions Parquet (:mod:`pipeline.eval.run`; the trivial
baseline is ``pph baseline``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.data.prepared import load_prepared
from pipeline.eval.evaluation import summary_line
from pipeline.eval.run import evaluate_model
from pipeline.eval.splits import write_evaluation
from pipeline.nets.checkpoint import load_checkpoint, net_from_checkpoint
from pph import options as opt
from pph.build import build_model_args, resolve_device, set_threads
from pph.data import build_hulls


@opt.user_errors
def command(
    recursion: opt.RecursionOpt = "r0",
    params: opt.ParamsOpt = opt.PARAMS,
    set_: opt.SetOpt = None,
    model: Annotated[Path, typer.Option(help="checkpoint written by pph train")] = ...,
    train_data: opt.DataOpt = ...,
    test_data: opt.TestDataOpt = ...,
    metrics_out: opt.MetricsOutOpt = ...,
    detail_out: opt.DetailOutOpt = ...,
    predictions_out: opt.PredictionsOutOpt = ...,
    progress: opt.ProgressOpt = True,
) -> None:
    """Write ``metrics.json`` (the DVC metric: each split's five means), its detail (test and
    unlabeled-train, every metric overall and per category) and ``predictions.parquet``."""
    cfg = opt.config_from(params, set_)
    set_threads(cfg)
    hulls = build_hulls(cfg.data)
    train = load_prepared(train_data, hulls)
    test = load_prepared(test_data, hulls)
    device = resolve_device(cfg.train.device)
    checkpoint = load_checkpoint(model, build_model_args(cfg, hulls))
    net = net_from_checkpoint(checkpoint, model, device)
    evaluation = evaluate_model(net, train, test, hulls, cfg.evaluate.batch_size, device,
                                progress)
    write_evaluation(evaluation, metrics_out, detail_out, predictions_out, recursion)
    typer.echo(summary_line(recursion, evaluation.metrics["test"]))
