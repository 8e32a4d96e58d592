"""``pph search -r rK``: 2D pseudo-targets by the exploration-exploitation search over noisy
planar maps (paper eqs. 6-8), to ``data/<rK>/targets/``, and their quality to
``reports/<rK>/search.json``.

Shards (:func:`pipeline.runtime.distributed.run_sharded`): sorted by ``sample_id``, sample
``i`` goes to shard ``i mod N``; each sample's noise is drawn from ``(search.seed, sample_id)``
(:func:`pipeline.pseudo.labelling.search_targets`), so a sample's targets do not depend on its
shard. Under ``torchrun`` every rank is a shard and rank 0 merges and writes the metrics; with
separate processes run ``--shard-index I --shard-count N`` for each ``I``, then the same command
with ``--merge --shard-count N``. The merged artifact and metrics equal a single process's.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.data.prepared import load_prepared
from pipeline.pseudo.io import (
    MCRows,
    TargetRows,
    merge_shards,
    read_filtered,
    read_mc,
    read_targets,
    write_targets,
)
from pipeline.pseudo.labelling import search_targets
from pipeline.pseudo.quality import search_metrics, write_metrics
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
    labels: Annotated[Path, typer.Option(help="filtered artifact directory")] = ...,
    data: Annotated[Path, typer.Option(help="prepared train Parquet")] = ...,
    out: Annotated[Path, typer.Option(help="output artifact directory")] = ...,
    metrics_out: Annotated[Path, typer.Option(help="metrics JSON")] = ...,
    progress: Annotated[bool, typer.Option(help="progress bars")] = True,
    shard_index: opt.ShardIndexOpt = None,
    shard_count: opt.ShardCountOpt = None,
    merge: opt.MergeOpt = False,
) -> None:
    """Write per sample and keypoint the target, chosen plane and candidate, IoU, moved."""
    cfg = opt.config_from(params, set_)
    hulls = build_hulls(cfg.data)
    prepared = load_prepared(data, hulls)
    unlabeled = prepared.subset(~prepared.is_labeled)
    extra = {"recursion": recursion, "enabled": cfg.search.enabled}

    def report(targets: TargetRows, mc_rows: MCRows) -> None:
        metrics = search_metrics(targets, mc_rows, unlabeled, hulls)
        write_metrics(metrics_out, metrics)
        before, after = metrics["error_before_px"]["mean"], metrics["error_after_px"]["mean"]
        typer.echo(
            f"{recursion}: targets for {len(unlabeled)} samples, moved "
            f"{metrics['moved_fraction']['mean']:.1%}, 2D error {before:.2f} -> {after:.2f} px"
        )

    def search_part(shard: distributed.Shard) -> None:
        mine = shard.select(unlabeled)
        mc_rows = read_mc(mc, mine, hulls)
        filtered = read_filtered(labels, mine)
        targets = search_targets(
            hulls,
            mine.categories,
            mc_rows.keypoints_2d,
            mc_rows.keypoints_3d,
            filtered.direction,
            filtered.search_labels,
            mine.sample_ids,
            cfg.search.n_candidates,
            cfg.search.sigma,
            cfg.search.seed,
            enabled=cfg.search.enabled,
            where=str(mc),
            n_rounds=cfg.search.n_rounds,
        )
        write_targets(out, targets, extra, shard)
        if shard.single:
            report(targets, mc_rows)
        else:
            typer.echo(f"{recursion}: targets for {len(mine)} samples{shard.label}")

    def merge_parts(shard: distributed.Shard) -> None:
        merge_shards(out, "targets", shard.count, shard.key)
        report(read_targets(out, unlabeled, hulls), read_mc(mc, unlabeled, hulls))

    key = distributed.run_key("search", as_dict(cfg), [mc, labels, data], **extra)
    options = distributed.ShardOptions(shard_index, shard_count, merge)
    distributed.run_sharded(options, key, search_part, merge_parts)
