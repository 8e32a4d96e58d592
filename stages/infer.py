"""``pph infer -r rK``: MC-dropout inference of the previous model on the unlabeled samples,
written to ``data/<rK>/mc/`` (schema ``mc``, see :mod:`pipeline.pseudo.io`).

Shards (:func:`pipeline.runtime.distributed.run_sharded`): fixed MC batches of
``infer.batch_size`` sorted samples, batch ``g`` to shard ``g mod N`` and seeded from
``(infer.seed, g)`` (:func:`pipeline.pseudo.inference.mc_inference`), so the merged artifact is
byte-identical to one process's. Under ``torchrun`` every rank is a shard and rank 0 merges;
with separate processes run ``--shard-index I --shard-count N`` for each ``I``, then the same
command with ``--merge --shard-count N``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.data.prepared import load_unlabeled
from pipeline.errors import DataError
from pipeline.nets.checkpoint import load_checkpoint, net_from_checkpoint
from pipeline.pseudo.inference import mc_inference, recursion_alpha
from pipeline.pseudo.io import merge_shards, write_mc
from pipeline.runtime import distributed
from pph import options as opt
from pph.build import build_model_args, resolve_device, set_threads
from pph.config import Config, ConfigError, as_dict
from pph.data import build_hulls


def infer_alpha(cfg: Config, recursion: str, params: str = "params.yaml") -> float:
    """``recursion``'s Welch level (:func:`pipeline.pseudo.inference.recursion_alpha`): its
    place in the chain of ``cfg.recursions`` (r1 is the first); ``params`` names the file
    read, for the message."""
    names = cfg.recursion_names()
    if recursion not in names[1:]:
        raise ConfigError(
            f"{params}: recursions: no recursion {recursion!r} to pseudo-label "
            f"for (known: {', '.join(names[1:]) or 'none'})"
        )
    # infer.alpha and infer.alpha_decay are refused out of range when the params are read
    return recursion_alpha(cfg.infer.alpha, cfg.infer.alpha_decay, names.index(recursion))


@opt.user_errors
def command(
    recursion: opt.RecursionOpt = "r1",
    params: opt.ParamsOpt = opt.PARAMS,
    set_: opt.SetOpt = None,
    model: Annotated[Path, typer.Option(help="previous recursion's checkpoint")] = ...,
    data: opt.DataOpt = ...,
    out: opt.OutDirOpt = ...,
    progress: opt.ProgressOpt = True,
    shard_index: opt.ShardIndexOpt = None,
    shard_count: opt.ShardCountOpt = None,
    merge: opt.MergeOpt = False,
) -> None:
    """Run T_B, T_R, T_X once and T_S N_D times per unlabeled image; Welch certainty."""
    cfg = opt.config_from(params, set_)
    progress = progress
    set_threads(cfg)
    alpha = infer_alpha(cfg, recursion, str(params))
    extra = {
        "recursion": recursion,
        "n_dropout": cfg.infer.n_dropout,
        "alpha": alpha,
        "image_size": cfg.data.image_size,
    }

    def infer_part(shard: distributed.Shard) -> None:
        hulls = build_hulls(cfg.data)
        unlabeled = load_unlabeled(data, hulls)
        if len(unlabeled) == 0:
            raise DataError(
                f"{data}: field is_labeled: no unlabeled sample to pseudo-label (data."
                "labeled_fraction is 1?); with every sample labeled only recursion 0 applies: "
                "dvc exp run evaluate_r0 ... (docs/pascal3d.md)"
            )
        model_args = build_model_args(cfg, hulls)
        if not model_args.with_segmentation:
            raise DataError(
                f"{model}: the model has no segmentation branch (100 % labels); recursions need one"
            )
        device = distributed.device_for(resolve_device(cfg.train.device), distributed.from_env())
        net = net_from_checkpoint(load_checkpoint(model, model_args), model, device)
        rows = mc_inference(
            net,
            unlabeled,
            hulls,
            cfg.infer.n_dropout,
            alpha,
            cfg.infer.batch_size,
            cfg.infer.seed,
            device,
            progress,
            shard.index,
            shard.count,
        )
        write_mc(out, rows, unlabeled, extra, shard)
        certain = f"{rows.certain.mean():.1%}" if len(rows.sample_ids) else "-"
        typer.echo(
            f"{recursion}: MC inference on {len(rows.sample_ids)} unlabeled samples{shard.label} "
            f"({cfg.infer.n_dropout} passes), certain pixels {certain}"
        )

    def merge_parts(shard: distributed.Shard) -> None:
        merge_shards(out, "mc", shard.count, shard.key)
        typer.echo(f"{recursion}: merged {shard.count} MC shards into {out}")

    key = distributed.run_key("infer", as_dict(cfg), [model, data], **extra)
    shards = distributed.ShardOptions(shard_index, shard_count, merge)
    distributed.run_sharded(shards, key, infer_part, merge_parts)
