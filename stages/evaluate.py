"""``pph evaluate -r rK``: metrics of a recursion's model (or of the trivial baseline) on the
test split and on the unlabeled training samples, plus a per-sample predictions Parquet
(:mod:`pipeline.eval.run`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from pipeline.data.prepared import load_prepared
from pipeline.errors import DataError
from pipeline.eval.evaluation import headline, summary_line
from pipeline.eval.predictions import write_predictions
from pipeline.eval.run import evaluate_baseline, evaluate_model
from pipeline.nets import build_model
from pipeline.runtime.atomic import write_text
from pipeline.train.checkpoint import load_checkpoint
from pph import options as opt
from pph.build import build_model_args, resolve_device, set_threads
from pph.data import build_hulls


@opt.stage_command(recursion="r0")
def command(
    common: opt.Common,
    model: Annotated[Path | None, typer.Option(help="checkpoint; omit with --baseline")] = None,
    baseline: Annotated[
        bool, typer.Option(help="trivial baseline: per-category mean shapes")
    ] = False,
    train_data: opt.DataOpt = ...,
    test_data: Annotated[Path, typer.Option(help="prepared test Parquet")] = ...,
    metrics_out: opt.MetricsOutOpt = ...,
    detail_out: Annotated[
        Path, typer.Option(help="metrics.json's detail: every metric per category, counts, units")
    ] = ...,
    predictions_out: Annotated[Path, typer.Option(help="per-sample predictions Parquet")] = ...,
) -> None:
    """Write ``metrics.json`` (the DVC metric: each split's five means), its detail (test and
    unlabeled-train, every metric overall and per category) and ``predictions.parquet``."""
    cfg, recursion = common.config(), common.recursion
    set_threads(cfg)
    hulls = build_hulls(cfg.data)
    train = load_prepared(train_data, hulls)
    test = load_prepared(test_data, hulls)
    if baseline:
        evaluation = evaluate_baseline(train, test, hulls)
    else:
        if model is None:
            raise DataError("evaluate: --model is required unless --baseline")
        model_args = build_model_args(cfg, hulls)
        checkpoint = load_checkpoint(model, model_args)
        net = build_model(model_args)
        net.load_state_dict(checkpoint["model"])
        evaluation = evaluate_model(
            net,
            train,
            test,
            hulls,
            cfg.evaluate.batch_size,
            resolve_device(cfg.train.device),
            common.progress,
        )
    write_predictions(predictions_out, evaluation.predictions, recursion, baseline)
    trees = {detail_out: evaluation.metrics, metrics_out: headline(evaluation.metrics)}
    for path, tree in trees.items():
        write_text(path, json.dumps(tree, indent=2, sort_keys=True) + "\n")
    typer.echo(summary_line(recursion, evaluation.metrics["test"]))
