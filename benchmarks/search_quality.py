"""2D pseudo-target quality of search variants on a recursion's real artifacts.

Run as ``python -m benchmarks.search_quality [-r r1] [--labels pseudo|mc-certain|mc-all|gt]
[--direction chosen|oracle]`` after ``dvc repro`` (or ``dvc exp apply NAME``): it reads
``data/<rK>/mc`` and ``data/<rK>/filtered`` of the workspace (or of ``--data-dir``), reruns
:func:`pipeline.pseudo.labelling.search_targets` with several (rounds, candidates, sigma) settings
on the unlabeled samples and prints the mean 2D error of the targets against the ground truth (all /
visible keypoints, category means), beside the prediction's own error and the time each setting
took. Rows with two sigmas are a geometric schedule from the first to the second, run as chained
one-round searches (round ``t`` seeded ``search.seed + t``).

What the search is scored against (``--labels``): ``pseudo`` the labels the search stage sees
(MC certainty and visibility, before plane agreement); ``mc-certain`` the certain MC labels
without the visibility filter; ``mc-all`` every MC label, certain or not; ``gt`` the
ground-truth segmentation, the ceiling of the search for these predictions (``--gt-labels`` is
the same). ``--direction oracle`` replaces the visibility reasoning's depth direction by the one
that orders the depths like the ground truth.

The breakdown splits the keypoints of the default setting (``search.*`` of ``--params``) by
whether eq. 6 found a qualifying plane for them and by ground-truth visibility: share, error
before and after. Writes ``reports/bench/search_quality_<labels>[_oracle].json``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.settings import ROOT, bench_main
from pipeline import UNCERTAIN
from pipeline.data.prepared import load_unlabeled
from pipeline.eval.metrics import aggregate_per_category
from pipeline.pseudo.io import read_filtered, read_mc
from pipeline.pseudo.labelling import search_targets
from pipeline.pseudo.quality import direction_accuracy, true_direction
from pph.data import build_hulls
from pph.options import config_from

LABELS = ("pseudo", "mc-certain", "mc-all", "gt")
# (rounds, candidates, sigma start, sigma end) in normalised units; 0.01 = 0.64 px at 64 px
SETTINGS = [(1, 32, 0.01, 0.01), (1, 32, 0.03, 0.03), (5, 32, 0.01, 0.01),
            (10, 32, 0.015, 0.015), (20, 32, 0.015, 0.015), (40, 32, 0.015, 0.015),
            (20, 32, 0.03, 0.03), (20, 32, 0.04, 0.01), (20, 32, 0.06, 0.01)]
QUICK = [(1, 32, 0.01, 0.01), (20, 32, 0.015, 0.015)]


def _errors(points: list[np.ndarray], gt: list[np.ndarray], vis: list[np.ndarray],
            cats: list[str]) -> tuple[float, float]:
    e = [np.linalg.norm(p - g, axis=1) for p, g in zip(points, gt, strict=True)]
    all_ = aggregate_per_category(np.array([x.mean() for x in e]), cats)["mean"]
    vis_ = aggregate_per_category(
        np.array([x[v].mean() if v.any() else np.nan for x, v in zip(e, vis, strict=True)]),
        cats)["mean"]
    return float(all_), float(vis_)


def oracle_direction(keypoints_3d: list[np.ndarray], gt_3d: list[np.ndarray]) -> np.ndarray:
    """Per sample the right depth direction (:func:`pipeline.pseudo.quality.true_direction`),
    ``-1`` for the degenerate samples that have none."""
    return np.where(true_direction(keypoints_3d, gt_3d) > 0, 1, -1).astype(np.int8)


def breakdown(predictions: list[np.ndarray], targets: list[np.ndarray],
              chosen_plane: list[np.ndarray], gt: list[np.ndarray],
              vis: list[np.ndarray]) -> dict[str, dict[str, float]]:
    """Keypoint share and mean error before / after (px, pooled over keypoints) per group:
    with / without a qualifying plane (eq. 6), each split by ground-truth visibility."""
    before = np.concatenate([np.linalg.norm(p - g, axis=1) for p, g in zip(predictions, gt,
                                                                          strict=True)])
    after = np.concatenate([np.linalg.norm(t - g, axis=1) for t, g in zip(targets, gt,
                                                                         strict=True)])
    plane = np.concatenate([c >= 0 for c in chosen_plane])
    visible = np.concatenate(vis).astype(bool)
    groups = {"all": np.ones_like(plane), "plane": plane, "no plane": ~plane,
              "plane, visible": plane & visible, "plane, hidden": plane & ~visible,
              "no plane, visible": ~plane & visible, "no plane, hidden": ~plane & ~visible}
    return {name: {"share": float(m.mean()),
                   "before_px": float(before[m].mean()) if m.any() else float("nan"),
                   "after_px": float(after[m].mean()) if m.any() else float("nan")}
            for name, m in groups.items()}


def _search(hulls, unl, rows, direction, labels, n_q, rounds, s0, s1, seed):
    """Targets of one setting: ``rounds`` rounds at ``s0`` (the stage's own noise streams),
    or a geometric schedule ``s0 -> s1`` of chained one-round searches."""
    args = (hulls, unl.categories)
    if s0 == s1:
        return search_targets(*args, rows.keypoints_2d, rows.keypoints_3d, direction, labels,
                              unl.sample_ids, n_q, s0, seed, n_rounds=rounds)
    current = rows.keypoints_2d
    for t, sigma in enumerate(np.geomspace(s0, s1, rounds)):
        res = search_targets(*args, current, rows.keypoints_3d, direction, labels,
                             unl.sample_ids, n_q, float(sigma), seed + t, n_rounds=1)
        current = [x.astype(np.float64) for x in res.targets]
    return res


def run(recursion: str = "r1", labels: str = "pseudo", direction: str = "chosen",
        quick: bool = False, data_dir: Path = ROOT / "data",
        params: Path = ROOT / "params.yaml") -> dict:
    if labels not in LABELS:
        raise ValueError(f"labels must be one of {LABELS}, got {labels!r}")
    cfg = config_from(params, None)
    hulls = build_hulls(cfg.data)
    unl = load_unlabeled(data_dir / "prepared/train.parquet", hulls)
    rows = read_mc(data_dir / recursion / "mc", unl, hulls)
    filtered = read_filtered(data_dir / recursion / "filtered", unl, maps=("search_labels",))
    if labels == "gt":
        maps = unl.segmentation.copy()
    elif labels == "mc-certain":
        maps = np.where(rows.certain, rows.labels, UNCERTAIN).astype(np.uint8)
    elif labels == "mc-all":
        maps = rows.labels.astype(np.uint8)
    else:
        maps = filtered.search_labels
    sl = [hulls.keypoint_slice(c) for c in unl.categories]
    gt = [unl.keypoints_2d[i, s].astype(np.float64) for i, s in enumerate(sl)]
    vis = [unl.visibility[i, s] for i, s in enumerate(sl)]
    chosen = filtered.direction
    gt3 = [unl.keypoints_3d[i, s] for i, s in enumerate(sl)]
    dirs = oracle_direction(rows.keypoints_3d, gt3) if direction == "oracle" else chosen
    before = _errors(rows.keypoints_2d, gt, vis, unl.categories)
    per_sample = np.array([np.linalg.norm(p - g, axis=1).mean()
                           for p, g in zip(rows.keypoints_2d, gt, strict=True)])
    pct = dict(zip(("p10", "p25", "p50", "p75", "p90"),
                   np.percentile(per_sample, [10, 25, 50, 75, 90]).round(2).tolist(),
                   strict=True))
    s = cfg.search
    default = (s.n_rounds, s.n_candidates, s.sigma, s.sigma)
    out = {"recursion": recursion, "labels": labels, "direction": direction,
           "direction_accuracy": direction_accuracy(chosen, rows.keypoints_3d, gt3,
                                                    unl.categories)["mean"],
           "n_samples": len(unl), "prediction_error_px": {"all": before[0], "vis": before[1]},
           "prediction_error_percentiles_px": pct, "settings": []}
    results = {}
    for setting in QUICK if quick else SETTINGS:
        rounds, n_q, s0, s1 = setting
        t0 = time.perf_counter()
        res = results[setting] = _search(hulls, unl, rows, dirs, maps, n_q, rounds, s0, s1,
                                         s.seed)
        dt = time.perf_counter() - t0
        after = _errors(res.targets, gt, vis, unl.categories)
        out["settings"].append({"n_rounds": rounds, "n_candidates": n_q, "sigma": s0,
                                "sigma_end": s1, "sigma_px": s0 * cfg.data.image_size,
                                "sigma_end_px": s1 * cfg.data.image_size,
                                "target_error_px": {"all": after[0], "vis": after[1]},
                                "seconds": round(dt, 2)})
    rounds, n_q, s0, s1 = default
    default_res = (results[default] if default in results
                   else _search(hulls, unl, rows, dirs, maps, n_q, rounds, s0, s1, s.seed))
    out["breakdown"] = {"setting": {"n_rounds": s.n_rounds, "n_candidates": s.n_candidates,
                                    "sigma": s.sigma},
                        "groups": breakdown(rows.keypoints_2d, default_res.targets,
                                            default_res.chosen_plane, gt, vis)}
    return out


def show(r: dict) -> None:
    """Print the prediction's error, one row per setting, then the breakdown."""
    p = r["prediction_error_px"]
    print(f"{r['recursion']}, {r['n_samples']} unlabeled samples, labels: {r['labels']}, "
          f"direction: {r['direction']} (chosen = oracle for {r['direction_accuracy']:.1%}); "
          f"prediction error {p['all']:.2f} px (visible {p['vis']:.2f}); per-sample "
          + ", ".join(f"{k} {v:.2f}" for k, v in r["prediction_error_percentiles_px"].items()))
    print(f"{'rounds':>6} {'n_Q':>4} {'sigma px':>11} {'target err':>10} {'visible':>8} "
          f"{'s':>6}")
    for s in r["settings"]:
        e = s["target_error_px"]
        sig = (f"{s['sigma_px']:.2f}" if s["sigma"] == s["sigma_end"]
               else f"{s['sigma_px']:.2f}-{s['sigma_end_px']:.2f}")
        print(f"{s['n_rounds']:>6} {s['n_candidates']:>4} {sig:>11} "
              f"{e['all']:>10.2f} {e['vis']:>8.2f} {s['seconds']:>6.1f}")
    b = r["breakdown"]
    print(f"keypoints by eq. 6 plane, setting {b['setting']} (share, error before -> after px):")
    for name, g in b["groups"].items():
        print(f"  {name:18s} {g['share']:6.1%} {g['before_px']:6.2f} -> {g['after_px']:6.2f}")


def report_name(r: dict) -> str:
    """``search_quality_<labels>[_oracle]``: one report per scoring and direction."""
    return ("search_quality_" + r["labels"].replace("-", "_")
            + ("_oracle" if r["direction"] == "oracle" else ""))


def _options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-r", "--recursion", default="r1")
    parser.add_argument("--labels", choices=LABELS, default="pseudo")
    parser.add_argument("--gt-labels", dest="labels", action="store_const", const="gt",
                        help="same as --labels gt")
    parser.add_argument("--direction", choices=("chosen", "oracle"), default="chosen")
    parser.add_argument("--data-dir", type=Path, default=ROOT / "data",
                        help="directory holding prepared/ and <rK>/{mc,filtered}")
    parser.add_argument("--params", type=Path, default=ROOT / "params.yaml",
                        help="params file whose search.* is the breakdown's setting (keep it "
                             "stable: a running `dvc exp run` rewrites params.yaml)")


def main(argv: list[str] | None = None) -> None:
    bench_main(argv, __doc__, run, show, report_name, "two settings instead of nine", _options)


if __name__ == "__main__":
    main()
