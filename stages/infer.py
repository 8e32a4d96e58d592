"""``pph infer -r rK``: MC-dropout inference of the previous model on the unlabeled samples,
written to ``data/<rK>/mc/`` (schema ``mc``, see :mod:`pipeline.pseudo.io`).

Shards (:mod:`pipeline.runtime.distributed`): the unlabeled samples sorted by ``sample_id`` form
fixed MC batches of ``infer.batch_size``; batch ``g`` goes to shard ``g mod N`` and its dropout
masks are seeded from ``(infer.seed, g)``, so the merged artifact is byte-identical to one
process's. Under ``torchrun`` every rank is a shard and rank 0 merges; with separate processes run
``--shard-index I --shard-count N`` for each ``I``, then the same command with ``--merge
--shard-count N``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from pipeline.data.png import encode_png
from pipeline.data.prepared import load_prepared
from pipeline.errors import DataError
from pipeline.nets import build_model
from pipeline.ops.coords import points3d_to_pixels, to_pixels
from pipeline.pseudo.io import merge_shards, write_part, write_shard
from pipeline.runtime import distributed
from pipeline.runtime.atomic import atomic_dir
from pipeline.train.checkpoint import load_checkpoint
from pipeline.train.engine import mc_predict
from pipeline.train.trainset import class_masks
from pph.build import build_model_args, resolve_device, set_threads
from pph.config import as_dict
from pph.data import build_hulls
from pph.options import ParamsOpt, RecursionOpt, SetOpt, config_from, user_errors

ShardIndexOpt = Annotated[
    int | None, typer.Option(help="run shard I of --shard-count N (separate processes)")
]
ShardCountOpt = Annotated[int | None, typer.Option(help="number of shards N")]
MergeOpt = Annotated[bool, typer.Option(help="merge the N staged shards into --out")]


@user_errors
def command(
    recursion: RecursionOpt = "r1",
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    model: Annotated[Path, typer.Option(help="previous recursion's checkpoint")] = ...,
    data: Annotated[Path, typer.Option(help="prepared train Parquet")] = ...,
    out: Annotated[Path, typer.Option(help="output artifact directory")] = ...,
    progress: Annotated[bool, typer.Option(help="progress bars")] = True,
    shard_index: ShardIndexOpt = None,
    shard_count: ShardCountOpt = None,
    merge: MergeOpt = False,
) -> None:
    """Run T_B, T_R, T_X once and T_S N_D times per unlabeled image; Welch certainty."""
    with distributed.sharded_stage(shard_index, shard_count, merge) as (shard, env):
        _infer(shard, env, recursion, params, set_, model, data, out, progress)


def _infer(shard: distributed.Shard, env: distributed.DistEnv, recursion: str, params: Path,
           set_: list[str] | None, model: Path, data: Path, out: Path, progress: bool) -> None:
    cfg = config_from(params, set_)
    set_threads(cfg)
    extra = {
        "recursion": recursion,
        "n_dropout": cfg.infer.n_dropout,
        "alpha": cfg.infer.alpha,
        "image_size": cfg.data.image_size,
    }
    key = distributed.run_key("infer", as_dict(cfg), [model, data], **extra)
    if shard.merge_only:
        merge_shards(out, "mc", shard.count, key)
        typer.echo(f"{recursion}: merged {shard.count} MC shards into {out}")
        return
    hulls = build_hulls(cfg.data)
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
    device = distributed.device_for(resolve_device(cfg.train.device), env)
    net.to(device)
    batch = cfg.infer.batch_size
    unl = unl.subset(distributed.shard_positions(unl.sample_ids, shard.index, shard.count, batch))
    n_batches = -(-len(unl) // batch)
    mc = mc_predict(
        net,
        unl.images,
        class_masks(unl, hulls),
        cfg.infer.n_dropout,
        cfg.infer.alpha,
        batch,
        device,
        progress,
        seed=cfg.infer.seed,
        batch_index=list(range(shard.index, shard.index + shard.count * n_batches, shard.count)),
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
    if shard.single:
        with atomic_dir(out) as tmp:
            write_part(tmp, "mc", cols, extra)
    else:
        write_shard(out, "mc", cols, extra, shard.index, shard.count, key)
    certain = f"{mc.certain.mean():.1%}" if len(unl) else "-"
    part = f" (shard {shard.index} of {shard.count})" if not shard.single else ""
    typer.echo(
        f"{recursion}: MC inference on {len(unl)} unlabeled samples{part} "
        f"({cfg.infer.n_dropout} passes), certain pixels {certain}"
    )
    if shard.torchrun:
        distributed.barrier()
        if env.is_main:
            merge_shards(out, "mc", shard.count, key)
            typer.echo(f"{recursion}: merged {shard.count} MC shards into {out}")
        distributed.barrier()
