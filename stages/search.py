"""``pph search -r rK``: 2D pseudo-targets by the exploration-exploitation search over noisy
planar maps (paper eqs. 6-8), to ``data/<rK>/targets/``, and their quality to
``reports/<rK>/search.json``.

Shards (:func:`pipeline.runtime.distributed.run_sharded`): sorted by ``sample_id``, sample
``i`` goes to shard ``i mod N``; each sample's noise is drawn from ``(search.seed, sample_id)``
(:func:`pipeline.pseudo.labelling.search_targets`), so a sample's targets do not depend on its
shard. Under ``torchrun`` every rank is a shard and rank 0 merges and writes the metrics; with
separate processes run ``--shard-index I --shard-count N`` for each ``I``, then the same command
with ``--merge --shard-count N``. The merged artifact and metrics equal a single process's.

The search renders on ``train.num_threads`` threads (the stage's CPU budget, as torch's pool in
the torch stages). No byte depends on the thread count, so it is not among the stage's params
in ``dvc.yaml`` (``tests/test_search.py`` checks one thread against several).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.data.prepared import load_unlabeled
from pipeline.pseudo import io as artifacts
from pipeline.pseudo.labelling import search_targets
from pipeline.pseudo.quality import search_metrics, write_metrics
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
    labels: Annotated[Path, typer.Option(help="filtered artifact directory")] = ...,
    data: opt.DataOpt = ...,
    out: opt.OutDirOpt = ...,
    metrics_out: opt.MetricsOutOpt = ...,
    progress: opt.ProgressOpt = True,
    shard_index: opt.ShardIndexOpt = None,
    shard_count: opt.ShardCountOpt = None,
    merge: opt.MergeOpt = False,
) -> None:
    """Write per sample and keypoint the searched 2D target, the chosen plane and candidate,
    its IoU and whether it moved, and the targets' quality (search.json)."""
    cfg = opt.config_from(params, set_)
    hulls = build_hulls(cfg.data)
    unlabeled = load_unlabeled(data, hulls)
    extra = {"recursion": recursion, "enabled": cfg.search.enabled}

    def report(
        targets: artifacts.TargetRows, mc_rows: artifacts.MCRows, shard: Shard | None = None
    ) -> None:
        if shard is not None and not shard.single:  # a staged part: the merge reports
            typer.echo(f"{recursion}: targets for {len(targets.sample_ids)} samples{shard.label}")
            return
        metrics = search_metrics(targets, mc_rows, unlabeled, hulls)
        write_metrics(metrics_out, metrics)
        before, after = metrics["error_before_px"]["mean"], metrics["error_after_px"]["mean"]
        typer.echo(
            f"{recursion}: targets for {len(unlabeled)} samples, moved "
            f"{metrics['moved_fraction']['mean']:.1%}, 2D error {before:.2f} -> {after:.2f} px"
        )

    def search_part(shard: distributed.Shard) -> None:
        mine = shard.select(unlabeled)
        mc_rows = artifacts.read_mc(mc, mine, hulls)
        filtered = artifacts.read_filtered(labels, mine, maps=("search_labels",))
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
            threads=cfg.train.num_threads,
        )
        artifacts.write_targets(out, targets, mine, extra, shard)
        report(targets, mc_rows, shard)

    def merge_parts(shard: distributed.Shard) -> None:
        artifacts.merge_shards(out, "targets", shard.count, shard.key)
        report(
            artifacts.read_targets(out, unlabeled, hulls), artifacts.read_mc(mc, unlabeled, hulls)
        )

    key = distributed.run_key("search", as_dict(cfg), [mc, labels, data], **extra)
    shards = distributed.ShardOptions(shard_index, shard_count, merge)
    distributed.run_sharded(shards, key, search_part, merge_parts)
