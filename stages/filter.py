"""``pph filter -r rK``: segmentation pseudo-labels with an "uncertain" class (MC certainty,
visibility with depth reversal, plane agreement), to ``data/<rK>/filtered/``, and their
quality to ``reports/<rK>/filter.json``.

Shards (:func:`pipeline.runtime.distributed.run_sharded`): sorted by ``sample_id``, sample
``i`` goes to shard ``i mod N`` (the filter is deterministic and per sample). Under ``torchrun``
every rank is a shard and rank 0 merges and writes the metrics; with separate processes run
``--shard-index I --shard-count N`` for each ``I``, then the same command with
``--merge --shard-count N``. The merged artifact and metrics equal a single process's.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from pipeline.data.prepared import load_prepared
from pipeline.pseudo.io import (
    FilteredRows,
    MCRows,
    merge_shards,
    read_filtered,
    read_mc,
    write_filtered,
)
from pipeline.pseudo.labelling import filter_pseudo_labels
from pipeline.pseudo.quality import filter_metrics, write_metrics
from pipeline.runtime import distributed
from pph import options as opt
from pph.config import as_dict
from pph.data import build_hulls


@opt.user_errors
def command(
    recursion: opt.RecursionOpt = "r1",
    params: opt.ParamsOpt = Path("params.yaml"),
    set_: opt.SetOpt = None,
    mc: Annotated[Path, typer.Option(help="MC artifact directory")] = ...,
    data: Annotated[Path, typer.Option(help="prepared train Parquet")] = ...,
    out: Annotated[Path, typer.Option(help="output artifact directory")] = ...,
    metrics_out: Annotated[Path, typer.Option(help="metrics JSON")] = ...,
    progress: Annotated[bool, typer.Option(help="progress bars")] = True,
    shard_index: opt.ShardIndexOpt = None,
    shard_count: opt.ShardCountOpt = None,
    merge: opt.MergeOpt = False,
) -> None:
    """Write the pseudo-label L_E per unlabeled sample and a small metrics file."""
    cfg = opt.config_from(params, set_)
    hulls = build_hulls(cfg.data)
    prepared = load_prepared(data, hulls)
    unlabeled = prepared.subset(~prepared.is_labeled)
    extra = {"recursion": recursion}

    def report(filtered: FilteredRows, mc_rows: MCRows) -> None:
        metrics = filter_metrics(filtered, mc_rows, unlabeled, hulls)
        write_metrics(metrics_out, metrics)
        certain = metrics["certain_fraction"]["mean"]
        accuracy = metrics.get("certain_accuracy", {}).get("mean")
        typer.echo(
            f"{recursion}: pseudo-labels for {len(unlabeled)} samples, certain {certain:.1%}, "
            f"certain-pixel accuracy {accuracy if accuracy is None else f'{accuracy:.1%}'}; "
            f"depth reversed for {np.mean(filtered.direction < 0):.1%}"
        )

    def filter_part(shard: distributed.Shard) -> None:
        mine = shard.select(unlabeled)
        mc_rows = read_mc(mc, mine, hulls)
        filtered = filter_pseudo_labels(
            hulls,
            mine.categories,
            mc_rows.keypoints_2d,
            mc_rows.keypoints_3d,
            mc_rows.labels,
            mc_rows.certain,
            mine.sample_ids,
            use_mc=cfg.filter.use_mc,
            use_visibility=cfg.filter.use_visibility,
            use_agreement=cfg.filter.use_agreement,
            occlusion_threshold=cfg.filter.occlusion_threshold,
            where=str(mc),
        )
        write_filtered(out, filtered, extra, shard)
        if shard.single:
            report(filtered, mc_rows)
        else:
            typer.echo(f"{recursion}: pseudo-labels for {len(mine)} samples{shard.label}")

    def merge_parts(shard: distributed.Shard) -> None:
        merge_shards(out, "filtered", shard.count, shard.key)
        report(read_filtered(out, unlabeled), read_mc(mc, unlabeled, hulls))

    key = distributed.run_key("filter", as_dict(cfg), [mc, data], **extra)
    options = distributed.ShardOptions(shard_index, shard_count, merge)
    distributed.run_sharded(options, key, filter_part, merge_parts)
