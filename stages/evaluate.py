"""``pph evaluate -r rK``: metrics of a recursion's model on the test split and on the
unlabeled training samples, plus a per-sample predictions Parquet."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import pyarrow as pa
import typer

from pipeline.data.parquet import write_table
from pipeline.data.prepared import PreparedData, load_prepared
from pipeline.errors import DataError
from pipeline.eval.evaluation import METRICS, evaluate, per_sample_errors, trivial_baseline
from pipeline.hulls import HullSet
from pipeline.nets import build_model
from pipeline.ops.coords import points3d_to_pixels, to_pixels
from pipeline.runtime.atomic import write_text
from pipeline.train.checkpoint import load_checkpoint
from pipeline.train.engine import predict
from pipeline.train.trainset import class_masks
from pph.build import build_model_args, resolve_device, set_threads
from pph.data import build_hulls
from pph.options import ParamsOpt, RecursionOpt, SetOpt, config_from, user_errors

PREDICTIONS_SCHEMA = pa.schema(
    [
        ("sample_id", pa.string()),
        ("category", pa.string()),
        ("split", pa.string()),
        ("keypoints_2d", pa.list_(pa.float32())),
        ("keypoints_3d", pa.list_(pa.float32())),
        ("mpjpe", pa.float64()),
        ("stress", pa.float64()),
        ("l2_all", pa.float64()),
    ]
)


def _local_rows(values: np.ndarray, data: PreparedData, hulls: HullSet) -> list[np.ndarray]:
    return [
        values[i, hulls.keypoint_slice(c)].reshape(-1).astype(np.float32)
        for i, c in enumerate(data.categories)
    ]


def check_metrics(result: dict, n_expected: int, where: str) -> None:
    """Every metric present with mean and per-category entries, row counts as expected."""
    if result["n_samples"] != n_expected:
        raise DataError(f"{where}: evaluated {result['n_samples']} samples, expected {n_expected}")
    for m in METRICS:
        if m not in result or "mean" not in result[m] or "per_category" not in result[m]:
            raise DataError(f"{where}: metric {m} missing")


@user_errors
def command(
    recursion: RecursionOpt = "r0",
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    model: Annotated[Path | None, typer.Option(help="checkpoint; omit with --baseline")] = None,
    baseline: Annotated[
        bool, typer.Option(help="trivial baseline: per-category mean shapes")
    ] = False,
    train_data: Annotated[Path, typer.Option(help="prepared train Parquet")] = ...,
    test_data: Annotated[Path, typer.Option(help="prepared test Parquet")] = ...,
    metrics_out: Annotated[Path, typer.Option(help="metrics JSON")] = ...,
    predictions_out: Annotated[Path, typer.Option(help="per-sample predictions Parquet")] = ...,
    progress: Annotated[bool, typer.Option(help="progress bars")] = True,
) -> None:
    """Write ``metrics.json`` (test and unlabeled-train, every metric overall and per
    category) and ``predictions.parquet``."""
    cfg = config_from(params, set_)
    set_threads(cfg)
    hulls = build_hulls(cfg.data)
    train = load_prepared(train_data, hulls)
    test = load_prepared(test_data, hulls)
    unl = train.subset(~train.is_labeled)
    size = cfg.data.image_size
    splits = {"test": test, "unlabeled": unl}
    results, rows = {}, {f.name: [] for f in PREDICTIONS_SCHEMA}
    net = None
    if not baseline:
        if model is None:
            raise DataError("evaluate: --model is required unless --baseline")
        margs = build_model_args(cfg, hulls)
        ckpt = load_checkpoint(model, margs)
        net = build_model(margs)
        net.load_state_dict(ckpt["model"])
        net.to(resolve_device(cfg.train.device))
    for name, data in splits.items():
        if len(data) == 0:
            results[name] = None
            continue
        if net is None:
            kp2, kp3 = trivial_baseline(train, data, hulls)
            seg = None
        else:
            pred = predict(
                net,
                data.images,
                class_masks(data, hulls),
                cfg.evaluate.batch_size,
                resolve_device(cfg.train.device),
                progress,
                desc=f"evaluate {name}",
            )
            kp2 = to_pixels(pred.keypoints_2d, size)
            # C3DPO's protocol: the 3D estimate is the 2D estimate with the lifted depth.
            kp3 = points3d_to_pixels(
                np.concatenate([pred.keypoints_2d, pred.keypoints_3d[..., 2:]], axis=-1), size
            )
            seg = pred.segmentation
        results[name] = evaluate(kp2, kp3, seg, data, hulls)
        check_metrics(results[name], len(data), f"evaluate {name}")
        errs = per_sample_errors(kp2, kp3, data)
        rows["sample_id"] += data.sample_ids
        rows["category"] += data.categories
        rows["split"] += [name] * len(data)
        rows["keypoints_2d"] += _local_rows(kp2, data, hulls)
        rows["keypoints_3d"] += _local_rows(kp3, data, hulls)
        for m in ("mpjpe", "stress", "l2_all"):
            rows[m] += errs[m].tolist()
    table = pa.Table.from_arrays(
        [pa.array(rows[f.name], type=f.type) for f in PREDICTIONS_SCHEMA], schema=PREDICTIONS_SCHEMA
    )
    expected = len(test) + len(unl)
    if table.num_rows != expected:
        raise DataError(f"{predictions_out}: {table.num_rows} rows, expected {expected}")
    write_table(
        predictions_out, table, "predictions", 1, {"recursion": recursion, "baseline": baseline}
    )
    write_text(metrics_out, json.dumps(results, indent=2, sort_keys=True) + "\n")
    t = results["test"]
    typer.echo(
        f"{recursion} test: MPJPE {t['mpjpe']['mean']:.2f}  Stress {t['stress']['mean']:.2f}  "
        f"L2 all {t['l2_all']['mean']:.2f}  vis {t['l2_vis']['mean']:.2f}  "
        f"mIoU {t['miou']['mean'] if t['miou']['mean'] is not None else float('nan'):.3f}"
    )
