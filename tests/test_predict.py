"""``pipeline.predict`` and ``pph predict`` on the tiny synthetic run of ``tiny_pipeline``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.data.prepared import class_masks, load_prepared
from pipeline.errors import DataError, UserError
from pipeline.eval.run import evaluate_model
from pipeline.nets.inference import predict as net_predict
from pipeline.ops.coords import points3d_to_pixels, to_pixels
from pipeline.ops.crop import CropWindow, crop_image
from pipeline.predict import (
    MAX_PIXELS,
    PredictionResult,
    area_crop,
    image_header,
    load_model,
    read_image,
    reduction_factor,
    window_for,
)

N = 4


@pytest.fixture(scope="module")
def tiny(tiny_pipeline):
    model = load_model(tiny_pipeline.root / "models/r0/model.pt")
    data = load_prepared(tiny_pipeline.root / "data/prepared/test.parquet", model.hulls)
    data = data.subset(np.arange(0, len(data), max(1, len(data) // N))[:N])
    ref = net_predict(model.net, data.images, class_masks(data, model.hulls), 8, progress=False)
    return tiny_pipeline, model, data, ref


def _ref_px(model, data, ref, i: int) -> np.ndarray:
    sl = model.hulls.keypoint_slice(data.categories[i])
    return to_pixels(ref.keypoints_2d[i, sl], model.image_size)


def _write(path: Path, rgb: np.ndarray) -> Path:
    img = rgb[..., ::-1] if rgb.ndim == 3 and rgb.shape[2] == 3 else rgb
    if rgb.ndim == 3 and rgb.shape[2] == 4:
        img = cv2.cvtColor(rgb, cv2.COLOR_RGBA2BGRA)
    assert cv2.imwrite(str(path), np.ascontiguousarray(img))
    return path


def test_model_knows_its_hulls_and_size(tiny):
    _, model, data, _ = tiny
    assert model.image_size == data.images.shape[1] == 32
    assert set(data.categories) <= set(model.categories)
    assert model.hulls.num_keypoints == model.net.args.num_keypoints


def test_api_matches_evaluation_path(tiny):
    _, model, data, ref = tiny
    res = model.predict(list(data.images), data.categories)
    assert isinstance(res, PredictionResult) and len(res) == len(data)
    for i, cat in enumerate(data.categories):
        kz = model.hulls[cat].num_keypoints
        np.testing.assert_allclose(res.keypoints_2d[i], _ref_px(model, data, ref, i), atol=1e-4)
        assert res.keypoints_3d[i].shape == res.canonical_3d[i].shape == (kz, 3)
        assert res.visibility[i].shape == (kz,) and res.visibility[i].dtype == bool
        np.testing.assert_array_equal(res.segmentation[i], ref.segmentation[i])
        assert res.windows[i].scale == 1.0
        # pph evaluate's 3D: the 2D estimate with the lifted depth; and the lifter's own output
        sl = model.hulls.keypoint_slice(cat)
        both = np.concatenate([ref.keypoints_2d, ref.keypoints_3d[..., 2:]], axis=-1)
        expect3 = points3d_to_pixels(both, model.image_size)[i, sl]
        np.testing.assert_allclose(res.keypoints_3d[i], expect3, atol=1e-4)
        lifted = points3d_to_pixels(ref.keypoints_3d, model.image_size)[i, sl]
        np.testing.assert_allclose(res.keypoints_3d_lifted[i], lifted, atol=1e-4)


def test_evaluate_scores_what_the_api_returns(tiny):
    """``pph evaluate``'s call on the same samples (no unlabeled ones): its predictions rows
    are the API's keypoints, 2D and 3D (identity crop windows)."""
    _, model, data, _ = tiny
    res = model.predict(list(data.images), data.categories)
    no_train = data.subset(np.zeros(0, np.int64))
    evaluation = evaluate_model(model.net, no_train, data, model.hulls, 8, "cpu", progress=False)
    assert evaluation.metrics["unlabeled"] is None
    assert evaluation.metrics["test"]["n_samples"] == len(data)
    table = evaluation.predictions.to_pydict()
    assert table["sample_id"] == data.sample_ids and set(table["split"]) == {"test"}
    for i in range(len(data)):
        for name in ("keypoints_2d", "keypoints_3d"):
            np.testing.assert_allclose(
                table[name][i], getattr(res, name)[i].reshape(-1), rtol=1e-6, atol=1e-5
            )


def test_png_and_jpeg_files(tiny, tmp_path):
    _, model, data, ref = tiny
    png = [_write(tmp_path / f"s{i}.png", im) for i, im in enumerate(data.images)]
    jpg = [_write(tmp_path / f"s{i}.jpg", im) for i, im in enumerate(data.images)]
    images = [read_image(p) for p in png]
    for a, b in zip(images, data.images, strict=True):
        np.testing.assert_array_equal(a, b)
    res = model.predict(images, data.categories)
    for i in range(len(data)):
        np.testing.assert_allclose(res.keypoints_2d[i], _ref_px(model, data, ref, i), atol=1e-4)
    jres = model.predict([read_image(p) for p in jpg], data.categories)
    for i in range(len(data)):
        assert jres.keypoints_2d[i].shape == res.keypoints_2d[i].shape
        assert np.all(np.isfinite(jres.keypoints_2d[i]))


def test_box_crop_maps_back_to_source_pixels(tiny):
    """A 2x nearest upscale placed in a 70 x 90 canvas, cropped by its box (no enlargement):
    the network sees the prepared image exactly; keypoints come back in canvas pixels."""
    _, model, data, ref = tiny
    x0, y0 = 13, 3
    canvases, boxes = [], []
    for im in data.images:
        big = cv2.resize(im, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
        canvas = np.full((70, 90, 3), 17, np.uint8)
        canvas[y0 : y0 + 64, x0 : x0 + 64] = big
        canvases.append(canvas)
        boxes.append((x0, y0, x0 + 64, y0 + 64))
    res = model.predict(canvases, data.categories, boxes, enlarge=1.0)
    for i in range(len(data)):
        expect = (_ref_px(model, data, ref, i) + 0.5) * 2 - 0.5 + (x0, y0)
        np.testing.assert_allclose(res.keypoints_2d[i], expect, atol=1e-3)
        seg_big = cv2.resize(ref.segmentation[i], None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
        assert res.segmentation[i].shape == (70, 90)
        np.testing.assert_array_equal(res.segmentation[i][y0 : y0 + 64, x0 : x0 + 64], seg_big)
        assert not res.segmentation[i][:, :x0].any()


def test_odd_size_whole_image(tiny):
    _, model, data, _ = tiny
    odd = cv2.resize(data.images[0], (77, 50), interpolation=cv2.INTER_LINEAR)  # W 77, H 50
    res = model.predict([odd], data.categories[0])
    win = res.windows[0]
    assert (win.x0, win.y0, win.side) == window_for(odd.shape, 32, None, 1.0)[:3]
    assert (win.x0, win.y0, win.side) == (0, -13, 77)
    np.testing.assert_allclose(
        res.keypoints_2d[0], (res.keypoints_2d_network[0] + 0.5) * 77 / 32 - 0.5 + (0, -13)
    )
    assert res.segmentation[0].shape == (50, 77)
    assert res.image_shapes[0] == (50, 77)


def test_grayscale_and_rgba_files(tiny, tmp_path):
    _, model, data, _ = tiny
    rgb = data.images[0]
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    rgba = np.dstack([rgb, np.full(rgb.shape[:2], 128, np.uint8)])
    g = read_image(_write(tmp_path / "g.png", gray))
    a = read_image(_write(tmp_path / "a.png", rgba))
    assert g.shape == a.shape == rgb.shape and g.dtype == a.dtype == np.uint8
    np.testing.assert_array_equal(g[..., 0], gray)
    np.testing.assert_array_equal(a, rgb)
    res_a = model.predict([rgba], data.categories[0])  # in-memory RGBA and grey arrays too
    res = model.predict([rgb], data.categories[0])
    np.testing.assert_allclose(res_a.keypoints_2d[0], res.keypoints_2d[0])
    assert model.predict([gray], data.categories[0]).keypoints_2d[0].shape[1] == 2


def _cli(pipe, tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    argv = [
        sys.executable,
        "-m",
        "pph",
        "predict",
        *args,
        "--model",
        str(pipe.root / "models/r0/model.pt"),
        "--no-progress",
    ]
    return subprocess.run(
        argv, cwd=tmp_path, env=pipe.env, capture_output=True, text=True, timeout=120
    )


def test_cli_skip_and_stop(tiny, tmp_path):
    pipe, model, data, ref = tiny
    cat = data.categories[0]
    src = tmp_path / "in"
    src.mkdir()
    _write(src / "a.png", data.images[0])
    _write(src / "b_gray.png", cv2.cvtColor(data.images[0], cv2.COLOR_RGB2GRAY))
    _write(src / "c_rgba.png", np.dstack([data.images[0], np.full((32, 32), 9, np.uint8)]))
    (src / "d_bad.png").write_bytes(b"not an image at all")
    missing = tmp_path / "missing.jpg"
    out = tmp_path / "out"

    stop = _cli(
        pipe, tmp_path, str(src), str(missing), "--category", cat, "--out", str(out), "--no-figures"
    )
    assert stop.returncode == 2, stop.stderr
    lines = [ln for ln in stop.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "d_bad.png" in lines[0] and "Traceback" not in stop.stderr
    assert not (out / "predictions.parquet").exists()

    skip = _cli(
        pipe,
        tmp_path,
        str(src),
        str(missing),
        "--category",
        cat,
        "--out",
        str(out),
        "--on-error",
        "skip",
    )
    assert skip.returncode == 0, skip.stderr
    skipped = [ln for ln in skip.stderr.splitlines() if ln.startswith("skipped:")]
    assert len(skipped) == 2 and "d_bad.png" in skipped[0] and "missing.jpg" in skipped[1]
    assert "Traceback" not in skip.stderr
    table = pq.read_table(out / "predictions.parquet").to_pydict()
    assert [Path(s).name for s in table["source"]] == ["a.png", "b_gray.png", "c_rgba.png"]
    kz = model.hulls[cat].num_keypoints
    kp = np.asarray(table["keypoints_2d"][0], np.float64).reshape(kz, 2)
    np.testing.assert_allclose(kp, _ref_px(model, data, ref, 0), atol=1e-4)
    np.testing.assert_allclose(np.asarray(table["keypoints_2d"][2]).reshape(kz, 2), kp, atol=1e-4)
    seg = cv2.imdecode(np.frombuffer(table["segmentation_png"][0], np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(seg, ref.segmentation[0])
    rec = json.loads((out / "a.json").read_text())
    assert rec["category"] == cat and len(rec["keypoints_3d"]) == kz
    for stem in ("a", "b_gray", "c_rgba"):
        assert cv2.imread(str(out / f"{stem}.png")) is not None

    missing_only = _cli(pipe, tmp_path, str(missing), "--category", cat, "--out", str(out))
    assert missing_only.returncode == 2
    assert missing_only.stderr.strip().splitlines() == [f"error: {missing}: file not found"]

    bad_cat = _cli(pipe, tmp_path, str(src / "a.png"), "--category", "nope", "--out", str(out))
    assert bad_cat.returncode == 2 and "nope" in bad_cat.stderr
    assert "Traceback" not in bad_cat.stderr


BAD_OPTIONS = [
    ({"mc": 1}, "mc: expected 0 (off) or at least 2 passes (the Welch test compares two or "
     "more), got 1"),
    ({"mc": -3}, "mc: expected 0 (off) or at least 2 passes (the Welch test compares two or "
     "more), got -3"),
    ({"mc": 2, "alpha": 0.0}, "alpha: expected a level in (0, 1), got 0.0"),
    ({"mc": 2, "alpha": 1.5}, "alpha: expected a level in (0, 1), got 1.5"),
    ({"alpha": float("nan")}, "alpha: expected a level in (0, 1), got nan"),
    ({"enlarge": 0.0}, "enlarge: expected a finite factor > 0, got 0.0"),
    ({"enlarge": float("inf")}, "enlarge: expected a finite factor > 0, got inf"),
    ({"boxes": [(-100, -100, -50, -50)]},
     "bbox: [-100.0, -100.0, -50.0, -50.0] lies outside the 32 x 32 image; expected a box "
     "that overlaps it"),
    ({"boxes": [(32, 0, 40, 8)]},
     "bbox: [32.0, 0.0, 40.0, 8.0] lies outside the 32 x 32 image; expected a box that "
     "overlaps it"),
    ({"boxes": [(0, 0, 1e9, 1e9)]},
     "bbox: [0.0, 0.0, 1000000000.0, 1000000000.0] with enlarge 1.1 asks for a crop of side "
     "1100000000 px; expected at most 4x the 32 x 32 image's longer side"),
]


@pytest.mark.parametrize(("kwargs", "message"), BAD_OPTIONS)
def test_predict_refuses_options_no_prediction_can_use(tiny, kwargs, message):
    """One line naming the argument, before any crop is made (a box of 1e9 px used to be
    zero padded at full size: 3 EiB)."""
    _, model, data, _ = tiny
    with pytest.raises(UserError) as err:
        model.predict([data.images[0]], data.categories[0], **kwargs)
    assert str(err.value) == message


def test_predict_takes_the_limits_of_its_options(tiny):
    """The edges the checks allow: two MC passes, a level near 0 and 1, a box that only
    touches the image, and a crop of exactly MAX_CROP_RATIO times the image."""
    _, model, data, _ = tiny
    img, cat = data.images[0], data.categories[0]
    assert model.predict([img], cat, mc=2, alpha=1e-6).certain[0].shape == (32, 32)
    assert model.predict([img], cat, mc=2, alpha=1 - 1e-6).certain[0].shape == (32, 32)
    assert window_for(img.shape, 32, (31.5, 31.5, 40, 40), 1.0).side == 9
    assert window_for(img.shape, 32, (0, 0, 128, 128), 1.0).side == 128


def test_cli_refuses_bad_options_in_one_line(tiny, tmp_path):
    pipe, _, data, _ = tiny
    src = _write(tmp_path / "a.png", data.images[0])
    out = tmp_path / "out"
    cases = {
        ("--mc", "1"): "error: --mc: expected 0 (off) or at least 2 passes (the Welch test "
        "compares two or more), got 1",
        ("--enlarge", "nan"): "error: --enlarge: expected a finite factor > 0, got nan",
        ("--bbox", "0,0,1e9,1e9"): f"error: {src}: bbox: [0.0, 0.0, 1000000000.0, "
        "1000000000.0] with enlarge 1.1 asks for a crop of side 1100000000 px; expected at "
        "most 4x the 32 x 32 image's longer side",
    }
    for args, line in cases.items():
        res = _cli(pipe, tmp_path, str(src), "--category", data.categories[0], "--out", str(out),
                   *args)
        assert res.returncode == 2, res.stderr
        assert res.stderr.strip().splitlines() == [line]
        assert not (out / "predictions.parquet").exists()


def test_a_box_that_misses_one_image_is_that_images_error(tiny, tmp_path):
    """``--bbox`` applies to every image, so the one it misses is named, and skipped under
    ``--on-error skip`` like an unreadable file; the image it fits is predicted."""
    pipe, _, data, _ = tiny
    small = _write(tmp_path / "small.png", data.images[0])  # 32 x 32
    large = _write(tmp_path / "large.png", cv2.resize(data.images[1], (64, 64)))
    out = tmp_path / "out"
    args = (str(small), str(large), "--category", data.categories[0], "--out", str(out),
            "--bbox", "40,40,60,60", "--no-figures")
    stop = _cli(pipe, tmp_path, *args)
    assert stop.returncode == 2, stop.stderr
    assert stop.stderr.strip().splitlines() == [
        f"error: {small}: bbox: [40.0, 40.0, 60.0, 60.0] lies outside the 32 x 32 image; "
        "expected a box that overlaps it"
    ]
    assert not (out / "predictions.parquet").exists()
    skip = _cli(pipe, tmp_path, *args, "--on-error", "skip")
    assert skip.returncode == 0, skip.stderr
    skipped = [ln for ln in skip.stderr.splitlines() if ln.startswith("skipped:")]
    assert skipped == [
        f"skipped: {small}: bbox: [40.0, 40.0, 60.0, 60.0] lies outside the 32 x 32 image; "
        "expected a box that overlaps it"
    ]
    table = pq.read_table(out / "predictions.parquet").to_pydict()
    assert [Path(s).name for s in table["source"]] == ["large.png"]
    assert "(1 image, 1 skipped)" in skip.stdout


def test_a_float_tiff_is_refused_by_its_pixel_type(tmp_path):
    """OpenCV decodes float TIFFs only unchanged, so the 8-bit read fails: the message says
    why, not that the file is corrupt."""
    path = tmp_path / "f.tiff"
    assert cv2.imwrite(str(path), np.random.default_rng(0).random((8, 8, 3)).astype(np.float32))
    with pytest.raises(DataError) as err:
        read_image(path)
    assert str(err.value) == (
        f"{path}: float32 pixels are not supported; expected an 8- or 16-bit image"
    )
    (tmp_path / "t.png").write_bytes(b"text")
    with pytest.raises(DataError, match="not a readable image"):
        read_image(tmp_path / "t.png")


def test_mc_certainty(tiny):
    _, model, data, _ = tiny
    res = model.predict(list(data.images[:2]), data.categories[:2], mc=3)
    assert res.certain is not None and res.p_value is not None
    assert res.certain[0].shape == res.segmentation[0].shape == (32, 32)
    assert res.certain[0].dtype == bool


def test_a_checkpoint_loads_without_the_imagenet_file_it_was_trained_from(tmp_path):
    """The checkpoint holds every weight: load_model never reads model.backbone_weights (the
    file exists where the model was trained, not necessarily where it is used)."""

    import torch
    from test_nets import tiny_args

    from pipeline.hulls import load_hulls
    from pipeline.nets import build_model
    from pipeline.nets.checkpoint import save_checkpoint

    hulls = load_hulls("synthetic", ["car"])
    args = tiny_args(num_keypoints=hulls.num_keypoints, num_seg_classes=hulls.num_classes,
                     backbone="resnet18", image_size=64)
    net = build_model(args)
    stored = args.model_dump() | {"backbone_weights": str(tmp_path / "gone.pth")}
    save_checkpoint(tmp_path / "model.pt", {
        "model_args": stored,
        "config": {"data": {"hulls": "synthetic", "categories": ["car"]}},
        "model": net.state_dict(),
    })
    model = load_model(tmp_path / "model.pt")
    assert list(model.hulls.category_names) == ["car"]
    loaded = model.net.state_dict()
    assert all(torch.equal(loaded[k], v) for k, v in net.state_dict().items())


def test_the_readme_example_on_images_pph_show_exports(tiny, tmp_path):
    """README: `pph show --data .../test.parquet --per-category 1 --images samples/`, then
    `pph predict samples/car-0.png --model ... --category car --out predictions/`."""
    pipe, model, _, _ = tiny
    show = subprocess.run(
        pipe.argv("show", "--data", str(pipe.root / "data/prepared/test.parquet"),
                  "--per-category", "1", "--images", "samples", "--out", "samples.png"),
        cwd=tmp_path, env=pipe.env, capture_output=True, text=True, timeout=120,
    )
    assert show.returncode == 0, show.stderr
    exported = sorted(p.name for p in (tmp_path / "samples").iterdir())
    assert exported == sorted(f"{c}-0.png" for c in model.categories)
    test = load_prepared(pipe.root / "data/prepared/test.parquet", model.hulls)
    first_car = test.categories.index("car")
    np.testing.assert_array_equal(read_image(tmp_path / "samples/car-0.png"),
                                  test.images[first_car])  # the plain image, losslessly
    res = _cli(pipe, tmp_path, "samples/car-0.png", "--category", "car", "--out", "predictions")
    assert res.returncode == 0, res.stderr
    written = sorted(p.name for p in (tmp_path / "predictions").iterdir())
    assert any(n.endswith(".png") for n in written) and any(n.endswith(".parquet") for n in written)


# --- Large images: the pixel limit, reduced decoding, the display-size figure (#44) ----------


def _reference_factor(side: int, size: int) -> int:
    """The plain search :func:`reduction_factor` stands for."""
    best = 1
    for f in (1, 2, 4, 8):
        if side / f >= size:
            best = f
    return best


def test_reduction_factor_is_the_largest_that_keeps_the_model_input():
    for size in (1, 16, 32, 64, 128, 224):
        for side in [*range(1, 20 * size), 10**6, 10**9]:
            assert reduction_factor(side, size) == _reference_factor(side, size), (side, size)


def test_area_crop_on_the_source_is_opencvs_crop():
    """The fractional-window crop of reduced images, on the source itself: OpenCV's
    INTER_AREA crop of prepare, up to float rounding (one level)."""
    rng = np.random.default_rng(0)
    for _ in range(100):
        h, w = (int(v) for v in rng.integers(10, 200, 2))
        img = rng.integers(0, 256, (h, w, 3), np.uint8)
        size = int(rng.integers(4, 40))
        side = int(rng.integers(size, 3 * max(h, w)))
        win = CropWindow(int(rng.integers(-side, w)), int(rng.integers(-side, h)), side, size)
        diff = np.abs(area_crop(img, win).astype(int) - crop_image(img, win))
        assert diff.max() <= 1 and diff.mean() < 0.01


def _photo(rgb: np.ndarray, h: int, w: int, seed: int = 0) -> np.ndarray:
    """A test image blown up to ``h x w`` (cubic) with sensor-like noise: what a large photo of
    the object looks like to the network once shrunk back."""
    side = min(h, w)
    big = cv2.resize(rgb, (side, side), interpolation=cv2.INTER_CUBIC)
    out = np.full((h, w, 3), 100, np.uint8)
    y0, x0 = (h - side) // 2, (w - side) // 2
    out[y0 : y0 + side, x0 : x0 + side] = big
    noise = np.random.default_rng(seed).normal(0, 8, out.shape)
    return np.clip(out + noise, 0, 255).astype(np.uint8)


# Measured on the tiny model (32 px input), 8 test images blown up to 1203 x 901 as below and
# decoded at 1/8: keypoints within 0.071 network px of the full decode's (JPEG), 0.107 (PNG);
# maps agreeing on >= 99.6% of the 1/8 grid. (The trained 64 px model of models/r3: within
# 0.38 network px at the worst crop / input ratio, as much as +-1 grey level of noise moves it.)
NETWORK_PX_TOLERANCE = 0.25


@pytest.mark.parametrize("suffix", [".jpg", ".png"])
def test_a_reduced_decode_predicts_what_the_full_one_does(tiny, tmp_path, suffix):
    """A 1203 x 901 file (odd sizes: the last decoded pixel is partial) read at the reduction
    its crop allows (1/8 here: 1203 / 8 >= 4 * 32) and at full size: the same network input up to
    resampling, keypoints in source pixels within NETWORK_PX_TOLERANCE network pixels, the
    maps on the 1/8 grid agreeing with the full-size ones."""
    _, model, data, _ = tiny
    cat = data.categories[0]
    path = _write(tmp_path / f"big{suffix}", _photo(data.images[0], 901, 1203))
    full = model.read(path, reduce=False)
    reduced = model.read(path)
    assert full.factor == 1 and full.pixels.shape == (901, 1203, 3)
    assert reduced.factor == 8 and reduced.source_shape == (901, 1203)
    assert reduced.grid == ("block" if suffix == ".jpg" else "uniform")
    crops_full, win_full = model.prepare([full])
    crops_red, win_red = model.prepare([reduced])
    assert win_full == win_red  # the same source window, not one rounded to the 1/8 grid
    assert np.abs(crops_full.astype(int) - crops_red).mean() < 1.0
    res_full = model.predict([full], cat)
    res_red = model.predict([reduced], cat)
    scale = win_full[0].scale  # source pixels per network pixel
    err = np.abs(res_red.keypoints_2d[0] - res_full.keypoints_2d[0]).max() / scale
    assert err < NETWORK_PX_TOLERANCE, err
    np.testing.assert_allclose(
        res_red.keypoints_2d[0], win_red[0].to_source(res_red.keypoints_2d_network[0])
    )
    assert res_full.map_scale == [1] and res_red.map_scale == [8]
    assert res_full.segmentation[0].shape == (901, 1203)
    assert res_red.segmentation[0].shape == (113, 151)  # ceil(901 / 8), ceil(1203 / 8)
    assert res_red.image_shapes == res_full.image_shapes == [(901, 1203)]
    # map pixel (r, c) stands for source pixel (8r + 3.5, 8c + 3.5): compare with pixel 8r + 4
    sub = res_full.segmentation[0][4::8, 4::8]
    agree = (sub == res_red.segmentation[0][: sub.shape[0], : sub.shape[1]]).mean()
    assert agree > 0.95, agree


def test_mc_maps_follow_the_map_grid_and_p_values_are_computed_when_asked(tiny, tmp_path):
    _, model, data, _ = tiny
    path = _write(tmp_path / "big.jpg", _photo(data.images[1], 500, 700))
    res = model.predict([model.read(path)], data.categories[1], mc=2)
    f = res.map_scale[0]
    assert f == 4 and res.certain[0].shape == res.segmentation[0].shape == (125, 175)
    assert res.certain[0].dtype == bool
    assert res.p_value_network[0].shape == (32, 32)
    p = res.p_value[0]  # SourceMaps: on the map grid, float32, computed now
    assert p.shape == (125, 175) and p.dtype == np.float32 and 0 <= p.min() <= p.max() <= 1
    assert len(res.p_value) == 1 and len(list(res.p_value)) == 1


def test_exif_orientation_is_placed_on_the_reduced_grid(tiny, tmp_path):
    """A JPEG stored 640 x 300 with EXIF orientation 6 decodes as 300 x 640 (OpenCV turns it):
    the reduced read knows the turned size, as the full one does."""
    from PIL import Image

    _, model, data, _ = tiny
    stored = _photo(data.images[0], 300, 640)
    exif = Image.Exif()
    exif[0x0112] = 6
    path = tmp_path / "turned.jpg"
    Image.fromarray(stored).save(path, exif=exif.tobytes())
    header = image_header(path)
    assert (header.width, header.height, header.orientation) == (640, 300, 6)
    assert header.shape == (640, 300)
    reduced = model.read(path)
    assert reduced.source_shape == read_image(path).shape[:2] == (640, 300)
    assert reduced.factor == 4 and reduced.pixels.shape == (160, 75, 3)


def test_grey_files_decode_through_one_channel_as_they_did_through_three(tmp_path):
    rng = np.random.default_rng(3)
    grey = cv2.GaussianBlur(rng.integers(0, 256, (90, 130), np.uint8), (5, 5), 0)
    for name, arr in (("g8.png", grey), ("g16.png", grey.astype(np.uint16) * 257 + 3),
                      ("g.jpg", grey)):
        path = _write(tmp_path / name, arr)
        assert image_header(path).grey
        raw = np.fromfile(path, np.uint8)
        expect = cv2.imdecode(raw, cv2.IMREAD_COLOR)[..., ::-1]
        np.testing.assert_array_equal(read_image(path), expect)


def _png_header_only(path: Path, width: int, height: int) -> Path:
    """A PNG whose IHDR says ``width x height`` (grey) and whose pixel data is not there."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = zlib.crc32(kind + body) & 0xFFFFFFFF
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\0" * 64)  # far too short: a decoder would fail, after allocating
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat)
                     + chunk(b"IEND", b""))
    return path


def test_the_pixel_limit_is_checked_from_the_header_before_decoding(tiny, tmp_path):
    """A file whose header says 100000 x 100000 is refused by its size, in one line, without a
    decode being tried (which would say it is not a readable image)."""
    _, model, _, _ = tiny
    path = _png_header_only(tmp_path / "huge.png", 100_000, 100_000)
    assert image_header(path).pixels == 10**10
    expect = (f"{path}: 100000 x 100000 pixels (10000.0 MP) is over the pixel limit; expected "
              f"at most {MAX_PIXELS} pixels (500 MP), set by max_pixels")
    with pytest.raises(DataError) as err:
        model.read(path)
    assert str(err.value) == expect
    with pytest.raises(DataError) as err:
        read_image(path)
    assert str(err.value) == expect
    with pytest.raises(DataError, match="not a readable image"):  # no limit: it is decoded
        read_image(path, max_pixels=None)


def _over_limit_case(tiny, tmp_path):
    pipe, _, data, _ = tiny
    big = _write(tmp_path / "a_big.png", data.images[0])  # 32 x 32 = 1024 pixels
    small = _write(tmp_path / "b_small.png", cv2.resize(data.images[1], (20, 20)))  # 400
    out = tmp_path / "out"
    args = (str(big), str(small), "--category", data.categories[0], "--out", str(out),
            "--max-pixels", "500", "--no-figures")
    line = (f"{big}: 32 x 32 pixels (0.0 MP) is over the pixel limit; expected at most 500 "
            "pixels (0.0005 MP), set by --max-pixels")
    return pipe, args, line, out


def test_cli_refuses_an_image_over_max_pixels_in_one_line(tiny, tmp_path):
    from pph.tools.predict import DEFAULT_MAX_PIXELS

    assert DEFAULT_MAX_PIXELS == MAX_PIXELS
    pipe, args, line, out = _over_limit_case(tiny, tmp_path)
    stop = _cli(pipe, tmp_path, *args)
    assert stop.returncode == 2, stop.stderr
    assert stop.stderr.strip().splitlines() == [f"error: {line}"]
    assert not (out / "predictions.parquet").exists()
    bad = _cli(pipe, tmp_path, *args[:-3], "--max-pixels", "-1")
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [
        "error: --max-pixels: expected a pixel count >= 0 (0: no limit), got -1"
    ]


def test_cli_skips_an_image_over_max_pixels_and_goes_on(tiny, tmp_path):
    pipe, args, line, out = _over_limit_case(tiny, tmp_path)
    skip = _cli(pipe, tmp_path, *args, "--on-error", "skip")
    assert skip.returncode == 0, skip.stderr
    assert [ln for ln in skip.stderr.splitlines() if ln.strip()] == [f"skipped: {line}"]
    table = pq.read_table(out / "predictions.parquet").to_pydict()
    assert [Path(s).name for s in table["source"]] == ["b_small.png"]
    assert "(1 image, 1 skipped)" in skip.stdout


def _legend_texts(fig) -> list[str]:
    legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes)]
    return [t.get_text() for leg in legends if leg is not None for t in leg.get_texts()]


def test_the_figure_is_drawn_at_display_size_with_a_legend(tiny, tmp_path):
    import matplotlib.pyplot as plt

    from pipeline.report.prediction import FIGURE_SIZE, draw_figure, figure

    _, model, data, _ = tiny
    cat = data.categories[0]
    path = _write(tmp_path / "big.jpg", _photo(data.images[0], 1500, 2000))
    image = model.read(path)
    res = model.predict([image], cat, mc=2)
    fig = draw_figure(model, res, 0, image, str(path))
    texts = " | ".join(_legend_texts(fig))
    plt.close(fig)
    for needed in ("visible keypoint", "hidden keypoint", "hull plane edges", "uncertain",
                   "background", "3D keypoint", *model.hulls[cat].plane_names):
        assert needed in texts, (needed, texts)
    assert "(o hidden)" not in texts
    pic = figure(model, res, 0, image, str(path))
    assert pic.shape == (FIGURE_SIZE[1], FIGURE_SIZE[0], 3) and max(pic.shape) <= 1600
    small = figure(model, model.predict([data.images[0]], cat), 0, data.images[0])
    assert small.shape == pic.shape  # whatever the source's size


def test_cli_on_a_large_photo_writes_maps_on_the_reduced_grid(tiny, tmp_path):
    pipe, model, data, _ = tiny
    cat = data.categories[0]
    path = _write(tmp_path / "photo.jpg", _photo(data.images[0], 1500, 2000))
    out = tmp_path / "out"
    res = _cli(pipe, tmp_path, str(path), "--category", cat, "--out", str(out))
    assert res.returncode == 0, res.stderr
    table = pq.read_table(out / "predictions.parquet")
    meta = table.schema.metadata
    assert meta[b"pph.schema"] == b"image-predictions" and meta[b"pph.schema_version"] == b"2"
    row = table.to_pydict()
    assert row["map_scale"] == [8] and (row["width"], row["height"]) == ([2000], [1500])
    seg = cv2.imdecode(np.frombuffer(row["segmentation_png"][0], np.uint8), cv2.IMREAD_UNCHANGED)
    assert seg.shape == (188, 250)  # ceil(1500 / 8), ceil(2000 / 8)
    rec = json.loads((out / "photo.json").read_text())
    assert rec["map_scale"] == 8 and rec["width"] == 2000
    pic = cv2.imread(str(out / "photo.png"))
    assert pic.shape[:2] == (560, 1600)
    expect = model.predict([model.read(path)], cat).keypoints_2d[0]
    kz = model.hulls[cat].num_keypoints
    kp = np.asarray(row["keypoints_2d"][0]).reshape(kz, 2)
    np.testing.assert_allclose(kp, expect, atol=1e-3)
