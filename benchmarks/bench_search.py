"""2D pseudo-target search speed beside its floor, bare cv2.fillPoly calls, 64 x 64, one thread.

Run as ``python -m benchmarks.bench_search [--quick]``; prints a table and writes
``reports/bench/search.json`` (``run(quick)`` returns its figures).

Workload: a cube (6 planes, 3 visible; a typical object) whose ground-truth planar map is the
pseudo-label (10 % of the pixels uncertain), predictions 2 px off the truth, a batch of B = 16
samples of the category per call, n_Q = 32 and 64 candidates, sigma 0.64 px (0.01 normalised).

* search: ``search_pseudo_targets`` per sample (one call for the batch, divided by B), beside
  its own ``render_planar_maps`` call on the same B * (n_Q + 1) maps (the rasteriser's share).
* floor: for each sample, (n_Q + 1) * 6 ``cv2.fillPoly`` calls, one per plane of every candidate
  map, into a 64 x 64 uint8 image zeroed once per map (int32 vertices prepared beforehand,
  ``cv2.setNumThreads(1)``). Goal: search within 4x of the floor.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from benchmarks.settings import bench_main, best_of
from pipeline.ops.raster import render_planar_maps
from pipeline.pseudo.search import draw_noise, search_pseudo_targets

SIZE = 64
N_BATCH = 16
SIGMA_PX = 0.01 * SIZE
GOAL_RATIO = 4.0
CUBE_PLANES = np.array([[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6],
                        [0, 2, 6, 4], [1, 3, 7, 5]])


def make_batch(rng: np.random.Generator, n_batch: int):
    """Cube predictions (B, 8, 2), depths (B, 8), pseudo-labels (B, 64, 64) and the truth."""
    corners = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], float) * 2 - 1
    x = corners @ Rotation.from_euler("yx", [35, 25], degrees=True).as_matrix().T
    xy, z = x[:, :2] * 14.0 + SIZE / 2, x[:, 2]
    gt = render_planar_maps(xy[None], z[None], CUBE_PLANES, SIZE, SIZE, return_masks=False)
    labels = np.where(gt.planar_map >= 0, gt.planar_map + 1, 0).astype(np.uint8)
    labels = np.repeat(labels, n_batch, axis=0)
    labels[rng.random(labels.shape) < 0.1] = 255
    pred = xy[None] + rng.normal(0.0, 2.0, (n_batch, 8, 2))
    return pred, np.repeat(z[None], n_batch, axis=0), labels, xy


def _time_one(n_q: int, rng: np.random.Generator, repeats: int) -> dict:
    pred, depths, labels, truth = make_batch(rng, N_BATCH)
    noise = draw_noise(rng, N_BATCH, n_q, 8, SIGMA_PX)

    def search():
        return search_pseudo_targets(pred, depths, labels, CUBE_PLANES, 0, n_q, noise=noise)

    res = search()  # JIT warm-up
    search_s = best_of(search, repeats) / N_BATCH

    cand = np.concatenate([pred[:, None], pred[:, None] + noise], axis=1)  # (B, n_Q + 1, 8, 2)
    flat = cand.reshape(-1, 8, 2)
    flat_depths = np.repeat(depths, n_q + 1, axis=0)
    render_s = best_of(lambda: render_planar_maps(flat, flat_depths, CUBE_PLANES, SIZE, SIZE,
                                                  return_masks=False), repeats) / N_BATCH

    polys = [[np.round(m[plane]).astype(np.int32) for plane in CUBE_PLANES] for m in flat]
    image = np.zeros((SIZE, SIZE), np.uint8)

    def floor():
        for planes in polys:
            image.fill(0)
            for poly in planes:
                cv2.fillPoly(image, [poly], 1)

    floor()
    floor_s = best_of(floor, repeats) / N_BATCH
    err_pred = float(np.linalg.norm(pred - truth, axis=-1).mean())
    err_tgt = float(np.linalg.norm(res.targets - truth, axis=-1).mean())
    return {
        "n_candidates": n_q,
        "planes_per_sample": int((n_q + 1) * len(CUBE_PLANES)),
        "search_ms_per_sample": search_s * 1e3,
        "render_ms_per_sample": render_s * 1e3,
        "render_share_of_search": render_s / search_s,
        "fillpoly_floor_ms_per_sample": floor_s * 1e3,
        "ratio_search_over_floor": search_s / floor_s,
        "goal_within_4x_met": bool(search_s <= GOAL_RATIO * floor_s),
        "mean_error_prediction_px": err_pred,
        "mean_error_targets_px": err_tgt,
    }


def run(quick: bool = False) -> dict:
    """Times the search at n_Q = 32 and 64 beside the fillPoly floor; returns figures."""
    cv2.setNumThreads(1)
    repeats = 3 if quick else 7
    rng = np.random.default_rng(0)
    rows = [_time_one(n_q, rng, repeats) for n_q in (32, 64)]
    return {
        "image_size": SIZE,
        "batch": N_BATCH,
        "sigma_px": SIGMA_PX,
        "rows": rows,
        "goal_ratio": GOAL_RATIO,
        "goal_met": all(r["goal_within_4x_met"] for r in rows),
        "repeats": repeats,
    }


def show(r: dict) -> None:
    """Print the table of :func:`run`'s figures."""
    print(f"pseudo-target search, cube (6 planes) at {SIZE}x{SIZE}, batch {r['batch']}, "
          f"one thread, best of {r['repeats']}; ms per sample")
    print(f"{'n_Q':>4}{'planes':>8}{'search':>9}{'(render)':>10}{'fillPoly floor':>16}"
          f"{'ratio':>7}{'goal 4x':>9}{'err pred->tgt px':>19}")
    for row in r["rows"]:
        print(f"{row['n_candidates']:>4}{row['planes_per_sample']:>8}"
              f"{row['search_ms_per_sample']:>9.3f}{row['render_ms_per_sample']:>10.3f}"
              f"{row['fillpoly_floor_ms_per_sample']:>16.3f}"
              f"{row['ratio_search_over_floor']:>7.2f}{row['goal_within_4x_met']!s:>9}"
              f"{row['mean_error_prediction_px']:>11.2f} -> {row['mean_error_targets_px']:.2f}")


def main(argv: list[str] | None = None) -> None:
    bench_main(argv, __doc__, run, show, "search", "fewer repeats")


if __name__ == "__main__":
    main()
