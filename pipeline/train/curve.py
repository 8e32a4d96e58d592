"""Learning curves of a labeled-only model, for choosing a training budget without the test split.

:func:`learning_curve` trains recursion 0's model (fresh weights, labeled samples only) on the
labeled training samples minus a validation split carved from them
(:func:`pipeline.data.split.choose_validation`), and evaluates the model of each budget of a list
on that validation split and on the test split. At a constant learning rate that is one run:
batches and draws are keyed by ``(seed, epoch)`` (:func:`pipeline.train.engine.train`), so the
model after epoch ``e`` is exactly the model of an ``e``-epoch run. A schedule that depends on
the run's length (``cosine``) takes one run per budget. The test figures are reported beside
the validation ones; a budget is chosen from the validation split only (:func:`best_budget`,
:func:`converged_budget`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from pipeline.data.prepared import PreparedData
from pipeline.data.split import choose_validation, relabel
from pipeline.errors import UserError
from pipeline.eval.evaluation import evaluate
from pipeline.eval.run import predict_px
from pipeline.hulls import HullSet
from pipeline.nets import ModelArgs, build_model
from pipeline.train.engine import TrainArgs, epoch_batches, make_optimizer, train
from pipeline.train.trainset import recursion_trainset

METRICS = ("l2_all", "mpjpe", "miou")
Point = dict[str, Any]


def curve_split(
    data: PreparedData, fraction: float, val_fraction: float, seed: int
) -> tuple[PreparedData, PreparedData]:
    """The training split relabeled at ``fraction`` (:func:`relabel`), with its validation
    samples no longer labeled, and those validation samples."""
    labeled = relabel(data.categories, fraction, seed)
    held = choose_validation(data.categories, labeled, val_fraction, seed)
    relabeled = data.replace(is_labeled=labeled & ~held)
    return relabeled, data.subset(held)


def _summary(metrics: dict) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for name in METRICS:
        mean = (metrics.get(name) or {}).get("mean")  # miou: None without segmentation
        out[name] = None if mean is None else float(mean)
    return out


def split_metrics(
    net: torch.nn.Module, data: PreparedData, hulls: HullSet, batch_size: int, device: str
) -> dict[str, float | None]:
    """Mean 2D L2 (all), MPJPE and mIoU (None without segmentation) of ``net`` on ``data``."""
    points_2d, points_3d, labels = predict_px(net, data, hulls, batch_size, device, False)
    return _summary(evaluate(points_2d, points_3d, labels, data, hulls))


def shared_run(train_args: TrainArgs) -> bool:
    """Whether one run gives every budget: at a constant learning rate without decay epochs
    the model after epoch ``e`` is the ``e``-epoch run; otherwise (``cosine``, decay epochs)
    the schedule depends on the run's length, so each budget is a run of its own."""
    return train_args.lr_schedule == "constant" and not train_args.lr_decay_epochs


def labeled_epoch_steps(train_data: PreparedData, train_args: TrainArgs) -> int:
    """Steps of one epoch of recursion 0's run on ``train_data``: ``train_args.steps_per_epoch``,
    or one pass over the labeled samples when it is 0 (the unlabeled ones are not in its
    training set)."""
    labeled = np.ones(int(train_data.is_labeled.sum()), dtype=bool)
    return len(epoch_batches(labeled, train_args.batch_size, train_args.unlabeled_fraction,
                             train_args.seed, 0, train_args.steps_per_epoch))


def learning_curve(
    train_data: PreparedData,
    test_data: PreparedData,
    validation: PreparedData,
    hulls: HullSet,
    model_args: ModelArgs,
    train_args: TrainArgs,
    budgets: Sequence[int],
    *,
    eval_batch_size: int,
    progress: bool = True,
    on_point: Callable[[list[Point]], None] | None = None,
) -> list[Point]:
    """Train on ``train_data``'s labeled samples and evaluate the model of each budget (in
    steps, whole epochs of ``train_args``) on ``validation`` and ``test_data``.

    One run of ``max(budgets)`` steps evaluated after each budget when :func:`shared_run`
    holds, else one run per budget (each from the same initial weights). ``on_point(points)``
    runs after each evaluation (e.g. to write the curve so far). Returns ``[{"steps",
    "epoch", "loss_total", "lr", "wall_s", "val": {...}, "test": {...}}, ...]`` by budget.
    """
    trainset = recursion_trainset(train_data, hulls, None, "learning curve")
    per_epoch = labeled_epoch_steps(train_data, train_args)
    bad = [b for b in budgets if b <= 0 or b % per_epoch]
    if not budgets or bad:
        raise UserError(
            f"learning curve: budgets {list(budgets)}: expected positive multiples of the "
            f"{per_epoch} steps of an epoch"
        )
    epochs = sorted({b // per_epoch for b in budgets})
    runs = [epochs] if shared_run(train_args) else [[e] for e in epochs]
    points: list[Point] = []
    start = time.monotonic()
    for marks in runs:
        args = dataclasses.replace(train_args, epochs=max(marks))
        torch.manual_seed(args.seed)  # the initial weights of train_recursion's fresh start
        model = build_model(model_args).to(args.device)
        optimizer = make_optimizer(model, args)

        def on_epoch_end(epoch: int, log: dict[str, float], model=model, marks=marks) -> None:
            if epoch + 1 not in marks:
                return
            point = {
                "steps": (epoch + 1) * per_epoch,
                "epoch": epoch + 1,
                "loss_total": float(log["loss_total"]),
                "lr": float(log["lr"]),
                "val": split_metrics(model, validation, hulls, eval_batch_size, train_args.device),
                "test": split_metrics(model, test_data, hulls, eval_batch_size, train_args.device),
            }
            point["wall_s"] = round(time.monotonic() - start, 1)
            points.append(point)
            model.train()
            if on_point is not None:
                on_point(points)

        train(model, trainset, args, optimizer, on_epoch_end=on_epoch_end, progress=progress)
    return points


def _values(points: Sequence[Point], split: str, metric: str) -> dict[int, float]:
    return {
        int(p["steps"]): float(p[split][metric])
        for p in points
        if p[split].get(metric) is not None
    }


def best_budget(points: Sequence[Point], split: str = "val", metric: str = "l2_all") -> int:
    """The budget (steps) of the lowest ``metric`` on ``split``; the smaller on a tie."""
    values = _values(points, split, metric)
    if not values:
        raise ValueError(f"best_budget: no {split} {metric} in the curve")
    return min(values, key=lambda steps: (values[steps], steps))


def doubling_changes(
    points: Sequence[Point], split: str = "val", metric: str = "l2_all"
) -> dict[int, float]:
    """``{B: (m(2B) - m(B)) / m(B)}`` for every budget ``B`` whose double is on the curve."""
    values = _values(points, split, metric)
    return {
        b: (values[2 * b] - v) / v for b, v in sorted(values.items()) if 2 * b in values and v
    }


def converged_budget(
    points: Sequence[Point], tolerance: float, split: str = "val", metric: str = "l2_all"
) -> int | None:
    """The smallest budget whose doubling changes ``metric`` by less than ``tolerance``
    (relative), or None when no doubling on the curve is that small."""
    for budget, change in doubling_changes(points, split, metric).items():
        if abs(change) < tolerance:
            return budget
    return None

