"""Welch t-test speed and agreement: pipeline.pseudo.welch beside scipy.stats.ttest_ind.

Run as ``python -m benchmarks.bench_welch [--quick]``; prints a table and writes
``reports/bench/welch.json`` (``run(quick)`` returns its figures).

Both functions get the same float64 arrays: the N_D = 50 MC-dropout logits of the two most
probable classes of one 64 x 64 image, ``(50, 64, 64)`` each (random, correlated like logits of
a shared pass). Times are the best of several repeats, per image. Goals: not slower than scipy,
and p-values equal to 1e-9.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import stats

from benchmarks.settings import bench_main, best_of
from pipeline.pseudo.welch import welch_t_test

N_D, SIZE = 50, 64
P_TOL = 1e-9


def make_logits(rng: np.random.Generator, n_images: int) -> tuple[np.ndarray, np.ndarray]:
    """(n_images, N_D, 64, 64) float64 logits of classes M and N (float32 values)."""
    shape = (n_images, N_D, SIZE, SIZE)
    shared = rng.normal(0.0, 1.0, shape)
    gap = rng.normal(0.0, 0.4, (n_images, 1, SIZE, SIZE))
    a = 2.0 + gap + shared + rng.normal(0.0, 0.5, shape)
    b = 1.8 + shared + rng.normal(0.0, 0.5, shape)
    return a.astype(np.float32).astype(np.float64), b.astype(np.float32).astype(np.float64)


def _scipy(a, b):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return stats.ttest_ind(a, b, axis=0, equal_var=False)


def run(quick: bool = False) -> dict:
    """Times both implementations image by image; returns the figures."""
    rng = np.random.default_rng(0)
    n_images = 2 if quick else 8
    repeats = 3 if quick else 7
    a, b = make_logits(rng, n_images)

    max_dp = 0.0
    max_dt = 0.0
    for i in range(n_images):
        t, p = welch_t_test(a[i], b[i], axis=0)
        ref = _scipy(a[i], b[i])
        max_dp = max(max_dp, float(np.max(np.abs(p - ref.pvalue))))
        max_dt = max(max_dt, float(np.max(np.abs(t - ref.statistic) / np.abs(ref.statistic))))

    def ours():
        for i in range(n_images):
            welch_t_test(a[i], b[i], axis=0)

    def theirs():
        for i in range(n_images):
            _scipy(a[i], b[i])

    ours_s = best_of(ours, repeats) / n_images
    scipy_s = best_of(theirs, repeats) / n_images
    return {
        "shape": [N_D, SIZE, SIZE],
        "images": n_images,
        "ours_ms_per_image": ours_s * 1e3,
        "scipy_ms_per_image": scipy_s * 1e3,
        "speedup_vs_scipy": scipy_s / ours_s,
        "max_abs_p_difference": max_dp,
        "max_rel_t_difference": max_dt,
        "fraction_certain_at_0.05": float(np.mean(welch_t_test(a[0], b[0])[1] < 0.05)),
        "goal_not_slower_met": bool(ours_s <= scipy_s),
        "goal_p_equal_1e-9_met": bool(max_dp <= P_TOL),
        "repeats": repeats,
    }


def show(r: dict) -> None:
    """Print the table of :func:`run`'s figures."""
    print(f"Welch t-test on ({N_D}, {SIZE}, {SIZE}) float64 logits, best of {r['repeats']}, "
          f"{r['images']} images")
    print(f"{'method':<40}{'ms/image':>10}")
    print(f"{'pipeline.pseudo.welch.welch_t_test':<40}{r['ours_ms_per_image']:>10.2f}")
    print(f"{'scipy.stats.ttest_ind(equal_var=False)':<40}{r['scipy_ms_per_image']:>10.2f}")
    print(f"speed-up {r['speedup_vs_scipy']:.2f}x (goal >= 1: {r['goal_not_slower_met']}); "
          f"max |p - p_scipy| {r['max_abs_p_difference']:.2e} "
          f"(goal <= 1e-9: {r['goal_p_equal_1e-9_met']}); "
          f"max rel t difference {r['max_rel_t_difference']:.2e}")


def main(argv: list[str] | None = None) -> None:
    bench_main(argv, __doc__, run, show, "welch", "fewer images and repeats")


if __name__ == "__main__":
    main()
