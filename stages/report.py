"""``pph report``: ``reports/summary.md`` (the paper's table per recursion, per category),
``summary.json``, ``recursions.csv`` (for ``dvc plots``) and ``reports/galleries/`` (metrics
against recursion, and per recursion a gallery of pseudo-labels and targets)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from pipeline.data.prepared import load_prepared
from pipeline.errors import DataError
from pipeline.eval.evaluation import METRICS
from pipeline.pseudo.io import align, decode_maps, local_to_global, read_artifact, read_mc
from pipeline.report.figures import (
    class_palette,
    draw_keypoints,
    grid,
    overlay_labels,
    put_label,
    save_png,
)
from pipeline.report.tables import (
    per_category_table,
    plot_recursions,
    pseudo_table,
    recursion_rows,
    rows_to_csv,
    summary_table,
)
from pipeline.runtime.atomic import atomic_dir, write_text
from pph.data import build_hulls
from pph.options import ParamsOpt, SetOpt, config_from, user_errors


def _read_json(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        raise DataError(f"{path}: not valid JSON") from None


def gallery(hulls, unl, data_dir: Path, name: str, n: int, scale: int = 3) -> np.ndarray:
    """Rows: image with predicted (red) and searched (blue) 2D targets; pseudo-label with
    uncertain pixels in green."""
    rows = read_mc(data_dir / name / "mc", unl, hulls)
    ft, _ = read_artifact(data_dir / name / "filtered", "filtered")
    tt, _ = read_artifact(data_dir / name / "targets", "targets")
    fi, ti = (
        align(ft, unl, data_dir / name / "filtered"),
        align(tt, unl, data_dir / name / "targets"),
    )
    pick = np.linspace(0, len(unl) - 1, min(n, len(unl))).round().astype(int)
    sub = unl.subset(pick)
    pseudo = decode_maps(
        [ft.column("pseudo_label_png")[int(fi[i])].as_py() for i in pick],
        sub,
        "pseudo_label_png",
        data_dir / name / "filtered",
    )
    targets = local_to_global(
        [tt.column("targets_2d")[int(ti[i])].as_py() for i in pick], sub, hulls, 2
    )
    palette = class_palette(hulls.num_classes)
    tiles = []
    for j, i in enumerate(pick):
        cat = unl.categories[i]
        sl = hulls.keypoint_slice(cat)
        k = sl.stop - sl.start
        ones = np.ones(k, bool)
        a = draw_keypoints(
            unl.images[i], rows.keypoints_2d[i], ones, scale, hulls[cat].local_planes()
        )
        a = draw_keypoints_over(a, targets[j, sl], scale)
        b = draw_keypoints(
            overlay_labels(unl.images[i], pseudo[j], palette, 0.7),
            targets[j, sl],
            ones,
            scale,
            hulls[cat].local_planes(),
            colour=(60, 120, 255),
        )
        tiles += [put_label(a, cat), b]
    return grid(tiles, columns=8)


def draw_keypoints_over(big: np.ndarray, keypoints: np.ndarray, scale: int) -> np.ndarray:
    import cv2

    big = np.ascontiguousarray(big)
    for x, y in (keypoints + 0.5) * scale - 0.5:
        if np.isfinite(x) and np.isfinite(y):
            cv2.drawMarker(big, (round(x), round(y)), (60, 120, 255), cv2.MARKER_CROSS, 6, 1)
    return big


@user_errors
def command(
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    reports: Annotated[Path, typer.Option("--out", help="reports directory")] = ...,
    data_dir: Annotated[Path, typer.Option(help="data directory")] = ...,
    progress: Annotated[bool, typer.Option(help="progress bars")] = True,
) -> None:
    """Summarise every recursion's metrics and pseudo-labels."""
    cfg = config_from(params, set_)
    hulls = build_hulls(cfg.data)
    names = cfg.recursion_names()
    results = {"baseline": _read_json(reports / "baseline" / "metrics.json")}
    for name in names:
        res = _read_json(reports / name / "metrics.json")
        if res is None:
            raise DataError(f"{reports / name / 'metrics.json'}: missing (run evaluate for {name})")
        results[name] = res
    pseudo = {
        n: {
            "filter": _read_json(reports / n / "filter.json"),
            "search": _read_json(reports / n / "search.json"),
        }
        for n in names[1:]
    }
    rows = recursion_rows(results)
    write_text(reports / "recursions.csv", rows_to_csv(rows))
    summary = {
        name: {
            split: {m: r[split][m]["mean"] for m in METRICS}
            for split in ("test", "unlabeled")
            if r and r.get(split)
        }
        for name, r in results.items()
        if r
    }
    write_text(reports / "summary.json", json.dumps(summary, indent=2, sort_keys=True) + "\n")
    md = [
        f"# PPH results ({cfg.data.source}, {cfg.data.labeled_fraction:.0%} labels, "
        f"hull set {hulls.name})",
        "",
        "Test split, mean over categories (per category first). MPJPE, Stress and 2D L2 in "
        "source-image pixels; mIoU over each category's planes and background.",
        "",
        summary_table(results),
        "",
        "## Unlabeled training samples",
        "",
        summary_table(results, "unlabeled"),
        "",
        "## Pseudo-labels per recursion",
        "",
        pseudo_table(pseudo),
        "",
        "![metrics against recursion](galleries/recursions.png)",
        "",
    ]
    for m in METRICS:
        md += [f"## {m} per category (test)", "", per_category_table(results, m), ""]
    train = load_prepared(data_dir / "prepared" / "train.parquet", hulls)
    unl = train.subset(~train.is_labeled)
    with atomic_dir(reports / "galleries") as tmp:
        (tmp / "recursions.png").write_bytes(plot_recursions(rows))
        for name in names[1:]:
            save_png(
                tmp / f"{name}.png", gallery(hulls, unl, data_dir, name, cfg.report.gallery_samples)
            )
            md += [
                f"## Pseudo-labels of {name}",
                "",
                "Left: image, predicted 2D (red dots, hull outlines) and searched targets "
                "(blue crosses). Right: segmentation pseudo-label, uncertain in green.",
                "",
                f"![{name} gallery](galleries/{name}.png)",
                "",
            ]
    write_text(reports / "summary.md", "\n".join(md))
    typer.echo(summary_table(results))
