"""``pph search -r rK``: 2D pseudo-targets by the exploration-exploitation search over noisy
planar maps (paper eqs. 6-8), to ``data/<rK>/targets/``.

Shards (:mod:`pipeline.runtime.distributed`): sorted by ``sample_id``, sample ``i`` goes to shard
``i mod N``; each sample's noise is drawn from ``(search.seed, sample_id)``
(:func:`pipeline.pseudo.labelling.search_targets`), so a sample's targets do not depend on its
shard. Under ``torchrun`` every rank is a shard and rank 0 merges and writes the metrics; with
separate processes run ``--shard-index I --shard-count N`` for each ``I``, then the same command
with ``--merge --shard-count N``. The merged artifact and metrics equal a single process's.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from pipeline.data.prepared import PreparedData, load_prepared
from pipeline.hulls import HullSet
from pipeline.pseudo.io import (
    align,
    decode_maps,
    merge_shards,
    read_artifact,
    read_mc,
    write_part,
    write_shard,
)
from pipeline.pseudo.labelling import search_targets
from pipeline.pseudo.quality import target_quality
from pipeline.runtime import distributed
from pipeline.runtime.atomic import atomic_dir, write_text
from pph.config import as_dict
from pph.data import build_hulls
from pph.options import ParamsOpt, RecursionOpt, SetOpt, config_from, user_errors

ShardIndexOpt = Annotated[
    int | None, typer.Option(help="run shard I of --shard-count N (separate processes)")
]
ShardCountOpt = Annotated[int | None, typer.Option(help="number of shards N")]
MergeOpt = Annotated[bool, typer.Option(help="merge the N staged shards into --out")]


def write_metrics(path: Path, recursion: str, predictions: list[np.ndarray],
                  targets: list[np.ndarray], moved: list[np.ndarray], unl: PreparedData,
                  hulls: HullSet) -> None:
    """``reports/<rK>/search.json`` from every unlabeled sample's (``unl``'s order) prediction
    and target ``(k_z, 2)`` pixels and moved flags ``(k_z,)``."""
    gt = [unl.keypoints_2d[i, hulls.keypoint_slice(c)] for i, c in enumerate(unl.categories)]
    q = target_quality(predictions, targets, moved, gt, unl.categories)
    write_text(path, json.dumps(q, indent=2, sort_keys=True) + "\n")
    typer.echo(
        f"{recursion}: targets for {len(unl)} samples, moved {q['moved_fraction']['mean']:.1%}, "
        f"2D error {q['error_before_px']['mean']:.2f} -> {q['error_after_px']['mean']:.2f} px"
    )


@user_errors
def command(
    recursion: RecursionOpt = "r1",
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    mc: Annotated[Path, typer.Option(help="MC artifact directory")] = ...,
    labels: Annotated[Path, typer.Option(help="filtered artifact directory")] = ...,
    data: Annotated[Path, typer.Option(help="prepared train Parquet")] = ...,
    out: Annotated[Path, typer.Option(help="output artifact directory")] = ...,
    metrics_out: Annotated[Path, typer.Option(help="metrics JSON")] = ...,
    progress: Annotated[bool, typer.Option(help="progress bars")] = True,
    shard_index: ShardIndexOpt = None,
    shard_count: ShardCountOpt = None,
    merge: MergeOpt = False,
) -> None:
    """Write per sample and keypoint the target, chosen plane and candidate, IoU, moved."""
    with distributed.sharded_stage(shard_index, shard_count, merge) as (shard, env):
        _search(shard, env, recursion, params, set_, mc, labels, data, out, metrics_out)


def _search(shard: distributed.Shard, env: distributed.DistEnv, recursion: str, params: Path,
            set_: list[str] | None, mc: Path, labels: Path, data: Path, out: Path,
            metrics_out: Path) -> None:
    cfg = config_from(params, set_)
    s = cfg.search
    hulls = build_hulls(cfg.data)
    prepared = load_prepared(data, hulls)
    unl = prepared.subset(~prepared.is_labeled)
    extra = {"recursion": recursion, "enabled": s.enabled}
    key = distributed.run_key("search", as_dict(cfg), [mc, labels, data], **extra)
    if not shard.merge_only:
        mine = unl if shard.single else unl.subset(
            distributed.shard_positions(unl.sample_ids, shard.index, shard.count))
        rows = read_mc(mc, mine, hulls)
        ft, _ = read_artifact(labels, "filtered")
        fi = align(ft, mine, labels)
        pseudo = decode_maps([ft.column("search_label_png")[int(i)].as_py() for i in fi], mine,
                             "search_label_png", labels)
        direction = np.asarray([ft.column("direction")[int(i)].as_py() for i in fi], np.int8)
        res = search_targets(
            hulls,
            mine.categories,
            rows.keypoints_2d,
            rows.keypoints_3d,
            direction,
            pseudo,
            mine.sample_ids,
            s.n_candidates,
            s.sigma,
            s.seed,
            enabled=s.enabled,
            where=str(mc),
            n_rounds=s.n_rounds,
        )
        cols = {
            "sample_id": mine.sample_ids,
            "category": mine.categories,
            "targets_2d": [t.reshape(-1).astype(np.float32) for t in res.targets],
            "chosen_plane": [c.astype(np.int16).tolist() for c in res.chosen_plane],
            "chosen_candidate": [c.astype(np.int16).tolist() for c in res.chosen_candidate],
            "iou": [c.astype(np.float32) for c in res.iou],
            "moved": [m.tolist() for m in res.moved],
        }
        if shard.single:
            with atomic_dir(out) as tmp:
                write_part(tmp, "targets", cols, extra)
            write_metrics(metrics_out, recursion, rows.keypoints_2d, res.targets, res.moved, unl,
                          hulls)
            return
        write_shard(out, "targets", cols, extra, shard.index, shard.count, key)
        typer.echo(f"{recursion}: targets for {len(mine)} samples "
                   f"(shard {shard.index} of {shard.count})")
        if not shard.torchrun:
            return
        distributed.barrier()  # every shard is staged
    if env.is_main:
        merge_shards(out, "targets", shard.count, key)
        table, _ = read_artifact(out, "targets")
        idx = align(table, unl, out)
        targets = [np.asarray(table.column("targets_2d")[int(i)].as_py(), np.float32)
                   .reshape(-1, 2) for i in idx]
        moved = [np.asarray(table.column("moved")[int(i)].as_py(), bool) for i in idx]
        write_metrics(metrics_out, recursion, read_mc(mc, unl, hulls).keypoints_2d, targets,
                      moved, unl, hulls)
    distributed.barrier()  # no rank exits before the artifact is merged
