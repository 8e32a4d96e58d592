"""``pph predict`` on large photos: peak memory and wall time, today's code beside the reference.

Synthetic images (a smooth random field, shapes and +-6 grey levels of noise, JPEG quality 90)
of 1, 12, 48 and 400 megapixels, and a 20000 x 20000 grey PNG of shapes (a few hundred KB, 400
MP decoded): each runs through the real command line, ``python -m pph predict IMAGE --model M
--category C --out DIR`` (figures on, as by default), in a fresh subprocess. Its peak resident
memory is that child's own ``ru_maxrss`` (``os.wait4``), its time the wall clock around it.

The reference is the code before the large-image work: the tree at :data:`REFERENCE`, a git
worktree (:func:`benchmarks.settings.reference_checkout`) that comes first on the child's
``PYTHONPATH`` (so the old ``pph predict`` runs whole, whatever today's modules are called).
Every child runs under ``RLIMIT_AS`` = ``--cap-gb`` (6 GiB): an allocation past it fails in
the child, which is reported as over the cap, never left to the kernel's OOM killer (the old
code asked for 24 GB on the 20000 x 20000 PNG). One more row runs today's code on that PNG
with ``--max-pixels 100000000``: the refusal, from the header, before any decode.

Goal: today's code at most 1 GiB at 48 MP, and no run of it over the cap or killed.

Run as ``python -m benchmarks.bench_predict [--quick] [--model M] [--category C]``; images go to
a temporary directory; writes ``reports/bench/predict.json``. ``--quick``: 1 and 12 MP only,
and the refusal.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from benchmarks.rehearsal import with_path
from benchmarks.settings import ROOT, SkipBenchmark, bench_main, reference_checkout

#: The commit whose ``pph predict`` is the reference: the last before the large-image work.
REFERENCE = "ebed8f5"
MEGAPIXELS = (1, 12, 48, 400)
QUICK_MEGAPIXELS = (1, 12)
GREY_PNG_SIDE = 20000
GOAL_MB_AT_48 = 1024
REFUSE_LIMIT = 100_000_000


def megapixel_shape(mp: float) -> tuple[int, int]:
    """``(H, W)`` of a 4:3 image of about ``mp`` megapixels."""
    w = round(math.sqrt(mp * 1e6 * 4 / 3))
    return round(w * 3 / 4), w


def synthetic_jpeg(path: Path, height: int, width: int, seed: int = 0) -> Path:
    """A photo-like JPEG: smooth colour field, shapes, +-6 levels of noise (added in strips, so
    the only full-size buffer is the image itself)."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (max(2, height // 300), max(2, width // 300), 3), np.uint8)
    img = cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)
    _shapes(img, rng)
    for r in range(0, height, 512):
        strip = img[r : r + 512]
        noise = rng.integers(-6, 7, strip.shape, dtype=np.int16)
        np.clip(strip + noise, 0, 255, out=noise)
        strip[...] = noise
    if not cv2.imwrite(str(path), img, [cv2.IMWRITE_JPEG_QUALITY, 90]):
        raise SystemExit(f"{path}: OpenCV could not write the benchmark image")
    return path


def synthetic_grey_png(path: Path, side: int, seed: int = 1) -> Path:
    """A grey PNG of flat shapes: tiny on disk, ``side**2`` bytes decoded grey."""
    img = np.full((side, side), 128, np.uint8)
    _shapes(img, np.random.default_rng(seed))
    if not cv2.imwrite(str(path), img):
        raise SystemExit(f"{path}: OpenCV could not write the benchmark image")
    return path


def _shapes(img: np.ndarray, rng: np.random.Generator, n: int = 40) -> None:
    h, w = img.shape[:2]
    for _ in range(n):
        colour = tuple(int(v) for v in rng.integers(0, 256, 3 if img.ndim == 3 else 1))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        r = int(rng.integers(max(h, w) // 60, max(h, w) // 8))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), r, colour, -1)
        else:
            cv2.rectangle(img, (x - r, y - r // 2), (x + r, y + r // 2), colour, -1)


@contextlib.contextmanager
def reference_code(dest: Path, rev: str = REFERENCE) -> Iterator[Path]:
    """The whole tree at ``rev`` (:func:`benchmarks.settings.reference_checkout`, a git worktree)
    for the duration; :class:`SkipBenchmark` without the repository's history."""
    with reference_checkout(dest, rev) as tree:
        if tree is None:
            raise SkipBenchmark(f"no git checkout of {rev}: the reference needs the history")
        yield tree


def status_of(rc: int, stderr: str) -> str:
    """What a child's exit says: ok, refused (the pixel limit), over the cap, killed, failed."""
    if rc == 0:
        return "ok"
    if rc < 0:
        return f"killed (signal {-rc})"
    if rc == 2 and "over the pixel limit" in stderr:
        return "refused"
    memory = (
        "MemoryError",
        "Failed to allocate",
        "Insufficient memory",
        "Unable to allocate",
        "cannot allocate memory",
        "std::bad_alloc",
        "out of memory",
    )
    if any(m.lower() in stderr.lower() for m in memory):
        return "over the cap"
    return "failed"


def measure(
    argv: list[str], cap_bytes: int, tree: Path | None = None, timeout: float = 900
) -> dict:
    """Run ``pph <argv>`` (``tree``: the reference's, first on ``PYTHONPATH``) in a fresh child
    capped at ``cap_bytes`` of address space; its status, peak RSS (MB), wall seconds and last
    line."""
    cmd = [sys.executable, "-m", "pph", *argv]
    env = with_path(os.environ, tree) if tree is not None else dict(os.environ)

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (cap_bytes, cap_bytes))

    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        # ``-m`` puts the working directory first on sys.path: the reference runs in its tree
        child = subprocess.Popen(cmd, cwd=tree or ROOT, env=env, stdout=out, stderr=err,
                                 preexec_fn=cap)
        deadline = start + timeout
        while True:
            pid, status, usage = os.wait4(child.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() > deadline:
                child.kill()
                pid, status, usage = os.wait4(child.pid, 0)
                break
            time.sleep(0.05)
        wall = time.perf_counter() - start
        child.returncode = rc = os.waitstatus_to_exitcode(status)
        err.seek(0)
        stderr = err.read().decode(errors="replace")
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    return {
        "status": status_of(rc, stderr),
        "rc": rc,
        "peak_rss_mb": round(usage.ru_maxrss / 1024, 1),
        "wall_s": round(wall, 2),
        "last_line": lines[-1][:300] if lines else "",
    }


def run(
    quick: bool = False,
    model: str = "models/r3/model.pt",
    category: str = "car",
    cap_gb: float = 6.0,
) -> dict:
    model_path = (ROOT / model).resolve() if not Path(model).is_absolute() else Path(model)
    if not model_path.is_file():
        raise SkipBenchmark(
            f"{model_path}: no trained model; run the pipeline first (dvc repro) or pass --model"
        )
    cap_bytes = int(cap_gb * (1 << 30))
    rows = []
    with (tempfile.TemporaryDirectory(prefix="bench-predict-") as tmp,
          reference_code(Path(tmp) / "reference") as tree):
        tmp_dir = Path(tmp)
        cases: list[tuple[str, Path, list[str]]] = []
        for mp in QUICK_MEGAPIXELS if quick else MEGAPIXELS:
            h, w = megapixel_shape(mp)
            t0 = time.perf_counter()
            path = synthetic_jpeg(tmp_dir / f"photo-{mp}mp.jpg", h, w, seed=mp)
            print(f"  made {path.name} ({w} x {h}) in {time.perf_counter() - t0:.1f} s", flush=True)
            cases.append((f"JPEG {mp} MP", path, []))
        side = 2000 if quick else GREY_PNG_SIDE
        png = synthetic_grey_png(tmp_dir / f"grey-{side}.png", side)
        if not quick:
            cases.append((f"grey PNG {side} x {side}", png, []))
        limit = min(REFUSE_LIMIT, side * side - 1)
        cases.append(
            (f"grey PNG {side} x {side}, --max-pixels {limit}", png, ["--max-pixels", str(limit)])
        )
        for name, path, extra in cases:
            h, w = _size(path)
            argv = [
                "predict",
                str(path),
                "--model",
                str(model_path),
                "--category",
                category,
                "--no-progress",
            ]
            row = {
                "case": name,
                "width": w,
                "height": h,
                "megapixels": round(w * h / 1e6, 2),
                "file_mb": round(path.stat().st_size / 1e6, 2),
            }
            for code, src in (("today", None), ("reference", tree)):
                if extra and src is not None:
                    continue  # the option does not exist in the reference
                out_dir = tmp_dir / f"out-{code}-{path.stem}"
                res = measure([*argv, "--out", str(out_dir), *extra], cap_bytes, src)
                row[code] = res
                print(
                    f"  {name:<44} {code:<9} {res['status']:<13} "
                    f"{res['peak_rss_mb']:8.0f} MB {res['wall_s']:7.1f} s",
                    flush=True,
                )
            rows.append(row)
    at48 = next((r for r in rows if r["case"] == "JPEG 48 MP"), None)
    today = [r["today"] for r in rows]
    return {
        "benchmark": "predict",
        "reference": REFERENCE,
        "model": str(model),
        "category": category,
        "cap_gb": cap_gb,
        "cases": rows,
        "goal_mb_at_48mp": GOAL_MB_AT_48,
        "peak_rss_mb_at_48mp": None if at48 is None else at48["today"]["peak_rss_mb"],
        # None: nothing failed, but the 48 MP case did not run (--quick): not measured
        "goal_met": False if any(t["status"] not in ("ok", "refused") for t in today)
        else None if at48 is None else at48["today"]["peak_rss_mb"] <= GOAL_MB_AT_48,
        "cpus": os.cpu_count(),
    }


def _size(path: Path) -> tuple[int, int]:
    """``(H, W)`` from the header (Pillow), never by decoding."""
    from PIL import Image

    Image.MAX_IMAGE_PIXELS = None
    with Image.open(path) as im:
        w, h = im.size
    return h, w


def show(r: dict) -> None:
    """The table: per case, today's and the reference's status, peak RSS and wall time."""
    print(
        f"pph predict, peak RSS and wall time per image (fresh process each, address space "
        f"capped at {r['cap_gb']:g} GiB; reference {r['reference']})"
    )
    head = f"  {'case':<44} {'MP':>6} {'file MB':>8}  {'today':>30}  {'reference':>30}"
    print(head)
    for row in r["cases"]:
        cells = []
        for code in ("today", "reference"):
            res = row.get(code)
            cells.append(
                "-"
                if res is None
                else f"{res['status']:<13} {res['peak_rss_mb']:6.0f} MB {res['wall_s']:5.1f} s"
            )
        print(
            f"  {row['case']:<44} {row['megapixels']:>6.1f} {row['file_mb']:>8.1f}  "
            f"{cells[0]:>30}  {cells[1]:>30}"
        )
    at48 = r["peak_rss_mb_at_48mp"]
    verdict = {True: "met", False: "NOT met", None: "not measured (no 48 MP case: --quick)"}[
        r["goal_met"]]
    where = "" if at48 is None else f"; today at 48 MP: {at48:.0f} MB"
    print(f"  goal: <= {r['goal_mb_at_48mp']} MB at 48 MP and never over the cap: {verdict}{where}")


def _extra_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", default="models/r3/model.pt", help="checkpoint to predict with")
    parser.add_argument("--category", default="car", help="category of the images")
    parser.add_argument(
        "--cap-gb", type=float, default=6.0, help="address-space cap of every child (GiB)"
    )


def main(argv: list[str] | None = None) -> None:
    bench_main(
        argv, __doc__, run, show, "predict", "1 and 12 MP only, and the refusal", _extra_args
    )


if __name__ == "__main__":
    main()
