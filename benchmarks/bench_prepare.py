"""Peak memory of the streaming ``prepare`` stage on PASCAL3D+ input: flat in the data's size.

The ``pascal3d`` source reads C3DPO's JSON and writes the prepared Parquet as it goes, so its
memory should not grow with the number of entries. This generates C3DPO-format data
(``tests/fixtures_pascal3d.generated_dataset``: every class of the built-in ``pascal3d`` hulls,
entries sharing 24 noise images of 240 x 320) with 500 and 5,000 train entries, 50 val each
(``--quick``: 100 and 1,000), and runs the real stage on each (``python -m pph prepare``, the
committed ``params.yaml``, 224 px crops) in a subprocess. Each run's peak resident set is the
``ru_maxrss`` of a wrapper process whose only child is the stage; beside it the wall time and
the prepared samples (train + test rows) per second. Goals: the larger run's peak within 20 %
of the smaller's, and under 2 GiB.

Run as ``python -m benchmarks.bench_prepare [--quick]``; writes ``reports/bench/prepare.json``.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

from benchmarks.settings import ROOT, bench_main, committed_params
from pipeline.hulls import load_hulls

SIZES, QUICK_SIZES = (500, 5000), (100, 1000)  # train entries
N_VAL = 50
IMAGE_SIZE = 224
GOAL_RATIO = 1.2
GOAL_MIB = 2048.0
# Runs its arguments as one child and prints the child's peak RSS (KiB on Linux) last.
PEAK_RSS = (
    "import resource, subprocess, sys; r = subprocess.run(sys.argv[1:]); "
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); sys.exit(r.returncode)"
)


def prepare_command(params: Path, data: Path, out: Path) -> list[str]:
    """The ``pph prepare`` command on the generated data under ``data``, writing ``out``."""
    sets = (
        "data.source=pascal3d",
        "data.hulls=pascal3d",
        f"data.image_size={IMAGE_SIZE}",
        f"data.pascal3d.train_json={data / 'pascal3d_train.json'}",
        f"data.pascal3d.val_json={data / 'pascal3d_val.json'}",
        f"data.pascal3d.image_root={data / 'images'}",
    )
    argv = [sys.executable, "-m", "pph", "prepare", "--params", str(params), "--out", str(out)]
    for override in sets:
        argv += ["--set", override]
    return argv


def measure(command: list[str]) -> tuple[float, float]:
    """Peak RSS (MiB) and wall seconds of ``command``, run from the project root."""
    start = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-c", PEAK_RSS, *command], cwd=ROOT, capture_output=True, text=True
    )
    seconds = time.perf_counter() - start
    if res.returncode != 0:
        raise SystemExit(f"bench_prepare: {' '.join(command)} failed:\n{res.stderr[-2000:]}")
    return int(res.stdout.splitlines()[-1]) / 1024, seconds


def run(quick: bool = False) -> dict:
    """Generates each size's data, prepares it in a subprocess; returns the figures."""
    sys.path.insert(0, str(ROOT / "tests"))
    from fixtures_pascal3d import generated_dataset

    sizes = QUICK_SIZES if quick else SIZES
    hulls = load_hulls("pascal3d")
    peaks, seconds, samples = [], [], []
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        params, source = committed_params(tmp / "settings")
        for n_train in sizes:
            data, out = tmp / str(n_train) / "data", tmp / str(n_train) / "out"
            generated_dataset(data, hulls, n_train, N_VAL)
            peak_mib, wall_s = measure(prepare_command(params, data, out))
            peaks.append(peak_mib)
            seconds.append(wall_s)
            samples.append(sum(pq.read_metadata(out / f"{split}.parquet").num_rows
                               for split in ("train", "test")))
    ratio = peaks[-1] / peaks[0]
    return {
        "benchmark": "prepare",
        "settings": {"params": source, "image_size": IMAGE_SIZE, "val_entries": N_VAL,
                     "hulls": hulls.name, "classes": len(hulls.category_names)},
        "sizes": list(sizes),
        "samples": samples,
        "peak_rss_mib": peaks,
        "seconds": seconds,
        "samples_per_s": [n / s for n, s in zip(samples, seconds, strict=True)],
        "ratio_large_over_small": ratio,
        "goal_ratio": GOAL_RATIO,
        "goal_within_20pct_met": bool(ratio <= GOAL_RATIO),
        "goal_mib": GOAL_MIB,
        "goal_under_2gib_met": bool(max(peaks) < GOAL_MIB),
    }


def show(r: dict) -> None:
    """Print one row per size, then the goals."""
    print(f"pph prepare, pascal3d source, {r['settings']['classes']} classes, "
          f"{r['settings']['image_size']} px, {r['settings']['val_entries']} val entries")
    print(f"{'train entries':>13}{'samples':>9}{'peak RSS MiB':>14}{'seconds':>9}{'samples/s':>11}")
    for row in zip(r["sizes"], r["samples"], r["peak_rss_mib"], r["seconds"], r["samples_per_s"],
                   strict=True):
        n_train, n_samples, peak, wall, rate = row
        print(f"{n_train:>13,}{n_samples:>9,}{peak:>14.0f}{wall:>9.1f}{rate:>11.1f}")
    print(f"peak ratio large / small {r['ratio_large_over_small']:.2f} "
          f"(goal <= {r['goal_ratio']}: {r['goal_within_20pct_met']}); "
          f"under 2 GiB: {r['goal_under_2gib_met']}")


def main(argv: list[str] | None = None) -> None:
    bench_main(argv, __doc__, run, show, "prepare", "100 and 1,000 entries")


if __name__ == "__main__":
    main()
