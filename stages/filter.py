"""``pph filter -r rK``: segmentation pseudo-labels with an "uncertain" class (MC certainty,
visibility with depth reversal, plane agreement), to ``data/<rK>/filtered/``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from pipeline.atomic import atomic_dir, write_text
from pipeline.data.png import encode_png
from pipeline.data.prepared import load_prepared
from pipeline.data.pseudo_io import write_part
from pipeline.pseudo_metrics import label_quality
from pipeline.pseudolabel import filter_pseudo_labels
from stages.common import ParamsOpt, RecursionOpt, SetOpt, config_from, user_errors
from stages.prepare import hulls_for
from stages.pseudo_common import read_mc


@user_errors
def command(
    recursion: RecursionOpt = "r1",
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    mc: Annotated[Path, typer.Option(help="MC artifact directory")] = Path("data/r1/mc"),
    data: Annotated[Path, typer.Option(help="prepared train Parquet")] = Path(
        "data/prepared/train.parquet"
    ),
    out: Annotated[Path, typer.Option(help="output artifact directory")] = Path("data/r1/filtered"),
    metrics_out: Annotated[Path, typer.Option(help="metrics JSON")] = Path(
        "reports/r1/filter.json"
    ),
    progress: Annotated[bool, typer.Option(help="progress bars")] = True,
) -> None:
    """Write the pseudo-label L_E per unlabeled sample and a small metrics file."""
    cfg = config_from(params, set_)
    f = cfg.filter
    hulls = hulls_for(cfg.data)
    prepared = load_prepared(data, hulls)
    unl = prepared.subset(~prepared.is_labeled)
    rows = read_mc(mc, unl, hulls)
    res = filter_pseudo_labels(
        hulls,
        unl.categories,
        rows.keypoints_2d,
        rows.keypoints_3d,
        rows.labels,
        rows.certain,
        unl.sample_ids,
        use_mc=f.use_mc,
        use_visibility=f.use_visibility,
        use_agreement=f.use_agreement,
        occlusion_threshold=f.occlusion_threshold,
        where=str(mc),
    )
    cols = {
        "sample_id": unl.sample_ids,
        "category": unl.categories,
        "pseudo_label_png": [encode_png(m) for m in res.pseudo_labels],
        "direction": res.direction.tolist(),
        "plane_visible": [v.tolist() for v in res.plane_visible],
        "agreement": [a.tolist() for a in res.agreement],
    }
    with atomic_dir(out) as tmp:
        write_part(tmp, "filtered", cols, {"recursion": recursion})
    quality = label_quality(res.pseudo_labels, unl.segmentation, unl.categories)
    quality["mc_certain_fraction"] = round(float(rows.certain.mean()), 6)
    quality["reversed_fraction"] = round(float((res.direction < 0).mean()), 6)
    write_text(metrics_out, json.dumps(quality, indent=2, sort_keys=True) + "\n")
    cf, ca = quality["certain_fraction"]["mean"], quality.get("certain_accuracy", {}).get("mean")
    typer.echo(
        f"{recursion}: pseudo-labels for {len(unl)} samples, certain {cf:.1%}, "
        f"certain-pixel accuracy {ca if ca is None else f'{ca:.1%}'}; "
        f"depth reversed for {np.mean(res.direction < 0):.1%}"
    )
