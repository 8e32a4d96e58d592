"""``pph infer -r rK``: MC-dropout inference of the previous model on the unlabeled samples,
written to ``data/<rK>/mc/`` (schema ``mc``, see :mod:`pipeline.data.pseudo_io`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import torch
import typer

from pipeline.atomic import atomic_dir
from pipeline.checkpoint import load_checkpoint
from pipeline.coords import points3d_to_pixels, to_pixels
from pipeline.data.png import encode_png
from pipeline.data.prepared import load_prepared
from pipeline.data.pseudo_io import write_part
from pipeline.engine import mc_predict
from pipeline.errors import DataError
from pipeline.nets import build_model
from pipeline.trainset import class_masks
from stages.build import build_model_args, resolve_device, set_threads
from stages.common import ParamsOpt, RecursionOpt, SetOpt, config_from, user_errors
from stages.prepare import hulls_for


@user_errors
def command(
    recursion: RecursionOpt = "r1",
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    model: Annotated[Path, typer.Option(help="previous recursion's checkpoint")] = Path(
        "models/r0/model.pt"
    ),
    data: Annotated[Path, typer.Option(help="prepared train Parquet")] = Path(
        "data/prepared/train.parquet"
    ),
    out: Annotated[Path, typer.Option(help="output artifact directory")] = Path("data/r1/mc"),
    progress: Annotated[bool, typer.Option(help="progress bars")] = True,
) -> None:
    """Run T_B, T_R, T_X once and T_S N_D times per unlabeled image; Welch certainty."""
    cfg = config_from(params, set_)
    set_threads(cfg)
    hulls = hulls_for(cfg.data)
    prepared = load_prepared(data, hulls)
    unl = prepared.subset(~prepared.is_labeled)
    if len(unl) == 0:
        raise DataError(
            f"{data}: field is_labeled: no unlabeled sample to pseudo-label "
            "(data.labeled_fraction is 1?)"
        )
    margs = build_model_args(cfg, hulls)
    if not margs.with_segmentation:
        raise DataError(
            f"{model}: the model has no segmentation branch (100 % labels); recursions need one"
        )
    ckpt = load_checkpoint(model, margs)
    net = build_model(margs)
    net.load_state_dict(ckpt["model"])
    device = resolve_device(cfg.train.device)
    net.to(device)
    torch.manual_seed(cfg.infer.seed)
    mc = mc_predict(
        net,
        unl.images,
        class_masks(unl, hulls),
        cfg.infer.n_dropout,
        cfg.infer.alpha,
        cfg.infer.batch_size,
        device,
        progress,
    )
    size = cfg.data.image_size
    kp2 = to_pixels(mc.keypoints_2d, size)
    kp3 = points3d_to_pixels(mc.keypoints_3d, size)
    cols = {
        "sample_id": unl.sample_ids,
        "category": unl.categories,
        "keypoints_2d": [],
        "keypoints_3d": [],
        "labels_png": [],
        "certain_png": [],
        "p_value_f16": [],
        "mean_prob_png": [],
    }
    for i, cat in enumerate(unl.categories):
        sl = hulls.keypoint_slice(cat)
        cols["keypoints_2d"].append(kp2[i, sl].reshape(-1).astype(np.float32))
        cols["keypoints_3d"].append(kp3[i, sl].reshape(-1).astype(np.float32))
        cols["labels_png"].append(encode_png(mc.labels[i]))
        cols["certain_png"].append(encode_png(mc.certain[i].astype(np.uint8)))
        cols["p_value_f16"].append(mc.p_value[i].astype("<f2").tobytes())
        cols["mean_prob_png"].append(encode_png(np.round(mc.mean_prob[i] * 255).astype(np.uint8)))
    with atomic_dir(out) as tmp:
        write_part(
            tmp,
            "mc",
            cols,
            {
                "recursion": recursion,
                "n_dropout": cfg.infer.n_dropout,
                "alpha": cfg.infer.alpha,
                "image_size": size,
            },
        )
    typer.echo(
        f"{recursion}: MC inference on {len(unl)} unlabeled samples "
        f"({cfg.infer.n_dropout} passes), certain pixels {mc.certain.mean():.1%}"
    )
