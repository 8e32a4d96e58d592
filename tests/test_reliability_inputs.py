"""Bad input stops a stage with exit code 2 and exactly one line on stderr that names the
file or field and what was expected, never a traceback, and writes no output. Security:
checkpoints and YAML are loaded safely and nothing is fetched from the network.

Each case runs the real command (``python -m pph ...``) in a subprocess on inputs
derived from the session's tiny pipeline (``tests/conftest.py``).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pytest
import torch
import yaml
from defaults import committed_params
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats
from test_raster import assert_matches_reference, check_contract  # reference renderer
from test_search import slow_search  # reference search

from pipeline.data.parquet import read_table, write_table
from pipeline.data.png import encode_png
from pipeline.hulls import dump_hulls, load_hulls
from pipeline.ops.raster import render_planar_maps
from pipeline.pseudo.search import draw_noise, search_pseudo_targets
from pipeline.pseudo.store import read_artifact, write_part
from pipeline.pseudo.welch import welch_t_test

ROOT = Path(__file__).resolve().parents[1]


def assert_refused(res: subprocess.CompletedProcess, *needles: str, prefix: str = "error: "):
    """Exit 2, one stderr line starting with ``prefix`` and containing every needle."""
    assert res.returncode == 2, f"exit {res.returncode}:\n{res.stderr[-3000:]}"
    assert "Traceback" not in res.stderr, res.stderr[-3000:]
    lines = res.stderr.splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{res.stderr}"
    assert lines[0].startswith(prefix), lines[0]
    for needle in needles:
        assert needle in lines[0], f"{needle!r} not in {lines[0]!r}"
    return lines[0]


@pytest.fixture
def tiny(tiny_pipeline):
    return tiny_pipeline


def prepared(tiny) -> Path:
    return tiny.root / "data/prepared/train.parquet"


def rewrite_prepared(tiny, dest: Path, version: int = 1, drop: tuple[str, ...] = (),
                     **columns) -> Path:
    """A copy of the prepared train file with some columns replaced (metadata kept)."""
    table, extra = read_table(prepared(tiny), "prepared", 1)
    for name, values in columns.items():
        i = table.schema.get_field_index(name)
        table = table.set_column(i, name, pa.array(values, table.schema.field(name).type))
    write_table(dest, table.drop_columns(list(drop)), "prepared", version, extra)
    return dest


def rewrite_mc(tiny, dest: Path, edit) -> Path:
    """A copy of the r1 ``mc`` artifact with ``edit(columns)`` applied (via write_part)."""
    table, extra = read_artifact(tiny.root / "data/r1/mc", "mc")
    cols = table.to_pydict()
    edit(cols)
    dest.mkdir(parents=True)
    write_part(dest, "mc", cols, extra)
    return dest


def run_train(tiny, cwd: Path, data: Path, sets=()):
    return tiny.run("train", "-r", "r0", "--no-progress", "--data", str(data),
                    "--out", "model.pt", "--curve", "curve.csv", cwd=cwd,
                    sets=(*tiny.sets, *sets))


def run_filter(tiny, cwd: Path, mc: Path | None = None, data: Path | None = None,
               sets: tuple[str, ...] = ()):
    """``pph filter -r r1`` of the tiny pipeline, writing ``filtered`` and ``filter.json`` in
    ``cwd``; ``sets`` overrides after the tiny profile's."""
    return tiny.run("filter", "-r", "r1", "--no-progress",
                    "--mc", str(mc or tiny.root / "data/r1/mc"),
                    "--data", str(data or prepared(tiny)), "--out", "filtered",
                    "--metrics-out", "filter.json", cwd=cwd, sets=(*tiny.sets, *sets))


def run_search(tiny, cwd: Path, mc: Path):
    return tiny.run("search", "-r", "r1", "--no-progress", "--mc", str(mc),
                    "--labels", str(tiny.root / "data/r1/filtered"), "--data", str(prepared(tiny)),
                    "--out", "targets", "--metrics-out", "search.json", cwd=cwd)


def no_outputs(cwd: Path, *names: str) -> bool:
    return not any((cwd / n).exists() for n in names)


# ---------------------------------------------------------------------------------------------
# damaged Parquet files


def truncated(src: Path, dest: Path) -> Path:
    data = src.read_bytes()
    dest.write_bytes(data[: len(data) * 2 // 3])
    return dest


def scrambled(src: Path, dest: Path, seed: int) -> Path:
    """Random bytes over the middle third (magic and footer intact, pages broken)."""
    data = bytearray(src.read_bytes())
    lo, hi = len(data) // 3, 2 * len(data) // 3
    data[lo:hi] = np.random.default_rng(seed).bytes(hi - lo)
    dest.write_bytes(bytes(data))
    return dest


def test_train_refuses_a_truncated_parquet(tiny, tmp_path):
    bad = truncated(prepared(tiny), tmp_path / "train.parquet")
    assert_refused(run_train(tiny, tmp_path, bad), str(bad), "not a readable Parquet file",
                   "truncated or corrupted")
    assert no_outputs(tmp_path, "model.pt", "curve.csv")


def test_train_refuses_a_corrupted_parquet(tiny, tmp_path):
    bad = scrambled(prepared(tiny), tmp_path / "train.parquet", seed=0)
    assert_refused(run_train(tiny, tmp_path, bad), str(bad), "not a readable Parquet file")
    assert no_outputs(tmp_path, "model.pt", "curve.csv")


def test_filter_refuses_a_truncated_parquet(tiny, tmp_path):
    mc = tmp_path / "mc"
    mc.mkdir()
    bad = truncated(tiny.root / "data/r1/mc/part-00000.parquet", mc / "part-00000.parquet")
    assert_refused(run_filter(tiny, tmp_path, mc=mc), str(bad), "not a readable Parquet file")
    assert no_outputs(tmp_path, "filtered", "filter.json")


def test_filter_refuses_random_bytes(tiny, tmp_path):
    mc = tmp_path / "mc"
    mc.mkdir()
    bad = mc / "part-00000.parquet"
    bad.write_bytes(np.random.default_rng(1).bytes(20000))
    assert_refused(run_filter(tiny, tmp_path, mc=mc), str(bad), "not a readable Parquet file")
    assert no_outputs(tmp_path, "filtered", "filter.json")


def test_refuses_a_parquet_of_another_schema(tiny, tmp_path):
    mc = tmp_path / "mc"
    mc.mkdir()
    (mc / "part-00000.parquet").write_bytes(prepared(tiny).read_bytes())  # prepared as mc
    assert_refused(run_filter(tiny, tmp_path, mc=mc), "part-00000.parquet",
                   "field pph.schema: expected 'mc', got 'prepared'")


def run_show(tiny, cwd: Path, data: Path):
    return tiny.run("show", "--data", str(data), "--out", "samples.png", cwd=cwd)


def test_refuses_another_schema_version(tiny, tmp_path):
    bad = rewrite_prepared(tiny, tmp_path / "v2.parquet", version=2)
    assert_refused(run_show(tiny, tmp_path, bad), str(bad),
                   "field pph.schema_version: expected 1, got 2")


def test_refuses_a_missing_column(tiny, tmp_path):
    bad = rewrite_prepared(tiny, tmp_path / "nocol.parquet", drop=("segmentation_png",))
    assert_refused(run_show(tiny, tmp_path, bad), str(bad),
                   "column segmentation_png: missing")


# ---------------------------------------------------------------------------------------------
# non-finite predictions, empty and unbalanced label sets, parameters


def test_filter_refuses_nan_predictions(tiny, tmp_path):
    def edit(cols):
        cols["keypoints_2d"][3] = [float("nan")] * len(cols["keypoints_2d"][3])

    mc = rewrite_mc(tiny, tmp_path / "mc", edit)
    sid = read_artifact(mc, "mc")[0].column("sample_id")[3].as_py()
    assert_refused(run_filter(tiny, tmp_path, mc=mc), str(mc), f"row {sid}",
                   "field keypoints_2d: non-finite predictions")
    assert no_outputs(tmp_path, "filtered", "filter.json")


def test_search_refuses_infinite_predictions(tiny, tmp_path):
    def edit(cols):
        cols["keypoints_3d"][5][2] = float("inf")

    mc = rewrite_mc(tiny, tmp_path / "mc", edit)
    assert_refused(run_search(tiny, tmp_path, mc), str(mc),
                   "field keypoints_3d: non-finite predictions")
    assert no_outputs(tmp_path, "targets", "search.json")


def test_infer_refuses_an_empty_unlabeled_set(tiny, tmp_path):
    n = read_table(prepared(tiny), "prepared", 1)[0].num_rows
    data = rewrite_prepared(tiny, tmp_path / "all.parquet", is_labeled=[True] * n)
    res = tiny.run("infer", "-r", "r1", "--no-progress", "--model",
                   str(tiny.root / "models/r0/model.pt"), "--data", str(data), "--out", "mc",
                   cwd=tmp_path, sets=(*tiny.sets, "data.labeled_fraction=1.0"))
    assert_refused(res, str(data), "field is_labeled: no unlabeled sample")
    assert no_outputs(tmp_path, "mc")


def test_train_refuses_a_category_without_labeled_samples(tiny, tmp_path):
    table, _ = read_table(prepared(tiny), "prepared", 1)
    labeled = [lab and cat != "chair" for lab, cat in zip(
        table.column("is_labeled").to_pylist(), table.column("category").to_pylist(),
        strict=True)]
    data = rewrite_prepared(tiny, tmp_path / "nochair.parquet", is_labeled=labeled)
    assert_refused(run_train(tiny, tmp_path, data), str(data),
                   "category chair has no labeled sample")
    assert no_outputs(tmp_path, "model.pt", "curve.csv")


@pytest.mark.parametrize("fraction", ["0", "1.5"])
def test_prepare_refuses_a_labeled_fraction_outside_0_1(tiny, tmp_path, fraction):
    res = tiny.run("prepare", "--out", "prepared", cwd=tmp_path,
                   sets=(*tiny.sets, f"data.labeled_fraction={fraction}"))
    assert_refused(res, "data.labeled_fraction", "expected a value in (0, 1]",
                   f"got {float(fraction)}")
    assert no_outputs(tmp_path, "prepared")


def test_prepare_refuses_to_replace_a_directory_holding_other_files(tiny, tmp_path):
    out = tmp_path / "data"
    out.mkdir()
    (out / "notes.txt").write_text("mine")  # prepare swaps --out whole: it must not delete this
    res = tiny.run("prepare", "--out", str(out), cwd=tmp_path)
    assert_refused(res, str(out), "holds files other than train.parquet and test.parquet",
                   "notes.txt")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


@pytest.mark.parametrize(("override", "needles"), [
    ("train.epoch=3", ("unknown key train.epoch", "known:", "epochs")),
    ("train.epochs=abc", ("train.epochs", "expected int", "got 'abc'")),
    # values out of range stop as early, even in a stage that does not use them
    ("train.batch_size=0",
     ("--set train.batch_size=0: train.batch_size", "expected an integer >= 1", "got 0")),
    ("data.image_size=50", ("data.image_size", "a multiple of 16 in [16, 4096]", "got 50")),
    ("infer.n_dropout=1", ("infer.n_dropout", "expected an integer >= 2", "got 1")),
])
def test_refuses_unknown_and_mistyped_overrides(tiny, tmp_path, override, needles):
    # every stage validates the whole configuration; prepare is the quickest to start
    res = tiny.run("prepare", "--out", "x", cwd=tmp_path, sets=(*tiny.sets, override))
    assert_refused(res, *needles)
    assert no_outputs(tmp_path, "x")


def test_train_refuses_a_model_the_network_cannot_build(tiny, tmp_path):
    res = run_train(tiny, tmp_path, prepared(tiny), sets=("model.d_model=97",))
    assert_refused(res, "model.d_model = 97: expected even and divisible by n_heads")
    assert no_outputs(tmp_path, "model.pt", "curve.csv")


def test_refuses_an_unknown_key_in_a_params_file(tiny, tmp_path):
    params = tmp_path / "params.yaml"
    tree = yaml.safe_load(committed_params().read_text())
    tree["data"]["sead"] = 1  # a typo of data.seed
    params.write_text(yaml.safe_dump(tree))
    res = tiny.run("prepare", "--out", "x", cwd=tmp_path, params=params)
    assert_refused(res, str(params), "unknown key data.sead", "known:")


@pytest.mark.parametrize(("args", "line"), [
    (("--per-category", "0"), "error: --per-category: expected >= 1, got 0"),
    (("--per-category", "-1"), "error: --per-category: expected >= 1, got -1"),
    (("--scale", "0"), "error: --scale: expected an integer in [1, 16], got 0"),
    (("--scale", "100000"), "error: --scale: expected an integer in [1, 16], got 100000"),
])
def test_show_refuses_counts_and_scales_it_cannot_draw(tiny, tmp_path, args, line):
    """--per-category 0 used to write an empty figure, -1 and --scale 0 or 100000 to end in a
    numpy or OpenCV traceback (the last allocating 123 TB)."""
    res = tiny.run("show", "--data", str(prepared(tiny)), "--out", "s.png", *args, cwd=tmp_path)
    assert assert_refused(res) == line
    assert no_outputs(tmp_path, "s.png")


def test_show_gives_each_category_its_own_row(tiny, tmp_path):
    """More samples asked for than a category has: the grid is as wide as the largest
    category shown, one row per category (the next category no longer starts mid-row)."""
    table, extra = read_table(prepared(tiny), "prepared", 1)
    category = np.asarray(table.column("category").to_pylist())
    first = category == category[0]
    keep = np.flatnonzero(~first | (np.cumsum(first) <= 3))  # 3 of the first category, 8 of others
    data = tmp_path / "uneven.parquet"
    write_table(data, table.take(keep), "prepared", 1, extra)
    counts = np.unique(category[keep], return_counts=True)[1]
    assert counts.min() == 3 and counts.max() == 8
    res = tiny.run("show", "--data", str(data), "--out", "s.png", "--per-category", "1000",
                   "--scale", "1", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith(f"wrote s.png ({len(keep)} samples)")
    size, pad = 32, 2  # the tiny run's images, 2 px between tiles (report.figures.grid)
    image = cv2.imread(str(tmp_path / "s.png"))
    assert image.shape[:2] == (len(counts) * (size + pad) + pad, 2 * 8 * (size + pad) + pad)
    short_row = image[pad : pad + size, pad + 6 * (size + pad) :]  # after its 3 samples' tiles
    assert (short_row == 255).all()


# ---------------------------------------------------------------------------------------------
# hull files


def tvmonitor_hulls() -> dict:
    return yaml.safe_load(dump_hulls(load_hulls("synthetic").select(["tvmonitor"])))


def hulls_check(tiny, path: Path):
    return subprocess.run([sys.executable, "-m", "pph", "hulls", "check", str(path)],
                          cwd=path.parent, env=tiny.env, capture_output=True, text=True,
                          timeout=120)


def test_hulls_check_refuses_a_keypoint_in_no_plane(tiny, tmp_path):
    data = tvmonitor_hulls()
    planes = data["categories"]["tvmonitor"]["planes"]
    for name, poly in planes.items():
        planes[name] = [k for k in poly if k != "front_top_left"]
    path = tmp_path / "no_plane.yaml"
    path.write_text(yaml.safe_dump(data))
    assert_refused(hulls_check(tiny, path), str(path), "category tvmonitor",
                   "keypoint front_top_left lies in no plane", prefix="violation: ")


def test_hulls_check_refuses_crossing_planes(tiny, tmp_path):
    data = tvmonitor_hulls()  # 3D-checked against the built-in synthetic template
    data["categories"]["tvmonitor"]["planes"]["diagonal"] = [
        "back_bottom_left", "front_bottom_left", "front_top_right"]  # through the interior
    path = tmp_path / "crossing.yaml"
    path.write_text(yaml.safe_dump(data))
    res = hulls_check(tiny, path)
    assert_refused(res, "category tvmonitor", "planes diagonal and screen intersect",
                   "away from a shared edge", prefix="violation: ")
    assert "3D-checked: tvmonitor" in res.stdout


# ---------------------------------------------------------------------------------------------
# images


def _image_column(tiny, row: int, value) -> list:
    images = read_table(prepared(tiny), "prepared", 1)[0].column("image_png").to_pylist()
    images[row] = value
    return images


@pytest.mark.parametrize(("case", "value", "expected"), [
    ("unreadable", b"\x89PNG\r\n\x1a\n" + bytes(range(200)), "not a decodable PNG image"),
    ("wrong_size", encode_png(np.zeros((20, 24, 3), np.uint8)),
     "expected image size 32x32, got 24x20"),
    ("missing", None, "missing (null or empty); expected PNG bytes"),
])
def test_refuses_bad_images(tiny, tmp_path, case, value, expected):
    table, _ = read_table(prepared(tiny), "prepared", 1)
    sid = table.column("sample_id")[7].as_py()
    data = rewrite_prepared(tiny, tmp_path / f"{case}.parquet",
                            image_png=_image_column(tiny, 7, value))
    assert_refused(run_show(tiny, tmp_path, data), str(data), f"row {sid}: image_png", expected)
    assert no_outputs(tmp_path, "samples.png")


# ---------------------------------------------------------------------------------------------
# checkpoints


def run_evaluate(tiny, cwd: Path, model: Path, sets=()):
    return tiny.run("evaluate", "-r", "r0", "--no-progress", "--model", str(model),
                    "--train-data", str(prepared(tiny)),
                    "--test-data", str(tiny.root / "data/prepared/test.parquet"),
                    "--metrics-out", "metrics.json", "--detail-out", "per_category.json",
                    "--predictions-out", "predictions.parquet", cwd=cwd, sets=(*tiny.sets, *sets))


def test_evaluate_refuses_a_checkpoint_of_another_model_configuration(tiny, tmp_path):
    model = tiny.root / "models/r0/model.pt"
    assert_refused(run_evaluate(tiny, tmp_path, model, sets=("model.d_model=64",)), str(model),
                   "field model_args.d_model: checkpoint has 96",
                   "the configuration expects 64")
    assert no_outputs(tmp_path, "metrics.json", "per_category.json", "predictions.parquet")


class _Payload:
    """Unpickling this creates a marker file: proof that arbitrary code ran."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_checkpoint_with_a_pickled_object_is_refused(tiny, tmp_path):
    marker = tmp_path / "code-ran"
    evil = tmp_path / "evil.pt"
    good = torch.load(tiny.root / "models/r0/model.pt", weights_only=True)
    torch.save({**good, "extra": _Payload(marker)}, evil)
    assert_refused(run_evaluate(tiny, tmp_path, evil), str(evil), "refused",
                   "pickled objects other than tensors", "GLOBAL")
    assert not marker.exists()


# ---------------------------------------------------------------------------------------------
# YAML, network, parsers


@pytest.mark.parametrize("kind", ["params", "hulls"])
def test_yaml_python_tags_are_refused(tiny, tmp_path, kind):
    marker = tmp_path / "code-ran"
    path = tmp_path / f"{kind}.yaml"
    path.write_text(f"categories: !!python/object/apply:builtins.open ['{marker}', 'w']\n"
                    if kind == "hulls" else
                    f"data: !!python/object/apply:builtins.open ['{marker}', 'w']\n")
    if kind == "params":
        res = tiny.run("prepare", "--out", "x", cwd=tmp_path, params=path, sets=())
        assert_refused(res, str(path), "line 1", "python/object/apply:builtins.open",
                       "is not allowed")
    else:
        assert_refused(hulls_check(tiny, path), str(path), "not valid YAML",
                       "python/object/apply:builtins.open", prefix="violation: ")
    assert not marker.exists()


def test_prepare_and_train_run_with_the_network_blocked(tiny):
    logged = tiny.offline_log.read_text().splitlines()
    for stage in ("prepare", "train", "infer", "filter", "search"):
        assert f"-m pph {stage}" in logged  # the fixture's stages ran under the block
    probe = subprocess.run(
        [sys.executable, "-c", "import urllib.request; urllib.request.urlopen("
         "'http://example.com', timeout=5)"],
        env=tiny.env, capture_output=True, text=True, timeout=60)
    assert probe.returncode != 0 and "network access blocked" in probe.stderr


UNSAFE = {
    r"yaml\.(unsafe_load|full_load)\(|yaml\.load\((?![^)]*Loader=_UniqueKeyLoader)": "YAML",
    r"\bpickle\.loads?\(|allow_pickle\s*=\s*True": "pickle",
    r"torch\.load\((?![^)]*weights_only=True)": "torch.load",
    r"(?<![.\w])(eval|exec)\(": "eval/exec",
}


def test_loaders_use_safe_parsers():
    from pipeline.hulls import io as hull_io

    assert issubclass(hull_io._UniqueKeyLoader, yaml.SafeLoader)
    found = []
    for path in sorted(p for d in ("pipeline", "pph", "stages") for p in (ROOT / d).rglob("*.py")):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            for pattern, what in UNSAFE.items():
                if re.search(pattern, line):
                    found.append(f"{path.relative_to(ROOT)}:{n}: {what}: {line.strip()}")
    assert found == []


# ---------------------------------------------------------------------------------------------
# property-based: odd inputs to the numeric kernels, beyond tests/test_{raster,welch,search}.py
# (those cover degenerate, huge, off-image and non-finite vertices, n = 2 and extreme values in
# the Welch test, and no/all-certain labels on the cube in the search). Added here: explicitly
# self-intersecting polygons at every scale, constant and very large Welch samples, and the
# search on random plane structures with padding and a class offset.


@st.composite
def self_intersecting_planes(draw):
    """Star polygons {n/k} and bow-ties, tiny to huge, on or off a 12 x 12 image."""
    size = 12
    n_planes = draw(st.integers(1, 2))
    scale = draw(st.sampled_from([0.4, 3.0, 7.0, 40.0, 1e4, 1e7]))
    polys = []
    for _ in range(n_planes):
        kind = draw(st.sampled_from(["star", "bowtie"]))
        if kind == "star":
            n = draw(st.sampled_from([5, 7, 8, 9]))
            k = draw(st.sampled_from([j for j in range(2, (n + 1) // 2) if np.gcd(n, j) == 1]))
            order = (np.arange(n) * k) % n
            angle = 2 * np.pi * order / n + draw(st.floats(0, 2 * np.pi))
            pts = np.column_stack([np.cos(angle), np.sin(angle)])
        else:
            pts = np.array([[-1.0, -1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, 1.0]])
        centre = np.array([draw(st.floats(-1.5 * size, 2.5 * size)),
                           draw(st.floats(-1.5 * size, 2.5 * size))])
        polys.append(centre + scale * pts)
    n_kp = sum(len(p) for p in polys)
    max_v = max(len(p) for p in polys)
    vertices = np.concatenate(polys)[None]  # (1, K, 2)
    tilt = draw(st.sampled_from([0.0, 0.01, 1.0]))
    depths = 5.0 + tilt * vertices[0, :, 0] / max(scale, 1.0) + np.arange(n_kp) * 0.0
    planes = np.full((n_planes, max_v), -1)
    start = 0
    for p, poly in enumerate(polys):
        planes[p, :len(poly)] = np.arange(start, start + len(poly))
        start += len(poly)
    return vertices, depths[None], planes, size


@settings(max_examples=30, deadline=None)
@given(self_intersecting_planes())
def test_property_rasteriser_self_intersecting_polygons(case):
    vertices, depths, planes, size = case
    out = render_planar_maps(vertices, depths, planes, size, size)
    check_contract(out, 1, len(planes), size, size)
    assert_matches_reference(out, vertices, depths, planes, size, size)


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 3000), st.floats(-1e12, 1e12), st.integers(2, 3000),
       st.one_of(st.none(), st.floats(-1e12, 1e12)), st.integers(0, 2**32 - 1))
@pytest.mark.filterwarnings("ignore:Precision loss occurred:RuntimeWarning")  # scipy's
def test_property_welch_constant_samples(n_a, c_a, n_b, c_b, seed):
    a = np.full(n_a, c_a)
    b = (np.full(n_b, c_b) if c_b is not None else
         np.random.default_rng(seed).normal(0.0, 1.0, n_b) * max(1.0, abs(c_a)) + c_a)
    t, p = welch_t_test(a, b)
    assert t.shape == p.shape == () and 0.0 <= p <= 1.0 and not np.isnan(t)
    if c_b is not None:  # both variances zero: the documented choice
        if c_a == c_b:
            assert t == 0.0 and p == 1.0
        else:
            assert np.isinf(t) and np.sign(t) == np.sign(c_a - c_b) and p == 0.0
    else:  # one zero variance: the ordinary formulas, df = n_b - 1
        t_ref, p_ref = stats.ttest_ind(a, b, equal_var=False)
        assert abs(p - p_ref) <= 1e-9
        assert abs(t - t_ref) <= 1e-7 * abs(t_ref) + 1e-9


@settings(max_examples=25, deadline=None)
@given(st.integers(500, 20000), st.integers(500, 20000),
       st.floats(-1e6, 1e6), st.sampled_from([1e-3, 1.0, 1e3, 1e6]),
       st.floats(-3.0, 3.0), st.integers(0, 2**32 - 1))
def test_property_welch_huge_samples_match_scipy(n_a, n_b, loc, scale, shift, seed):
    rng = np.random.default_rng(seed)
    a = loc + scale * rng.normal(0.0, 1.0, (n_a, 3))
    b = loc + scale * (shift / np.sqrt(min(n_a, n_b)) + rng.normal(0.0, 2.0, (n_b, 3)))
    t, p = welch_t_test(a, b)
    # the test is shift-invariant; scipy's plain means lose digits to a large |loc| / scale
    t_ref, p_ref = stats.ttest_ind(a - loc, b - loc, equal_var=False)
    assert t.shape == p.shape == (3,)
    np.testing.assert_allclose(p, p_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(t, t_ref, rtol=1e-7, atol=1e-9)


@st.composite
def search_inputs(draw):
    """Random (padded) plane structures, a class offset and none/all/some certain labels."""
    n_batch = draw(st.integers(1, 2))
    n_kp = draw(st.integers(3, 9))
    n_planes = draw(st.integers(1, 5))
    max_v = draw(st.integers(3, 6))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    planes = np.full((n_planes, max_v), -1)
    for p in range(n_planes):
        n = int(rng.integers(3, min(max_v, n_kp) + 1))
        planes[p, :n] = rng.choice(n_kp, n, replace=False)
    kp = rng.uniform(-8, 72, (n_batch, n_kp, 2))
    depths = rng.normal(0, 1, (n_batch, n_kp))
    offset = draw(st.sampled_from([0, 4]))
    labels = rng.integers(0, offset + n_planes + 2, (n_batch, 64, 64)).astype(np.uint8)
    mode = draw(st.sampled_from(["none_certain", "all_certain", "mixed"]))
    if mode == "none_certain":
        labels[:] = 255
    elif mode == "mixed":
        labels[rng.random(labels.shape) < 0.5] = 255
    noise = draw_noise(rng, n_batch, draw(st.integers(0, 3)), n_kp, draw(st.sampled_from(
        [0.0, 1.0, 4.0])))
    return kp, depths, labels, planes, offset, noise, mode


@settings(max_examples=30, deadline=None)
@given(search_inputs())
def test_property_search_random_planes_match_reference(case):
    kp, depths, labels, planes, offset, noise, mode = case
    res = search_pseudo_targets(kp, depths, labels, planes, offset,
                                n_candidates=noise.shape[1], noise=noise)
    n_batch, n_kp, _ = kp.shape
    for name, dtype in [("targets", np.float32), ("chosen_plane", np.int16),
                        ("chosen_candidate", np.int16), ("iou", np.float32), ("moved", np.bool_)]:
        value = getattr(res, name)
        assert value.dtype == dtype, name
        assert value.shape == ((n_batch, n_kp, 2) if name == "targets" else (n_batch, n_kp))
    assert np.isfinite(res.targets).all()
    targets, plane, cand, iou = slow_search(kp, depths, labels, planes, offset, noise)
    np.testing.assert_array_equal(res.chosen_plane, plane)
    np.testing.assert_array_equal(res.chosen_candidate, cand)
    np.testing.assert_array_equal(res.iou, iou)
    np.testing.assert_array_equal(res.targets, targets)
    if mode == "none_certain":
        assert (res.chosen_plane == -1).all() and not res.moved.any()
        np.testing.assert_array_equal(res.targets, kp.astype(np.float32))


def test_search_counts_the_class_just_below_the_offset_as_certain():
    """Regression (found by the property test above): a certain label equal to
    ``class_offset - 1`` (another category's class) was counted as uncertain."""
    kp = np.array([[[8.0, 8.0], [56.0, 8.0], [56.0, 56.0], [8.0, 56.0]]])
    planes = np.array([[0, 1, 2, 3]])
    labels = np.full((1, 64, 64), 3, np.uint8)  # class_offset 4: foreign, certain
    labels[0, 20:40, 20:40] = 5  # the plane's class
    res = search_pseudo_targets(kp, np.ones((1, 4)), labels, planes, 4, n_candidates=0)
    inside = 48 * 48  # pixels the square covers: all certain, 400 of them its class
    np.testing.assert_allclose(res.iou, np.full((1, 4), 400 / inside, np.float32))
    _, _, _, slow_iou = slow_search(kp, np.ones((1, 4)), labels, planes, 4, np.zeros((1, 0, 4, 2)))
    np.testing.assert_array_equal(res.iou, slow_iou)


def test_stages_refuse_artifacts_of_another_data_preparation(tiny, tmp_path):
    """Data prepared with another setting of the generator (a sweep over data.synth): the same
    sample ids and labeled subset, other images. An mc artifact of the tiny pipeline's data
    must not pass for this data's (filter), nor its filtered labels and targets (search,
    train). (Another data.seed draws another labeled subset: the ids tell that apart.)"""
    res = tiny.run("prepare", "--out", "prepared", cwd=tmp_path,
                   sets=(*tiny.sets, "data.synth.colour_jitter=0.2"))
    assert res.returncode == 0, res.stderr[-3000:]
    other = tmp_path / "prepared/train.parquet"
    ids = [read_table(p, "prepared", 1)[0].select(["sample_id", "is_labeled"]).to_pylist()
           for p in (prepared(tiny), other)]
    assert ids[0] == ids[1]  # what made the mix-up silent before rows carried image digests
    mc = tiny.root / "data/r1/mc"
    assert_refused(run_filter(tiny, tmp_path, data=other), str(mc), "field image_digest",
                   "samples were made from other images than the prepared data given")
    assert no_outputs(tmp_path, "filtered", "filter.json")
    res = tiny.run("search", "-r", "r1", "--no-progress", "--mc", str(mc),
                   "--labels", str(tiny.root / "data/r1/filtered"), "--data", str(other),
                   "--out", "targets", "--metrics-out", "search.json", cwd=tmp_path)
    assert_refused(res, str(mc), "field image_digest")
    assert no_outputs(tmp_path, "targets", "search.json")
    data_r1 = tiny.root / "data/r1"
    res = tiny.run("train", "-r", "r1", "--no-progress", "--data", str(other),
                   "--labels", str(data_r1 / "filtered"), "--targets", str(data_r1 / "targets"),
                   "--out", "model.pt", "--curve", "curve.csv", cwd=tmp_path)
    assert_refused(res, str(data_r1 / "filtered"), "field image_digest")
    assert no_outputs(tmp_path, "model.pt", "curve.csv")
