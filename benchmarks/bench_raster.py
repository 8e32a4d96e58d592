"""Planar-map rasteriser speed beside cv2.fillPoly, single core, 64 x 64 images.

Run as ``python -m benchmarks.bench_raster [--quick]``; prints a table and writes
``reports/bench/raster.json`` (``run(quick)`` returns its figures).

* fillPoly: N object-sized random quads (integer vertices), one call each into a reused 64 x 64
  uint8 image zeroed before each call (an honest per-plane fill, allocation excluded).
* render_planar_maps: B samples x P planes of 4-6 vertices totalling the same N planes, one call
  for the batch, z-buffered, with masks, areas and visible areas. The JIT warm-up call is timed
  separately (``first_call_s``, whatever numba's cache held) and, outside quick mode, a cold
  compile in a subprocess with an empty cache (``cold_compile_s``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

import cv2
import numpy as np

from benchmarks.settings import ROOT, bench_main, best_of
from pipeline.ops.raster import render_planar_maps

SIZE = 64


def _polygon(rng: np.random.Generator, centre: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) convex polygon 10-30 px wide around centre."""
    angles = np.sort(rng.uniform(0, 2 * np.pi, n))
    radius = rng.uniform(5, 15)
    stretch = rng.uniform(0.7, 1.0, 2)
    return centre + radius * stretch * np.column_stack([np.cos(angles), np.sin(angles)])


def make_quads(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """n int32 (4, 2) quads for cv2.fillPoly."""
    return [np.round(_polygon(rng, rng.uniform(12, SIZE - 12, 2), 4)).astype(np.int32)
            for _ in range(n)]


def make_hulls(rng: np.random.Generator, n_batch: int, n_planes: int):
    """Object-like samples: P planes of 4-6 vertices near one object centre, sloped depths.

    Returns vertices (B, P * 6, 2), depths (B, P * 6) and planes (P, 6) padded with -1.
    """
    max_v = 6
    n_kp = n_planes * max_v
    planes = np.full((n_planes, max_v), -1)
    for p in range(n_planes):
        n = int(rng.integers(4, max_v + 1))
        planes[p, :n] = np.arange(p * max_v, p * max_v + n)
    vertices = np.zeros((n_batch, n_kp, 2))
    depths = np.zeros((n_batch, n_kp))
    for b in range(n_batch):
        centre = rng.uniform(20, SIZE - 20, 2)
        for p in range(n_planes):
            keys = slice(p * max_v, (p + 1) * max_v)
            xy = _polygon(rng, centre + rng.normal(0, 6, 2), max_v)
            slope = rng.normal(0, 0.05, 2)
            vertices[b, keys] = xy
            depths[b, keys] = rng.uniform(5, 10) + (xy - centre) @ slope
    return vertices, depths, planes


def _cold_compile_seconds() -> float:
    """First-call time in a fresh interpreter with an empty numba cache (compile included)."""
    code = ("import time, numpy as np; from pipeline.ops.raster import render_planar_maps as r; "
            "t = time.perf_counter(); "
            "r(np.zeros((1, 3, 2)), np.ones((1, 3)), np.array([[0, 1, 2]]), 8, 8); "
            "print(time.perf_counter() - t)")
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        out = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                             capture_output=True, text=True,
                             cwd=ROOT)
    return float(out.stdout.strip().splitlines()[-1])


def run(quick: bool = False) -> dict:
    """Times fillPoly and render_planar_maps on the same number of planes; returns figures."""
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    n_batch, n_planes = (200, 6) if quick else (1000, 6)
    repeats = 3 if quick else 7
    n_total = n_batch * n_planes

    quads = make_quads(rng, n_total)
    image = np.zeros((SIZE, SIZE), np.uint8)

    def fill_all():
        for quad in quads:
            image.fill(0)
            cv2.fillPoly(image, [quad], 1)

    vertices, depths, planes = make_hulls(rng, n_batch, n_planes)

    start = time.perf_counter()
    out = render_planar_maps(vertices[:1], depths[:1], planes, SIZE, SIZE)
    first_call = time.perf_counter() - start

    fill_all()  # warm-up
    fill_s = best_of(fill_all, repeats)
    out = render_planar_maps(vertices, depths, planes, SIZE, SIZE)
    render_s = best_of(lambda: render_planar_maps(vertices, depths, planes, SIZE, SIZE),
                       repeats)
    lean_s = best_of(lambda: render_planar_maps(vertices, depths, planes, SIZE, SIZE,
                                                return_masks=False), repeats)

    fill_rate = n_total / fill_s
    render_rate = n_total / render_s
    return {
        "image_size": SIZE,
        "planes": n_total,
        "batch": n_batch,
        "planes_per_sample": n_planes,
        "mean_plane_area_px": float(out.area.mean()),
        "mean_hidden_fraction": float(out.hidden_fraction.mean()),
        "fillpoly_planes_per_s": fill_rate,
        "render_planes_per_s": render_rate,
        "render_no_masks_planes_per_s": n_total / lean_s,
        "render_over_fillpoly": render_rate / fill_rate,
        "goal_planes_per_s": 100_000,
        "goal_met": bool(render_rate >= 100_000),
        "first_call_s": first_call,
        "cold_compile_s": None if quick else _cold_compile_seconds(),
        "repeats": repeats,
    }


def show(result: dict) -> None:
    """Print the table of :func:`run`'s figures."""
    cold = result["cold_compile_s"]
    print(f"{result['planes']} planes at {SIZE}x{SIZE}, one thread, best of {result['repeats']}")
    print(f"{'method':<34}{'planes/s':>12}")
    print(f"{'cv2.fillPoly (quad, per call)':<34}{result['fillpoly_planes_per_s']:>12,.0f}")
    print(f"{'render_planar_maps (masks)':<34}{result['render_planes_per_s']:>12,.0f}")
    print(f"{'render_planar_maps (no masks)':<34}{result['render_no_masks_planes_per_s']:>12,.0f}")
    print(f"ratio render / fillPoly: {result['render_over_fillpoly']:.2f}; "
          f"goal 100,000 planes/s met: {result['goal_met']}")
    print(f"mean plane area {result['mean_plane_area_px']:.0f} px; first call "
          f"{result['first_call_s']:.2f} s; cold compile "
          + ("skipped" if cold is None else f"{cold:.2f} s"))


def main(argv: list[str] | None = None) -> None:
    bench_main(argv, __doc__, run, show, "raster", "fewer planes and repeats")


if __name__ == "__main__":
    main()
