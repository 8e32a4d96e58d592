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

import numpy as np
import typer

from pipeline.data.prepared import load_unlabeled
from pipeline.pseudo import io as artifacts
from pipeline.pseudo.labelling import filter_pseudo_labels, with_oracle_labels
from pipeline.pseudo.quality import filter_metrics, write_metrics
from pipeline.runtime import distributed
from pipeline.runtime.distributed import Shard
from pph import options as opt
from pph.config import as_dict
from pph.data import build_hulls


@opt.user_errors
def command(
    recursion: opt.RecursionOpt = "r1",
    params: opt.ParamsOpt = opt.PARAMS,
    set_: opt.SetOpt = None,
    mc: opt.McOpt = ...,
    data: opt.DataOpt = ...,
    out: opt.OutDirOpt = ...,
    metrics_out: opt.MetricsOutOpt = ...,
    progress: opt.ProgressOpt = True,
    shard_index: opt.ShardIndexOpt = None,
    shard_count: opt.ShardCountOpt = None,
    merge: opt.MergeOpt = False,
) -> None:
    """Write the pseudo-label L_E per unlabeled sample (MC certainty, then visibility with depth
    reversal, then plane agreement) and its quality (filter.json); filter.oracle_labels puts
    the ground-truth segmentation in place of the search's labels or of both (a diagnostic
    ceiling)."""
    cfg = opt.config_from(params, set_)
    hulls = build_hulls(cfg.data)
    unlabeled = load_unlabeled(data, hulls)
    extra = {"recursion": recursion}

    def report(
        filtered: artifacts.FilteredRows, mc_rows: artifacts.MCRows, shard: Shard | None = None
    ) -> None:
        if shard is not None and not shard.single:  # a staged part: the merge reports
            count = len(filtered.sample_ids)
            typer.echo(f"{recursion}: pseudo-labels for {count} samples{shard.label}")
            return
        metrics = filter_metrics(filtered, mc_rows, unlabeled, hulls)
        write_metrics(metrics_out, metrics)
        certain = metrics["certain_fraction"]["mean"]
        accuracy = ""
        if "certain_accuracy" in metrics:  # ground truth known (synthetic data)
            keys = ("certain_accuracy", "object_certain_accuracy")
            pooled, on_object = (  # None: no certain pixel to score
                "-" if metrics[k]["mean"] is None else f"{metrics[k]['mean']:.1%}" for k in keys
            )
            accuracy = f", certain-pixel accuracy {pooled} (on the object {on_object})"
        typer.echo(
            f"{recursion}: pseudo-labels for {len(unlabeled)} samples, certain {certain:.1%}"
            f"{accuracy}; depth reversed for {np.mean(filtered.direction < 0):.1%}"
        )

    def filter_part(shard: distributed.Shard) -> None:
        mine = shard.select(unlabeled)
        mc_rows = artifacts.read_mc(mc, mine, hulls)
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
        if cfg.filter.oracle_labels != "none":
            filtered = with_oracle_labels(
                filtered, mine.segmentation, cfg.filter.oracle_labels, where=str(data)
            )
        artifacts.write_filtered(out, filtered, mine, extra, shard)
        report(filtered, mc_rows, shard)

    def merge_parts(shard: distributed.Shard) -> None:
        artifacts.merge_shards(out, "filtered", shard.count, shard.key)
        filtered = artifacts.read_filtered(out, unlabeled, maps=("pseudo_labels",))
        report(filtered, artifacts.read_mc(mc, unlabeled, hulls))

    key = distributed.run_key("filter", as_dict(cfg), [mc, data], **extra)
    shards = distributed.ShardOptions(shard_index, shard_count, merge)
    distributed.run_sharded(shards, key, filter_part, merge_parts)
