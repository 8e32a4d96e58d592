"""Synthetic-dataset generator speed: images per second at 64 x 64 on one core.

Run as ``python -m benchmarks.bench_synth [--quick]``; prints a table and writes
``reports/bench/synth.json`` (``run(quick)`` returns its figures).

For every category of the built-in hull set ``synthetic``, ``generate`` makes N images (best of
a few repeats, after a warm-up call that JIT-loads the rasteriser); the overall rate is the total
images over the summed best times. Beside it, the share of the time spent in the z-buffer
(``render_planar_maps`` alone, on the generated keypoints) shows what the appearance costs.
Goal: at least 200 images/s over all categories.
"""

from __future__ import annotations

import cv2

from benchmarks.settings import bench_main, best_of
from pipeline.hulls import load_hulls
from pipeline.ops.raster import render_planar_maps
from pipeline.synth import CATEGORIES, SynthConfig, generate

GOAL = 200.0  # images / s


def run(quick: bool = False) -> dict:
    """Times ``generate`` per category at 64 x 64 on one thread; returns the figures."""
    cv2.setNumThreads(1)
    hulls = load_hulls("synthetic")
    config = SynthConfig()
    n = 128 if quick else 1024
    repeats = 2 if quick else 3
    generate(hulls, CATEGORIES[0], 4, seed=0, config=config)  # warm-up (numba cache load)
    per_category = {}
    total_s = raster_total_s = 0.0
    for c in CATEGORIES:
        seconds = best_of(lambda c=c: generate(hulls, c, n, seed=1, config=config), repeats)
        s = generate(hulls, c, n, seed=1, config=config)
        planes = hulls.categories[c].local_planes()
        raster_s = best_of(lambda s=s, planes=planes: render_planar_maps(
            s.keypoints_2d, s.keypoints_3d[..., 2], planes, config.image_size,
            config.image_size, return_masks=False), repeats)
        per_category[c] = {
            "images_per_s": n / seconds,
            "raster_share": raster_s / seconds,
            "object_fraction": float((s.segmentation > 0).mean()),
            "visible_fraction": float(s.visibility.mean()),
        }
        total_s += seconds
        raster_total_s += raster_s
    rate = n * len(CATEGORIES) / total_s
    return {
        "image_size": config.image_size,
        "images_per_category": n,
        "images_per_s": rate,
        "raster_share": raster_total_s / total_s,
        "per_category": per_category,
        "goal_images_per_s": GOAL,
        "goal_met": bool(rate >= GOAL),
        "threads": {"opencv": cv2.getNumThreads(), "numba": "single-threaded kernel"},
        "repeats": repeats,
    }


def show(result: dict) -> None:
    """Print the table of :func:`run`'s figures."""
    size = result["image_size"]
    print(f"{result['images_per_category']} images per category at {size}x{size}, one thread, "
          f"best of {result['repeats']}")
    print(f"{'category':<14}{'images/s':>10}{'raster share':>14}{'object px':>11}"
          f"{'visible kp':>12}")
    for c, r in result["per_category"].items():
        print(f"{c:<14}{r['images_per_s']:>10,.0f}{r['raster_share']:>14.1%}"
              f"{r['object_fraction']:>11.1%}{r['visible_fraction']:>12.1%}")
    print(f"{'all':<14}{result['images_per_s']:>10,.0f}{result['raster_share']:>14.1%}")
    print(f"goal {GOAL:,.0f} images/s met: {result['goal_met']}")


def main(argv: list[str] | None = None) -> None:
    bench_main(argv, __doc__, run, show, "synth", "fewer images and repeats")


if __name__ == "__main__":
    main()
