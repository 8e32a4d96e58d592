"""The large-image benchmark's helpers (``benchmarks/bench_predict.py``), on small inputs."""

from __future__ import annotations

import cv2
import pytest

from benchmarks import bench_predict as bench


def test_megapixel_shapes_are_four_by_three():
    for mp in bench.MEGAPIXELS:
        h, w = bench.megapixel_shape(mp)
        assert abs(h * w / 1e6 - mp) / mp < 0.01 and abs(w / h - 4 / 3) < 0.01


def test_statuses():
    assert bench.status_of(0, "") == "ok"
    assert bench.status_of(-9, "") == "killed (signal 9)"
    assert bench.status_of(2, "error: a.png: 9 x 9 pixels (0.0 MP) is over the pixel limit; "
                              "expected at most 8 pixels") == "refused"
    assert bench.status_of(1, "Traceback...\nnumpy.core._exceptions._ArrayMemoryError: "
                              "Unable to allocate 1.2 GiB") == "over the cap"
    assert bench.status_of(1, "cv2.error: ... Failed to allocate 1600000000 bytes") == (
        "over the cap"
    )
    assert bench.status_of(2, "error: a.png: file not found") == "failed"


def test_the_reference_is_the_whole_tree_before_the_large_image_work(tmp_path):
    try:
        with bench.reference_code(tmp_path / "ref") as tree:
            old = (tree / "pipeline/predict.py").read_text()  # one module then, a package now
            assert "def read_image" in old and "DecodedImage" not in old
            assert "max_pixels" not in (tree / "pph/tools/predict.py").read_text()
    except bench.SkipBenchmark as exc:  # an unpacked release without history
        pytest.skip(str(exc))
    assert not (tmp_path / "ref").exists()  # the worktree is removed afterwards


def test_synthetic_images_are_what_they_say(tmp_path):
    jpg = bench.synthetic_jpeg(tmp_path / "a.jpg", 300, 400)
    png = bench.synthetic_grey_png(tmp_path / "g.png", 500)
    assert cv2.imread(str(jpg)).shape == (300, 400, 3)
    assert bench._size(jpg) == (300, 400) and bench._size(png) == (500, 500)
    grey = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    assert grey.shape == (500, 500) and grey.dtype.name == "uint8"


def test_measure_runs_both_codes_in_capped_children(tiny_pipeline, tmp_path, request):
    """Today's and the reference's ``pph predict`` on a small JPEG, each in its own child:
    both finish, with their own peak RSS."""
    try:
        reference = bench.reference_code(tmp_path / "ref")
        tree = reference.__enter__()
    except bench.SkipBenchmark as exc:
        pytest.skip(str(exc))
    request.addfinalizer(lambda: reference.__exit__(None, None, None))
    path = bench.synthetic_jpeg(tmp_path / "a.jpg", 120, 160)
    argv = ["predict", str(path), "--model", str(tiny_pipeline.root / "models/r0/model.pt"),
            "--category", "car", "--no-progress", "--no-figures"]
    today = bench.measure([*argv, "--out", str(tmp_path / "t")], 6 << 30)
    ref = bench.measure([*argv, "--out", str(tmp_path / "r")], 6 << 30, tree)
    for res in (today, ref):
        assert res["status"] == "ok", res
        assert res["peak_rss_mb"] > 50 and res["wall_s"] > 0
    # the reference is the old code, not today's: it has no pixel limit to refuse with
    limited = [*argv, "--max-pixels", "10"]
    assert bench.measure([*limited, "--out", str(tmp_path / "t2")], 6 << 30)["status"] == "refused"
    old = bench.measure([*limited, "--out", str(tmp_path / "r2")], 6 << 30, tree)
    assert old["status"] == "failed" and old["rc"] == 2, old  # typer: no such option
    assert (tmp_path / "t/predictions.parquet").exists()
    assert (tmp_path / "r/predictions.parquet").exists()
