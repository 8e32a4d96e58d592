"""``pph search -r rK``: 2D pseudo-targets by the exploration-exploitation search over noisy
planar maps (paper eqs. 6-8), to ``data/<rK>/targets/``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from pipeline.atomic import atomic_dir, write_text
from pipeline.data.prepared import load_prepared
from pipeline.data.pseudo_io import align, decode_maps, read_artifact, write_part
from pipeline.pseudo_metrics import target_quality
from pipeline.pseudolabel import search_targets
from stages.common import ParamsOpt, RecursionOpt, SetOpt, config_from, user_errors
from stages.prepare import hulls_for
from stages.pseudo_common import read_mc


@user_errors
def command(
    recursion: RecursionOpt = "r1",
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    mc: Annotated[Path, typer.Option(help="MC artifact directory")] = Path("data/r1/mc"),
    labels: Annotated[Path, typer.Option(help="filtered artifact directory")] = Path(
        "data/r1/filtered"
    ),
    data: Annotated[Path, typer.Option(help="prepared train Parquet")] = Path(
        "data/prepared/train.parquet"
    ),
    out: Annotated[Path, typer.Option(help="output artifact directory")] = Path("data/r1/targets"),
    metrics_out: Annotated[Path, typer.Option(help="metrics JSON")] = Path(
        "reports/r1/search.json"
    ),
    progress: Annotated[bool, typer.Option(help="progress bars")] = True,
) -> None:
    """Write per sample and keypoint the target, chosen plane and candidate, IoU, moved."""
    cfg = config_from(params, set_)
    s = cfg.search
    hulls = hulls_for(cfg.data)
    prepared = load_prepared(data, hulls)
    unl = prepared.subset(~prepared.is_labeled)
    rows = read_mc(mc, unl, hulls)
    ft, _ = read_artifact(labels, "filtered")
    fi = align(ft, unl, labels)
    pseudo = decode_maps(
        [ft.column("pseudo_label_png")[int(i)].as_py() for i in fi], unl, "pseudo_label_png", labels
    )
    direction = np.asarray([ft.column("direction")[int(i)].as_py() for i in fi], np.int8)
    res = search_targets(
        hulls,
        unl.categories,
        rows.keypoints_2d,
        rows.keypoints_3d,
        direction,
        pseudo,
        unl.sample_ids,
        s.n_candidates,
        s.sigma,
        s.seed,
        enabled=s.enabled,
        where=str(mc),
    )
    cols = {
        "sample_id": unl.sample_ids,
        "category": unl.categories,
        "targets_2d": [t.reshape(-1).astype(np.float32) for t in res.targets],
        "chosen_plane": [c.astype(np.int16).tolist() for c in res.chosen_plane],
        "chosen_candidate": [c.astype(np.int16).tolist() for c in res.chosen_candidate],
        "iou": [c.astype(np.float32) for c in res.iou],
        "moved": [m.tolist() for m in res.moved],
    }
    with atomic_dir(out) as tmp:
        write_part(tmp, "targets", cols, {"recursion": recursion, "enabled": s.enabled})
    gt = [unl.keypoints_2d[i, hulls.keypoint_slice(c)] for i, c in enumerate(unl.categories)]
    quality = target_quality(rows.keypoints_2d, res.targets, res.moved, gt, unl.categories)
    write_text(metrics_out, json.dumps(quality, indent=2, sort_keys=True) + "\n")
    q = quality
    typer.echo(
        f"{recursion}: targets for {len(unl)} samples, moved {q['moved_fraction']['mean']:.1%}, "
        f"2D error {q['error_before_px']['mean']:.2f} -> {q['error_after_px']['mean']:.2f} px"
    )
