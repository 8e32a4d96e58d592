"""``pph filter -r rK``: segmentation pseudo-labels with an "uncertain" class (MC certainty,
visibility with depth reversal, plane agreement), to ``data/<rK>/filtered/``.

Shards (:mod:`pipeline.runtime.distributed`): sorted by ``sample_id``, sample ``i`` goes to shard
``i mod N`` (the filter is deterministic and per sample). Under ``torchrun`` every rank is a
shard and rank 0 merges and writes the metrics; with separate processes run
``--shard-index I --shard-count N`` for each ``I``, then the same command with
``--merge --shard-count N``. The merged artifact and metrics equal a single process's.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from pipeline.data.png import encode_png
from pipeline.data.prepared import PreparedData, load_prepared
from pipeline.hulls import HullSet
from pipeline.pseudo.io import (
    MCRows,
    align,
    decode_maps,
    merge_shards,
    read_artifact,
    read_mc,
    write_part,
    write_shard,
)
from pipeline.pseudo.labelling import filter_pseudo_labels
from pipeline.pseudo.quality import direction_accuracy, label_quality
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


def write_metrics(path: Path, recursion: str, pseudo_labels: np.ndarray, direction: np.ndarray,
                  rows: MCRows, unl: PreparedData, hulls: HullSet) -> None:
    """``reports/<rK>/filter.json`` from the pseudo-labels ``(N, H, W)`` and directions
    ``(N,)`` of every unlabeled sample (in ``unl``'s order) and its MC rows (certainty
    ``(N, H, W)``, predicted 3D keypoints)."""
    quality = label_quality(pseudo_labels, unl.segmentation, unl.categories)
    quality["mc_certain_fraction"] = round(float(rows.certain.mean()), 6)
    quality["reversed_fraction"] = round(float((direction < 0).mean()), 6)
    gt3 = [unl.keypoints_3d[i, hulls.keypoint_slice(c)] for i, c in enumerate(unl.categories)]
    quality["direction_accuracy"] = direction_accuracy(direction, rows.keypoints_3d, gt3,
                                                       unl.categories)
    write_text(path, json.dumps(quality, indent=2, sort_keys=True) + "\n")
    cf, ca = quality["certain_fraction"]["mean"], quality.get("certain_accuracy", {}).get("mean")
    typer.echo(
        f"{recursion}: pseudo-labels for {len(unl)} samples, certain {cf:.1%}, "
        f"certain-pixel accuracy {ca if ca is None else f'{ca:.1%}'}; "
        f"depth reversed for {np.mean(direction < 0):.1%}"
    )


@user_errors
def command(
    recursion: RecursionOpt = "r1",
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    mc: Annotated[Path, typer.Option(help="MC artifact directory")] = ...,
    data: Annotated[Path, typer.Option(help="prepared train Parquet")] = ...,
    out: Annotated[Path, typer.Option(help="output artifact directory")] = ...,
    metrics_out: Annotated[Path, typer.Option(help="metrics JSON")] = ...,
    progress: Annotated[bool, typer.Option(help="progress bars")] = True,
    shard_index: ShardIndexOpt = None,
    shard_count: ShardCountOpt = None,
    merge: MergeOpt = False,
) -> None:
    """Write the pseudo-label L_E per unlabeled sample and a small metrics file."""
    with distributed.sharded_stage(shard_index, shard_count, merge) as (shard, env):
        _filter(shard, env, recursion, params, set_, mc, data, out, metrics_out)


def _filter(shard: distributed.Shard, env: distributed.DistEnv, recursion: str, params: Path,
            set_: list[str] | None, mc: Path, data: Path, out: Path, metrics_out: Path) -> None:
    cfg = config_from(params, set_)
    f = cfg.filter
    hulls = build_hulls(cfg.data)
    prepared = load_prepared(data, hulls)
    unl = prepared.subset(~prepared.is_labeled)
    extra = {"recursion": recursion}
    key = distributed.run_key("filter", as_dict(cfg), [mc, data], **extra)
    if not shard.merge_only:
        mine = unl if shard.single else unl.subset(
            distributed.shard_positions(unl.sample_ids, shard.index, shard.count))
        rows = read_mc(mc, mine, hulls)
        res = filter_pseudo_labels(
            hulls,
            mine.categories,
            rows.keypoints_2d,
            rows.keypoints_3d,
            rows.labels,
            rows.certain,
            mine.sample_ids,
            use_mc=f.use_mc,
            use_visibility=f.use_visibility,
            use_agreement=f.use_agreement,
            occlusion_threshold=f.occlusion_threshold,
            where=str(mc),
        )
        cols = {
            "sample_id": mine.sample_ids,
            "category": mine.categories,
            "pseudo_label_png": [encode_png(m) for m in res.pseudo_labels],
            "search_label_png": [encode_png(m) for m in res.search_labels],
            "direction": res.direction.tolist(),
            "plane_visible": [v.tolist() for v in res.plane_visible],
            "agreement": [a.tolist() for a in res.agreement],
        }
        if shard.single:
            with atomic_dir(out) as tmp:
                write_part(tmp, "filtered", cols, extra)
            write_metrics(metrics_out, recursion, res.pseudo_labels, res.direction, rows, unl,
                          hulls)
            return
        write_shard(out, "filtered", cols, extra, shard.index, shard.count, key)
        typer.echo(f"{recursion}: pseudo-labels for {len(mine)} samples "
                   f"(shard {shard.index} of {shard.count})")
        if not shard.torchrun:
            return
        distributed.barrier()  # every shard is staged
    if env.is_main:
        merge_shards(out, "filtered", shard.count, key)
        table, _ = read_artifact(out, "filtered")
        idx = align(table, unl, out)
        pseudo = decode_maps([table.column("pseudo_label_png")[int(i)].as_py() for i in idx],
                             unl, "pseudo_label_png", out)
        direction = np.asarray([table.column("direction")[int(i)].as_py() for i in idx], np.int8)
        write_metrics(metrics_out, recursion, pseudo, direction, read_mc(mc, unl, hulls), unl,
                      hulls)
    distributed.barrier()  # no rank exits before the artifact is merged
