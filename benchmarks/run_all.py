"""``make bench``: every benchmark, each beside its reference, in one run.

Prints each benchmark's table and writes ``reports/bench/<name>.json`` plus
``reports/bench/all.json``. ``--quick`` for a fast smoke run.
"""

from __future__ import annotations

import argparse
import importlib
import json

from benchmarks.settings import REPORTS, SkipBenchmark

BENCHES = (
    "bench_raster",
    "bench_synth",
    "bench_prepare",
    "bench_welch",
    "bench_search",
    "bench_infer",
    "bench_numerics",
    "bench_train",
    "bench_recursion",
    "bench_predict",
)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    results = {}
    for name in BENCHES:
        print(f"\n== {name} ==", flush=True)
        module = importlib.import_module(f"benchmarks.{name}")
        try:
            module.main(["--quick"] if args.quick else [])
        except SkipBenchmark as skip:
            print(f"skipped: {skip}")
            continue
        path = REPORTS / f"{name.removeprefix('bench_')}.json"
        if path.is_file():
            results[name] = json.loads(path.read_text())
    REPORTS.mkdir(parents=True, exist_ok=True)
    (REPORTS / "all.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"\nwrote {REPORTS / 'all.json'}")


if __name__ == "__main__":
    main()
