"""PASCAL3D+ as a dataset: hull sets, the C3DPO-format loader, the prepare stage and C3DPO
evaluation parity, on small fixtures in exactly C3DPO's format (tests/fixtures_pascal3d.py)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from itertools import combinations
from pathlib import Path

import fixtures_pascal3d as F
import numpy as np
import pytest
from defaults import committed_params

from pipeline.data.pascal3d import (
    c3dpo_box_visibility,
    frame_offsets,
    pascal3d_records,
    scan_pascal3d,
    segmentation_from_keypoints,
)
from pipeline.data.prepared import load_prepared, write_prepared
from pipeline.data.split import choose_labeled
from pipeline.errors import DataError
from pipeline.eval.evaluation import evaluate
from pipeline.hulls import CategoryHull, check_hulls, load_hulls
from pipeline.hulls.templates import write_templates
from pipeline.ops.crop import CropWindow, crop_image, crop_window

ROOT = Path(__file__).resolve().parents[1]
HULL_SETS = ("pascal3d", "pascal3d-fine")
CLASSES = ("car", "chair", "diningtable")
SIZE = 64


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pph", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def hulls():
    return load_hulls("pascal3d")


@pytest.fixture(scope="module")
def hulls3(hulls):
    return hulls.select(list(CLASSES))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, hulls):
    return F.small_dataset(tmp_path_factory.mktemp("p3d"), hulls)


@pytest.fixture(scope="module")
def train_records(dataset, hulls3):
    return pascal3d_records(hulls3, dataset.train_json, dataset.image_root, "train", SIZE,
                            labeled_fraction=0.5, seed=3, progress=False)


# ---------------------------------------------------------------------------------------------
# hull sets


@pytest.mark.parametrize("name", HULL_SETS)
def test_hull_sets_follow_the_reference_keypoints(name):
    h = load_hulls(name)
    assert [c for c, _ in F.P3D_LAYOUT] == list(h.category_names)  # C3DPO's class order
    for cname, n in F.P3D_LAYOUT:
        assert h[cname].keypoints == F.P3D_KEYPOINTS[cname]
        assert h[cname].num_keypoints == n
        assert list(h[cname].keypoints) == sorted(h[cname].keypoints)
    assert h.num_keypoints == F.N_GLOBAL == 124


def test_fine_hulls_differ_only_in_the_ablated_classes():
    base, fine = load_hulls("pascal3d"), load_hulls("pascal3d-fine")
    changed = {c for c in base.category_names if base[c].planes != fine[c].planes}
    assert changed == {"aeroplane", "bicycle"}
    assert fine["aeroplane"].num_planes == base["aeroplane"].num_planes + 1
    assert fine["bicycle"].num_planes == base["bicycle"].num_planes + 4
    # The split planes cover exactly the vertices of the planes they replace.
    fa, fb = fine["aeroplane"].planes, fine["bicycle"].planes
    assert set(fa["body_front"]) | set(fa["body_back"]) == set(base["aeroplane"].planes["body"])
    for side in ("left", "right"):
        parts = [fb[f"{side}_{p}"] for p in ("rear", "frame", "fork")]
        assert set().union(*parts) == set(base["bicycle"].planes[side])


@pytest.mark.parametrize("name", HULL_SETS)
def test_hulls_pass_the_3d_checks_against_the_templates(name):
    h = load_hulls(name)
    report = check_hulls(h, F.templates_for(h))
    assert report.ok, report.violations
    assert report.checked == list(h.category_names) and not report.unchecked


def test_the_checker_sees_coplanar_table_tops(hulls):
    """Why the template lifts the round top: coplanar round and rectangular tops intersect."""
    kp = hulls["diningtable"].keypoints
    t = F.template("diningtable", kp)
    t[[kp.index(k) for k in F.TABLE_ROUND], 1] = t[kp.index("top_lower_left"), 1]
    report = check_hulls(hulls.select(["diningtable"]), {"diningtable": t})
    assert any("top and round_top" in v for v in report.violations)


def test_cli_hulls_check_with_templates(tmp_path):
    """``pph hulls check FILE --templates JSON`` and ``pph hulls check`` (the ``pph hulls``
    sub-app, invoked in-process: a fresh ``pph`` process spends seconds importing torch)."""
    from typer.testing import CliRunner

    from pph.tools.hulls import app

    runner = CliRunner()
    h = load_hulls("pascal3d")  # the fine set shares the templates (same keypoints)
    temps = tmp_path / "templates.json"
    write_templates(temps, h, F.templates_for(h))
    res = runner.invoke(app, ["check", str(ROOT / "pipeline/hulls/builtin/pascal3d.yaml"),
                              "--templates", str(temps)])
    assert res.exit_code == 0, res.output
    assert f"3D-checked: {', '.join(h.category_names)}" in res.output
    res = runner.invoke(app, ["check"])  # every built-in set
    assert res.exit_code == 0, res.output
    assert "pascal3d:" in res.output and "pascal3d-fine:" in res.output


# ---------------------------------------------------------------------------------------------
# crop geometry


def test_crop_window_maps_keypoints_both_ways():
    w = crop_window(np.array([10.0, 20.0, 50.0, 30.0]), 1.1, 64)
    assert w.side == 55 and (w.x0, w.y0) == (8, 8)  # centre (35, 35), side round(55)
    pts = np.array([[8.0, 8.0], [62.0, 62.0], [35.0, 35.0]])
    net = w.to_network(pts)
    np.testing.assert_allclose(net[0], 0.5 * 64 / 55 - 0.5)  # centre of the first crop pixel
    np.testing.assert_allclose(w.to_source(net), pts)
    np.testing.assert_allclose(net[2], (35 - 8 + 0.5) * 64 / 55 - 0.5)


def test_crop_at_unit_scale_copies_pixels_and_pads_with_zeros():
    image = F.coordinate_image(50, 70)
    window = CropWindow(x0=-3, y0=40, side=16, size=16)  # leaves the image left and bottom
    out = crop_image(image, window)
    for r in range(16):
        for c in range(16):
            u, v = window.x0 + c, window.y0 + r
            expect = image[v, u] if 0 <= u < 70 and 0 <= v < 50 else 0
            np.testing.assert_array_equal(out[r, c], expect)


@pytest.mark.parametrize("side", [170, 40])  # shrink (area) and enlarge (bilinear)
def test_resized_crop_keeps_a_marker_at_its_transformed_position(side):
    image = np.zeros((300, 300, 3), np.uint8)
    point = np.array([141.3, 118.7])
    window = CropWindow(x0=int(point[0]) - side // 2, y0=int(point[1]) - side // 3, side=side,
                        size=64)
    radius = 0.12 * side
    yy, xx = np.mgrid[0:300, 0:300]
    image[(xx - point[0]) ** 2 + (yy - point[1]) ** 2 <= radius**2] = 255
    out = crop_image(image, window)[..., 0].astype(np.float64)
    v, u = np.mgrid[0:64, 0:64]
    centroid = np.array([(out * u).sum(), (out * v).sum()]) / out.sum()
    np.testing.assert_allclose(centroid, window.to_network(point), atol=0.15)


def test_c3dpo_box_visibility_matches_its_rule():
    bbox = np.array([100.0, 50.0, 40.0, 20.0])  # C3DPO: x in [96, 144], y in [48, 72]
    pts = np.array([[96.0, 60], [95.9, 60], [144.0, 72.0], [144.1, 60], [120, 47.9], [120, 48]])
    np.testing.assert_array_equal(c3dpo_box_visibility(pts, bbox, 1.1),
                                  [True, False, True, False, False, True])


# ---------------------------------------------------------------------------------------------
# the loader


def _window(entry: dict, size: int = SIZE, enlarge: float = 1.1) -> tuple[float, float, float]:
    """x0, y0, scale from the documented formula, computed independently of the module."""
    x, y, w, h = entry["p3d_info"]["bbox"]
    side = math.floor(enlarge * max(w, h) + 0.5)
    return (math.floor(x + w / 2 - side / 2 + 0.5), math.floor(y + h / 2 - side / 2 + 0.5),
            side / size)


def _local(entry: dict, category: str, field: str) -> np.ndarray:
    return np.asarray(entry[field], np.float64)[..., F.global_slice(category)]


def test_records_per_class_in_hull_order(dataset, train_records, hulls3):
    assert [r.category for r in train_records] == list(CLASSES)  # the boat is left out
    for r in train_records:
        idx = [i for i, e in enumerate(dataset.train)
               if e["p3d_info"]["p3d_class"] == r.category]
        n, k = len(idx), hulls3[r.category].num_keypoints
        assert r.sample_ids == [f"train/{r.category}/{i:06d}" for i in idx]
        assert r.split == "train"
        assert r.images.shape == (n, SIZE, SIZE, 3) and r.images.dtype == np.uint8
        assert r.keypoints_2d.shape == (n, k, 2) and r.keypoints_3d.shape == (n, k, 3)
        assert r.visibility.shape == r.defined.shape == (n, k)
        assert r.segmentation.shape == (n, SIZE, SIZE) and r.segmentation.dtype == np.uint8
        np.testing.assert_array_equal(r.is_labeled, choose_labeled(n, 0.5, 3, r.category))
        np.testing.assert_allclose(r.pixel_scale,
                                   [_window(dataset.train[i])[2] for i in idx], rtol=1e-6)


def test_keypoints_are_transformed_into_network_pixels(dataset, train_records):
    for r in train_records:
        entries = [e for e in dataset.train if e["p3d_info"]["p3d_class"] == r.category]
        for row, e in enumerate(entries):
            x0, y0, s = _window(e)
            defined = _local(e, r.category, "kp_defined").astype(bool)
            kp2 = _local(e, r.category, "kp_loc").T
            kp3 = _local(e, r.category, "kp_loc_3d").T
            exp2 = (kp2 - (x0, y0) + 0.5) / s - 0.5
            exp3 = np.concatenate([(kp3[:, :2] - (x0, y0) + 0.5) / s - 0.5, kp3[:, 2:] / s], 1)
            np.testing.assert_array_equal(r.defined[row], defined)
            np.testing.assert_allclose(r.keypoints_2d[row][defined], exp2[defined], atol=1e-4)
            np.testing.assert_allclose(r.keypoints_3d[row][defined], exp3[defined], atol=1e-4)
            assert not r.keypoints_2d[row][~defined].any()  # undefined: zeros
            # Differences times pixel_scale are source-pixel differences, depth included.
            d_net = (r.keypoints_3d[row][defined][1:] - r.keypoints_3d[row][defined][:1]) * s
            np.testing.assert_allclose(d_net, kp3[defined][1:] - kp3[defined][:1], atol=1e-3)


def test_diningtable_defined_masks_select_round_or_rectangular(train_records, hulls3):
    table = train_records[2]
    kp = hulls3["diningtable"].keypoints
    np.testing.assert_array_equal(table.defined, [F.table_defined(kp, False),
                                                  F.table_defined(kp, True),
                                                  F.table_defined(kp, False)])
    # Planes with undefined vertices are not drawn: the rectangular table has no round top,
    # the round table none of the rectangular planes.
    off = hulls3.class_offset("diningtable")
    names = hulls3["diningtable"].plane_names
    round_class = off + 1 + names.index("round_top")
    assert round_class not in table.segmentation[0] and round_class not in table.segmentation[2]
    assert set(np.unique(table.segmentation[1])) <= {0, round_class, 255}


def test_visibility_follows_kp_vis_and_c3dpo_box(tmp_path, hulls3):
    cat = hulls3["car"]
    kp3 = F.project(F.template("car", cat.keypoints), 0.6, 0.3, 20.0, (80.0, 60.0))
    vis = np.ones(12, bool)
    vis[cat.keypoint_index("right_back_wheel")] = False
    far = cat.keypoint_index("left_front_light")
    lo, hi = kp3[:, :2].min(0), kp3[:, :2].max(0)
    bbox = [*lo.tolist(), *(hi - lo).tolist()]
    kp3[far, 0] = hi[0] + 0.12 * (hi - lo)[0]  # beyond C3DPO's 10 % margin, still visible
    F.write_image(tmp_path / "im", "a.png", F.coordinate_image(120, 160))
    js = F.write_json(tmp_path / "v.json", [F.make_entry("car", kp3, vis, "a.png", bbox=bbox)])
    (r,) = pascal3d_records(hulls3, js, tmp_path / "im", "test", SIZE, progress=False)
    expect = vis.copy()
    expect[far] = False
    np.testing.assert_array_equal(r.visibility[0], expect)
    assert r.is_labeled.all()  # labeled_fraction None: the test split is all labeled


def test_class_slices_are_read_from_class_mask(tmp_path, hulls3):
    """The loader follows class_mask, wherever a class's keypoints sit in the 124-vector."""
    cat = hulls3["chair"]
    kp3 = F.project(F.template("chair", cat.keypoints), 0.5, 0.3, 80.0, (70.0, 60.0))
    entry = F.make_entry("chair", kp3, np.ones(10, bool), "a.png")
    sl = F.global_slice("chair")
    source = np.r_[sl, 0 : sl.start, sl.stop : 124]  # chair's keypoints move to indices 0..9
    moved = {k: (np.asarray(entry[k])[..., source]).tolist()
             for k in ("kp_loc", "kp_vis", "kp_loc_3d", "class_mask", "kp_defined")}
    assert np.flatnonzero(moved["class_mask"]).tolist() == list(range(10))
    F.write_image(tmp_path / "im", "a.png", F.coordinate_image(120, 140))
    a = F.write_json(tmp_path / "a.json", [entry])
    b = F.write_json(tmp_path / "b.json", [{**entry, **moved}])
    (ra,) = pascal3d_records(hulls3, a, tmp_path / "im", "test", SIZE, progress=False)
    (rb,) = pascal3d_records(hulls3, b, tmp_path / "im", "test", SIZE, progress=False)
    np.testing.assert_array_equal(ra.keypoints_2d, rb.keypoints_2d)
    np.testing.assert_array_equal(ra.segmentation, rb.segmentation)


def test_image_is_the_crop_of_the_source(tmp_path, hulls3):
    cat = hulls3["car"]
    kp3 = F.project(F.template("car", cat.keypoints), 0.6, 0.3, 12.0, (30.0, 60.0))
    bbox = [0.0, 35.0, 58.2, 40.0]  # side round(64.02) = 64 = image size: unit scale
    F.write_image(tmp_path / "im", "c.png", F.coordinate_image(120, 160))
    js = F.write_json(tmp_path / "c.json",
                      [F.make_entry("car", kp3, np.ones(12, bool), "c.png", bbox=bbox)])
    (r,) = pascal3d_records(hulls3, js, tmp_path / "im", "test", SIZE, progress=False)
    x0, y0, s = _window({"p3d_info": {"bbox": bbox}})
    assert s == 1.0 and x0 < 0
    expect = crop_image(F.coordinate_image(120, 160), CropWindow(x0, y0, 64, 64))
    np.testing.assert_array_equal(r.images[0], expect)
    assert not r.images[0][:, : -x0].any()  # zero padding left of the image
    assert (r.images[0][:, -x0:, 2] == 200).all()


# ---------------------------------------------------------------------------------------------
# ground-truth segmentation


def _toy_hull() -> CategoryHull:
    """Four squares on a 20 x 20 grid: A and B side by side, C overlapping A, D far away."""
    names = ("a0", "a1", "a2", "a3", "b1", "b2", "c0", "c1", "c2", "c3", "d0", "d1", "d2", "d3")
    planes = {"A": ("a0", "a1", "a2", "a3"), "B": ("a1", "b1", "b2", "a2"),
              "C": ("c0", "c1", "c2", "c3"), "D": ("d0", "d1", "d2", "d3")}
    return CategoryHull("toy", names, planes)


TOY_XY = np.array([[2, 2], [8, 2], [8, 8], [2, 8], [14, 2], [14, 8],  # A: [2, 8)^2, B: x [8, 14)
                   [5, 5], [11, 5], [11, 11], [5, 11],  # C: [5, 11)^2
                   [15, 12], [19, 12], [19, 18], [15, 18]], float)  # D: x [15, 19), y [12, 18)


def _toy_labels(seen, truncated=None, defined=None, inside=None, offset=10):
    cat = _toy_hull()
    k = cat.num_keypoints
    defined = np.ones(k, bool) if defined is None else defined
    truncated = np.zeros(k, bool) if truncated is None else truncated
    inside = np.ones((20, 20), bool) if inside is None else inside
    return segmentation_from_keypoints(cat, offset, TOY_XY, defined, np.asarray(seen),
                                       truncated, inside)


def _square(x0, x1, y0, y1):
    m = np.zeros((20, 20), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_segmentation_rule_on_hand_made_planes():
    A, B, C, D = _square(2, 8, 2, 8), _square(8, 14, 2, 8), _square(5, 11, 5, 11), \
        _square(15, 19, 12, 18)
    cls = {"A": 11, "B": 12, "C": 13, "D": 14}  # offset 10: local plane p -> 10 + p + 1
    # All seen: A, B, C, D visible; A and C overlap -> ignore there; B and C overlap too.
    lab = _toy_labels(np.ones(14, bool))
    np.testing.assert_array_equal(lab[A & ~C], cls["A"])
    np.testing.assert_array_equal(lab[A & C], 255)
    np.testing.assert_array_equal(lab[B & C], 255)
    np.testing.assert_array_equal(lab[C & ~A & ~B], cls["C"])
    np.testing.assert_array_equal(lab[D], cls["D"])
    np.testing.assert_array_equal(lab[~(A | B | C | D)], 0)
    # c2 occluded: C is drawn but not visible -> A alone is A, C alone is ignore.
    seen = np.ones(14, bool)
    seen[8] = False
    lab = _toy_labels(seen)
    np.testing.assert_array_equal(lab[A], cls["A"])
    np.testing.assert_array_equal(lab[C & ~A & ~B], 255)
    # c2 truncated instead (outside the crop): C stays visible.
    truncated = np.zeros(14, bool)
    truncated[8] = True
    lab = _toy_labels(seen, truncated=truncated)
    np.testing.assert_array_equal(lab[C & ~A & ~B], cls["C"])
    # A plane whose vertices are all truncated has no evidence: not visible.
    trunc_d = np.zeros(14, bool)
    trunc_d[10:] = True
    seen_d = np.ones(14, bool)
    seen_d[10:] = False
    np.testing.assert_array_equal(_toy_labels(seen_d, truncated=trunc_d)[D], 255)
    # d0 undefined: D does not exist for the sample -> background, not ignore.
    defined = np.ones(14, bool)
    defined[10] = False
    np.testing.assert_array_equal(_toy_labels(np.ones(14, bool), defined=defined)[D], 0)
    # Zero padding (outside the source image) under a visible plane -> ignore.
    inside = np.ones((20, 20), bool)
    inside[:, 16:] = False
    lab = _toy_labels(np.ones(14, bool), inside=inside)
    np.testing.assert_array_equal(lab[D & ~inside], 255)
    np.testing.assert_array_equal(lab[D & inside], cls["D"])


def test_car_from_the_front_left_labels_left_front_roof(tmp_path, hulls3):
    cat = hulls3["car"]
    kp3 = F.project(F.template("car", cat.keypoints), 0.7, 0.35, 22.0, (80.0, 60.0))
    hidden = ("right_back_trunk", "right_back_wheel", "right_front_wheel")
    vis = np.array([k not in hidden for k in cat.keypoints])
    F.write_image(tmp_path / "im", "a.png", F.coordinate_image(120, 160))
    js = F.write_json(tmp_path / "a.json", [F.make_entry("car", kp3, vis, "a.png")])
    (r,) = pascal3d_records(hulls3, js, tmp_path / "im", "test", SIZE, progress=False)
    cls = {p: hulls3.class_offset("car") + 1 + i for i, p in enumerate(cat.plane_names)}
    present = set(np.unique(r.segmentation[0]).tolist())
    assert {cls["left"], cls["front"], cls["roof"], 0} <= present
    assert cls["right"] not in present and cls["back"] not in present


def test_segmentation_never_reads_kp_loc_3d(tmp_path, dataset, hulls3):
    scrambled = json.loads(dataset.train_json.read_text())
    rng = np.random.default_rng(0)
    for e in scrambled["data"]:  # any depth, x-y moved within the frame check's tolerance
        xy = np.asarray(e["kp_loc"]) + rng.normal(0, 2.0, (2, 124))
        e["kp_loc_3d"] = np.concatenate([xy, rng.normal(0, 500, (1, 124))]).tolist()
    js = tmp_path / "scrambled.json"
    js.write_text(json.dumps(scrambled))
    a = pascal3d_records(hulls3, dataset.train_json, dataset.image_root, "train", SIZE,
                         progress=False)
    b = pascal3d_records(hulls3, js, dataset.image_root, "train", SIZE, progress=False)
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ra.segmentation, rb.segmentation)
        np.testing.assert_array_equal(ra.keypoints_2d, rb.keypoints_2d)
        np.testing.assert_array_equal(ra.visibility, rb.visibility)


# ---------------------------------------------------------------------------------------------
# bad input: one clear line each


def _base(tmp_path: Path, hulls3, n: int = 3) -> tuple[list[dict], Path]:
    root = tmp_path / "images"
    specs = F.TRAIN_SPECS[:2] + F.TRAIN_SPECS[4:5]
    return F.build_entries(specs[:n], hulls3, root, "b"), root


def _set(path):
    def mutate(entries, root, tmp):
        d = entries
        for key in path[:-1]:
            d = d[key]
        d[path[-1][0]] = path[-1][1]
    return mutate


def _delete(i, field):
    def mutate(entries, root, tmp):
        del entries[i][field]
    return mutate


def _symlink_file(entries, root, tmp):
    outside = tmp / "outside"
    outside.mkdir(exist_ok=True)
    F.write_image(outside, "evil.png", F.coordinate_image(20, 20))
    os.symlink(outside / "evil.png", root / "link.png")
    entries[1]["image_path"] = "link.png"


def _symlink_dir(entries, root, tmp):
    outside = tmp / "outside_dir"
    F.write_image(outside, "evil.png", F.coordinate_image(20, 20))
    os.symlink(outside, root / "linkdir")
    entries[0]["image_path"] = "linkdir/evil.png"


def _corrupt_image(entries, root, tmp):
    (root / "bad.jpg").write_bytes(b"this is not a JPEG")
    entries[2]["image_path"] = "bad.jpg"


def _unknown_class(entries, root, tmp):
    entries[1]["p3d_info"]["p3d_class"] = "spaceship"


def _extra_keypoint(entries, root, tmp):
    mask = entries[0]["class_mask"]
    mask[F.global_slice("car").stop] = 1.0  # car: 13 keypoints


def _shifted_mask(entries, root, tmp):
    sl = F.global_slice("car")
    mask = [0.0] * 124
    for i in range(sl.start + 1, sl.stop + 1):
        mask[i] = 1.0
    entries[1]["class_mask"] = mask  # same count, other indices


def _no_path_field(entries, root, tmp):
    entries[1].pop("file_name", None)
    entries[1].pop("image_path", None)


BAD_CASES = {
    "missing field": (_delete(1, "kp_vis"), "entry 1: missing field kp_vis"),
    "malformed kp_loc": (_set([0, ("kp_loc", [[0.0] * 124])]),
                         "entry 0: field kp_loc: expected 2 x 124 numbers, got shape (1, 124)"),
    "ragged kp_loc_3d": (_set([1, ("kp_loc_3d", [[0.0] * 124, [0.0] * 124, [0.0] * 3])]),
                         "entry 1: field kp_loc_3d: expected 3 x 124 numbers"),
    "non-numeric": (_set([2, ("kp_defined", ["yes"] * 124)]),
                    "entry 2: field kp_defined: expected 124 0/1 flags, got a non-numeric list"),
    "mask values": (_set([0, ("kp_vis", [2.0] * 124)]), "entry 0: field kp_vis: expected 124 0/1"),
    "no p3d_info": (_delete(2, "p3d_info"), "entry 2: missing field p3d_info"),
    "bad bbox": (_set([1, "p3d_info", ("bbox", [1.0, 2.0, 0.0, 5.0])]),
                 "entry 1: field p3d_info.bbox: expected [x, y, w, h] with w, h > 0"),
    "box off the image": (_set([1, "p3d_info", ("bbox", [1e4, 1e4, 10.0, 10.0])]),
                          "entry 1: field p3d_info.bbox: [10000.0, 10000.0, 10.0, 10.0] lies "
                          "outside the "),
    # the crop is zero padded at full size before it is resized: 1e9 px would be 3 EiB
    "huge box": (_set([1, "p3d_info", ("bbox", [0.0, 0.0, 1e9, 1e9])]),
                 "entry 1: field p3d_info.bbox: [0.0, 0.0, 1000000000.0, 1000000000.0] with "
                 "enlarge 1.1 asks for a crop of side 1100000000 px; expected at most 4x the "),
    "short bbox": (_set([1, "p3d_info", ("bbox", [1.0, 2.0])]),
                   "entry 1: p3d_info: field bbox: expected 4 numbers, got shape (2,)"),
    "unknown class": (_unknown_class, "entry 1: field p3d_info.p3d_class: unknown class "
                                      "'spaceship'"),
    "count disagrees": (_extra_keypoint, "entry 0: field class_mask: class car has 13 keypoints "
                                         "in the file but 12 in hull set 'pascal3d'"),
    "mask differs": (_shifted_mask, "entry 1: field class_mask: expected class car's "
                     "keypoints 8-19 (as in entry 0), got 9-20"),
    "no image path": (_no_path_field, "entry 1: missing field image_path (or file_name)"),
    "absolute path": (_set([0, ("image_path", "/etc/passwd")]),
                      "entry 0: field image_path: absolute path '/etc/passwd' refused"),
    "dot-dot path": (_set([2, ("image_path", "b/../../x.png")]),
                     "entry 2: field image_path: 'b/../../x.png' contains '..'"),
    "symlinked file": (_symlink_file, "entry 1: field image_path: 'link.png' resolves outside"),
    "symlinked dir": (_symlink_dir, "entry 0: field image_path: 'linkdir/evil.png' resolves "
                                    "outside"),
    "unreadable image": (_corrupt_image, "entry 2: field image_path: bad.jpg is not a readable "
                                         "image"),
}


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_bad_entry_stops_with_one_line(case, tmp_path, hulls3):
    mutate, expected = BAD_CASES[case]
    entries, root = _base(tmp_path, hulls3)
    mutate(entries, root, tmp_path)
    js = F.write_json(tmp_path / "bad.json", entries)
    with pytest.raises(DataError) as err:
        pascal3d_records(hulls3, js, root, "train", SIZE, progress=False)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"{js}: "), msg
    assert expected in msg, msg


@pytest.mark.parametrize("text, expected", [
    ("{\"dataset\": \"pascal3d\", \"data\": [", "not valid JSON (line 1"),
    ("{\"dataset\": \"pascal3d\"}", "expected {\"dataset\": ..., \"data\": [entries]}"),
    ("[1, 2]", "entry 0: expected an object"),
])
def test_bad_json_file_stops_with_one_line(text, expected, tmp_path, hulls3):
    js = tmp_path / "broken.json"
    js.write_text(text)
    (tmp_path / "images").mkdir()
    with pytest.raises(DataError, match=None) as err:
        pascal3d_records(hulls3, js, tmp_path / "images", "train", SIZE, progress=False)
    assert str(err.value).startswith(f"{js}: ") and expected in str(err.value)
    assert "\n" not in str(err.value)


def test_missing_json_or_image_root(tmp_path, hulls3):
    (tmp_path / "images").mkdir()
    with pytest.raises(DataError, match="no such file"):
        pascal3d_records(hulls3, tmp_path / "nope.json", tmp_path / "images", "train", SIZE)
    js = F.write_json(tmp_path / "ok.json", [])
    with pytest.raises(DataError, match="image root is not a directory"):
        pascal3d_records(hulls3, js, tmp_path / "no_images", "train", SIZE)


def test_missing_images_stop_lists_the_first_few(tmp_path, hulls3):
    entries, root = _base(tmp_path, hulls3)
    entries = [dict(entries[i % 3], image_path=f"gone/{i}.jpg") for i in range(7)] + entries
    for e in entries[:7]:
        e.pop("file_name", None)
    js = F.write_json(tmp_path / "m.json", entries)
    with pytest.raises(DataError) as err:
        pascal3d_records(hulls3, js, root, "train", SIZE, progress=False)
    msg = str(err.value)
    assert "\n" not in msg and "7 of 10 images missing" in msg
    assert "entry 0 gone/0.jpg, entry 1 gone/1.jpg" in msg and "entry 5 " not in msg
    assert msg.count("entry ") == 5 and ", ..." in msg and "missing_images='skip'" in msg


def test_missing_images_skip_leaves_them_out_and_reports(tmp_path, hulls3, capsys):
    entries, root = _base(tmp_path, hulls3)
    entries[1] = dict(entries[1], file_name="gone.jpg")
    js = F.write_json(tmp_path / "m.json", entries)
    records = pascal3d_records(hulls3, js, root, "train", SIZE, missing_images="skip",
                               progress=False)
    ids = [s for r in records for s in r.sample_ids]
    assert ids == ["train/car/000000", "train/chair/000002"]
    err = capsys.readouterr().err
    assert "pascal3d train: skipped 1 of 3 entries" in err and "entry 1 gone.jpg" in err


# ---------------------------------------------------------------------------------------------
# the prepare stage


def _prepare_args(ds, out: Path, *extra: str) -> list[str]:
    return ["prepare", "--params", str(committed_params()), "--out", str(out),
            "--set", "data.source=pascal3d", "--set", "data.hulls=pascal3d",
            "--set", f"data.pascal3d.train_json={ds.train_json}",
            "--set", f"data.pascal3d.val_json={ds.val_json}",
            "--set", f"data.pascal3d.image_root={ds.image_root}",
            "--set", "data.categories=[car,chair,diningtable]",
            "--set", f"data.image_size={SIZE}", *extra]


def test_prepare_stage_writes_the_prepared_files(dataset, hulls3, tmp_path):
    res = run_cli(*_prepare_args(dataset, tmp_path / "out", "--set", "data.labeled_fraction=0.5"))
    assert res.returncode == 0, res.stderr
    train = load_prepared(tmp_path / "out" / "train.parquet", hulls3)
    test = load_prepared(tmp_path / "out" / "test.parquet", hulls3)
    assert len(train) == 10 and len(test) == 5  # the boat is not among data.categories
    assert set(train.split) == {"train"} and set(test.split) == {"test"}
    assert train.is_labeled.sum() == 2 + 2 + 2  # ceil(0.5 n) per class: 4, 3, 3 samples
    assert test.is_labeled.all()
    assert train.images.shape == (10, SIZE, SIZE, 3)
    assert "prepared 10 train (6 labeled) and 5 test samples" in res.stdout


@pytest.mark.parametrize("breakage, expected", [
    ("json", "not valid JSON"),
    ("image", "1 of 10 images missing"),
])
def test_prepare_stage_bad_input_exits_2(breakage, expected, dataset, tmp_path):
    ds = F.small_dataset(tmp_path / "ds", load_hulls("pascal3d"))
    if breakage == "json":
        ds.train_json.write_text("{broken")
    else:
        (ds.image_root / dataset.train[4]["image_path"]).unlink()
    res = run_cli(*_prepare_args(ds, tmp_path / "out"))
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {ds.train_json}: ")
    assert expected in lines[0]


@pytest.mark.parametrize("content, expected", [
    ('{"dataset": "pascal3d", "data": []}', "no entries (expected C3DPO's PASCAL3D+ entries)"),
    ("[]", "no entries"),
    ("", "empty file"),
    ('{"dataset": "pascal3d", "data": 3}', "field data: expected a list of entries"),
])
def test_empty_input_is_refused_and_the_good_output_stays(content, expected, tmp_path):
    ds = F.small_dataset(tmp_path / "ds", load_hulls("pascal3d"))
    out = tmp_path / "out"
    assert run_cli(*_prepare_args(ds, out)).returncode == 0
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    ds.val_json.write_text(content)
    res = run_cli(*_prepare_args(ds, out))
    assert res.returncode == 2, res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith(f"error: {ds.val_json}: ") and expected in line, line
    assert {f.name: f.read_bytes() for f in out.iterdir()} == before  # nothing replaced


def test_a_file_of_other_classes_only_is_refused(tmp_path):
    ds = F.small_dataset(tmp_path / "ds", load_hulls("pascal3d"))
    res = run_cli(*_prepare_args(ds, tmp_path / "out", "--set", "data.categories=[bus]"))
    assert res.returncode == 2
    assert "none of its 11 entries is of the run's classes (bus)" in res.stderr, res.stderr


def test_both_json_files_are_checked_before_any_image_is_converted(tmp_path):
    """A val mistake is reported before the train images (all corrupt here) are read."""
    ds = F.small_dataset(tmp_path / "ds", load_hulls("pascal3d"))
    for entry in json.loads(ds.train_json.read_text())["data"]:
        (ds.image_root / (entry.get("image_path") or entry["file_name"])).write_bytes(b"x")
    data = json.loads(ds.val_json.read_text())
    del data["data"][1]["kp_vis"]
    ds.val_json.write_text(json.dumps(data))
    res = run_cli(*_prepare_args(ds, tmp_path / "out"))
    assert res.returncode == 2
    assert res.stderr.strip() == f"error: {ds.val_json}: entry 1: missing field kp_vis"


def test_the_progress_bar_is_closed_before_the_error_line(tmp_path):
    ds = F.small_dataset(tmp_path / "ds", load_hulls("pascal3d"))
    first = json.loads(ds.train_json.read_text())["data"][3]
    first = first.get("image_path") or first["file_name"]
    (ds.image_root / first).write_bytes(b"not an image")
    res = subprocess.run(
        [sys.executable, "-m", "pph", *_prepare_args(ds, tmp_path / "out")], cwd=ROOT,
        capture_output=True, text=True, timeout=120,
        env={**os.environ, "TQDM_MININTERVAL": "0"},
    )
    assert res.returncode == 2
    error = [ln for ln in res.stderr.split("\n") if "error:" in ln]
    assert len(error) == 1 and error[0].startswith("error: "), res.stderr  # no bar fragment
    assert "is not a readable image" in error[0]


# ---------------------------------------------------------------------------------------------
# evaluation parity with C3DPO


def _c3dpo_by_hand(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """One sample, ``(K, 3)`` source pixels: C3DPO's MPJPE_best and stress, plain loops."""
    keep = [i for i in range(len(mask)) if mask[i]]

    def centred(x):
        mz = sum(x[i][2] for i in keep) / len(keep)
        return [(x[i][0], x[i][1], x[i][2] - mz) for i in keep]

    def mean_dist(a, b):
        return sum(math.dist(p, q) for p, q in zip(a, b, strict=True)) / len(a)

    g = centred(gt)
    orig = mean_dist(centred(pred), g)
    flipped = mean_dist(centred([(x, y, -z) for x, y, z in pred]), g)
    pairs = list(combinations(range(len(keep)), 2))
    p = centred(pred)
    stress = sum(abs(math.dist(g[i], g[j]) - math.dist(p[i], p[j])) for i, j in pairs)
    return min(orig, flipped), stress / len(pairs)


def test_evaluation_matches_c3dpo_protocol(dataset, hulls3, tmp_path):
    records = pascal3d_records(hulls3, dataset.val_json, dataset.image_root, "test", SIZE,
                               progress=False)
    write_prepared(tmp_path / "test.parquet", records, hulls3, SIZE, "pascal3d")
    data = load_prepared(tmp_path / "test.parquet", hulls3)
    rng = np.random.default_rng(5)
    pred2 = np.zeros_like(data.keypoints_2d, dtype=np.float64)
    pred3 = np.zeros_like(data.keypoints_3d, dtype=np.float64)
    expected: dict[str, dict[str, list[float]]] = {"mpjpe": {}, "stress": {}}
    for row, sid in enumerate(data.sample_ids):
        e = dataset.val[int(sid.rsplit("/", 1)[1])]
        cat = e["p3d_info"]["p3d_class"]
        sl = hulls3.keypoint_slice(cat)
        gt_src = _local(e, cat, "kp_loc_3d").T  # (k_z, 3) source pixels
        mask = _local(e, cat, "kp_defined").astype(bool)
        pred_src = gt_src + rng.normal(0, 6, gt_src.shape) + (3.0, -2.0, 40.0)
        if row % 2:  # a depth-flipped prediction: the flip minimum must undo it
            pred_src[:, 2] = -pred_src[:, 2]
        pred_src[~mask] = 1e4  # undefined keypoints are never scored
        s = float(data.pixel_scale[row])
        pred3[row, sl] = data.keypoints_3d[row, sl] + (pred_src - gt_src) / s
        pred2[row, sl] = pred3[row, sl, :2]
        m, st = _c3dpo_by_hand(pred_src, gt_src, mask)
        expected["mpjpe"].setdefault(cat, []).append(m)
        expected["stress"].setdefault(cat, []).append(st)
    out = evaluate(pred2, pred3, None, data, hulls3)
    assert out["n_samples"] == 5
    for metric, per_cat in expected.items():
        means = {c: float(np.mean(v)) for c, v in per_cat.items()}
        assert set(out[metric]["per_category"]) == set(CLASSES)
        for c, v in means.items():
            assert out[metric]["per_category"][c] == pytest.approx(v, rel=1e-4, abs=1e-3)
        assert out[metric]["mean"] == pytest.approx(np.mean(list(means.values())), rel=1e-4)
    # Depth-flipped samples are scored as well as unflipped ones (noise level ~ 6 * sqrt(3)).
    assert out["mpjpe"]["mean"] < 15.0


def test_undefined_keypoints_of_a_sample_do_not_count(dataset, hulls3):
    """kp_defined is the evaluation mask: the round-top keypoints of a rectangular table."""
    records = pascal3d_records(hulls3, dataset.val_json, dataset.image_root, "test", SIZE,
                               progress=False)
    table = next(r for r in records if r.category == "diningtable")
    kp = hulls3["diningtable"].keypoints
    np.testing.assert_array_equal(table.defined[0], F.table_defined(kp, round_table=False))


def test_jpeg_and_png_images_both_load(train_records):
    # train car 1 and chair 2 are JPEG (file_name / image_path fields): decoded, not blank.
    assert train_records[0].images[1].mean() > 20 and train_records[1].images[2].mean() > 20


# ---------------------------------------------------------------------------------------------
# the 3D frame: kp_loc_3d's x-y must be kp_loc's pixel frame


def _centroid(xy: np.ndarray) -> np.ndarray:
    """The mean of the keypoints that are set (the class's), as a column."""
    return xy[:, (xy != 0).any(0)].mean(1, keepdims=True)


def _with_3d(dataset, tmp_path: Path, name: str, change) -> Path:
    data = json.loads(dataset.train_json.read_text())
    for e in data["data"]:
        e["kp_loc_3d"] = change(np.asarray(e["kp_loc"]), np.asarray(e["kp_loc_3d"])).tolist()
    js = tmp_path / f"{name}.json"
    js.write_text(json.dumps(data))
    return js


@pytest.mark.parametrize(
    "name, change",
    [
        ("normalised", lambda xy, x3: np.concatenate([xy / 500.0 - 0.5, x3[2:]])),
        ("centred", lambda xy, x3: np.concatenate([xy - _centroid(xy), x3[2:]])),
        ("swapped", lambda xy, x3: np.concatenate([xy[::-1], x3[2:]])),
        ("scrambled", lambda xy, x3: np.random.default_rng(0).normal(0, 500, x3.shape)),
    ],
)
def test_a_3d_frame_other_than_the_pixel_frame_is_refused(tmp_path, dataset, hulls3, name, change):
    js = _with_3d(dataset, tmp_path, name, change)
    with pytest.raises(DataError, match=r"field kp_loc_3d: its x-y lie a median \d+% of the box "
                                        r"side away from kp_loc .* expected them in kp_loc's pixel "
                                        r"frame \(within 10%\)"):
        pascal3d_records(hulls3, js, dataset.image_root, "train", SIZE, progress=False)


def test_the_frame_check_passes_annotation_noise(tmp_path, dataset, hulls3):
    """A few pixels between the 2D clicks and the projected CAD points is not a frame error."""
    rng = np.random.default_rng(1)
    js = _with_3d(dataset, tmp_path, "noisy",
                  lambda xy, x3: np.concatenate([xy + rng.normal(0, 3.0, xy.shape), x3[2:]]))
    records = pascal3d_records(hulls3, js, dataset.image_root, "train", SIZE, progress=False)
    offsets = frame_offsets(scan_pascal3d(hulls3, dataset.train_json, dataset.image_root,
                                          "train").samples["car"])
    assert records and np.nanmax(offsets) < 1e-6  # the fixture's own frames agree exactly
