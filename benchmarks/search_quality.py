"""2D pseudo-target quality of search variants on a recursion's real artifacts.

Run as ``python -m benchmarks.search_quality [-r r1] [--gt-labels]`` after ``dvc repro`` (or
``dvc exp apply NAME``): it reads ``data/<rK>/mc`` and ``data/<rK>/filtered`` of the workspace
(or of ``--data-dir``),
reruns :func:`pipeline.pseudolabel.search_targets` with several (rounds, candidates, sigma)
settings on the unlabeled samples and prints the mean 2D error of the targets against the
ground truth (all / visible keypoints, category means), beside the prediction's own error and
the time each setting took. ``--gt-labels`` searches against the ground-truth segmentation
instead of the pseudo-labels: the ceiling of the search for these predictions. Writes
``reports/bench/search_quality[_gt].json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from pipeline.data.prepared import load_prepared
from pipeline.data.pseudo_io import align, decode_maps, read_artifact
from pipeline.metrics import aggregate_per_category
from pipeline.pseudolabel import search_targets
from stages.common import config_from
from stages.prepare import hulls_for
from stages.pseudo_common import read_mc

ROOT = Path(__file__).resolve().parents[1]
# (rounds, candidates, sigma in normalised units; 0.01 = 0.64 px at 64 px)
SETTINGS = [(1, 32, 0.01), (1, 32, 0.03), (5, 32, 0.01), (10, 32, 0.015), (20, 32, 0.015),
            (40, 32, 0.015), (20, 32, 0.03)]
QUICK = [(1, 32, 0.01), (20, 32, 0.015)]


def _errors(points: list[np.ndarray], gt: list[np.ndarray], vis: list[np.ndarray],
            cats: list[str]) -> tuple[float, float]:
    e = [np.linalg.norm(p - g, axis=1) for p, g in zip(points, gt, strict=True)]
    all_ = aggregate_per_category(np.array([x.mean() for x in e]), cats)["mean"]
    vis_ = aggregate_per_category(
        np.array([x[v].mean() if v.any() else np.nan for x, v in zip(e, vis, strict=True)]),
        cats)["mean"]
    return float(all_), float(vis_)


def run(recursion: str = "r1", gt_labels: bool = False, quick: bool = False,
        data_dir: Path = ROOT / "data") -> dict:
    cfg = config_from(ROOT / "params.yaml", None)
    hulls = hulls_for(cfg.data)
    prep = load_prepared(data_dir / "prepared/train.parquet", hulls)
    unl = prep.subset(~prep.is_labeled)
    rows = read_mc(data_dir / recursion / "mc", unl, hulls)
    fdir = data_dir / recursion / "filtered"
    ft, _ = read_artifact(fdir, "filtered")
    fi = align(ft, unl, fdir)
    if gt_labels:
        labels = unl.segmentation.copy()
    else:
        labels = decode_maps([ft.column("search_label_png")[int(i)].as_py() for i in fi], unl,
                             "search_label_png", fdir)
    direction = np.asarray([ft.column("direction")[int(i)].as_py() for i in fi], np.int8)
    sl = [hulls.keypoint_slice(c) for c in unl.categories]
    gt = [unl.keypoints_2d[i, s].astype(np.float64) for i, s in enumerate(sl)]
    vis = [unl.visibility[i, s] for i, s in enumerate(sl)]
    before = _errors(rows.keypoints_2d, gt, vis, unl.categories)
    per_sample = np.array([np.linalg.norm(p - g, axis=1).mean()
                           for p, g in zip(rows.keypoints_2d, gt, strict=True)])
    pct = dict(zip(("p10", "p25", "p50", "p75", "p90"),
                   np.percentile(per_sample, [10, 25, 50, 75, 90]).round(2).tolist(),
                   strict=True))
    out = {"recursion": recursion, "labels": "ground truth" if gt_labels else "pseudo (L_E)",
           "n_samples": len(unl), "prediction_error_px": {"all": before[0], "vis": before[1]},
           "prediction_error_percentiles_px": pct, "settings": []}
    for rounds, n_q, sigma in QUICK if quick else SETTINGS:
        t0 = time.perf_counter()
        res = search_targets(hulls, unl.categories, rows.keypoints_2d, rows.keypoints_3d,
                             direction, labels, unl.sample_ids, n_q, sigma, cfg.search.seed,
                             n_rounds=rounds)
        dt = time.perf_counter() - t0
        after = _errors(res.targets, gt, vis, unl.categories)
        out["settings"].append({"n_rounds": rounds, "n_candidates": n_q, "sigma": sigma,
                                "sigma_px": sigma * cfg.data.image_size,
                                "target_error_px": {"all": after[0], "vis": after[1]},
                                "seconds": round(dt, 2)})
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-r", "--recursion", default="r1")
    parser.add_argument("--gt-labels", action="store_true")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--data-dir", type=Path, default=ROOT / "data",
                        help="directory holding prepared/ and <rK>/{mc,filtered}")
    a = parser.parse_args(argv)
    r = run(a.recursion, a.gt_labels, a.quick, a.data_dir)
    p = r["prediction_error_px"]
    print(f"{r['recursion']}, {r['n_samples']} unlabeled samples, labels: {r['labels']}; "
          f"prediction error {p['all']:.2f} px (visible {p['vis']:.2f}); per-sample "
          + ", ".join(f"{k} {v:.2f}" for k, v in r["prediction_error_percentiles_px"].items()))
    print(f"{'rounds':>6} {'n_Q':>4} {'sigma px':>8} {'target err':>10} {'visible':>8} {'s':>6}")
    for s in r["settings"]:
        e = s["target_error_px"]
        print(f"{s['n_rounds']:>6} {s['n_candidates']:>4} {s['sigma_px']:>8.2f} "
              f"{e['all']:>10.2f} {e['vis']:>8.2f} {s['seconds']:>6.1f}")
    path = ROOT / "reports" / "bench" / f"search_quality{'_gt' if a.gt_labels else ''}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(r, indent=2) + "\n")


if __name__ == "__main__":
    main()
