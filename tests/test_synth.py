"""Tests of the procedural dataset (pipeline.synth): templates, camera, appearance, generator."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats
from scipy.spatial import procrustes

from pipeline.hulls import check_hulls, load_hulls
from pipeline.ops.raster import render_planar_maps
from pipeline.synth import appearance, camera, templates
from pipeline.synth.generator import SynthConfig, generate, generate_mixed, visibility_from_depth

CATS = templates.CATEGORIES
PLANAR_TOL = 1e-9  # relative (to the plane's diameter) distance of a vertex to its LS plane


@pytest.fixture(scope="module")
def hulls():
    return load_hulls("synthetic")


@pytest.fixture(scope="module")
def samples(hulls):
    cfg = SynthConfig(truncation_prob=0.2)
    return {c: generate(hulls, c, 24, seed=11, config=cfg) for c in CATS}


# --- helpers: slow, obviously-correct references ------------------------------------------


def _plane_points(cat, shape):
    index = {k: i for i, k in enumerate(cat.keypoints)}
    for name, poly in cat.planes.items():
        yield name, shape[[index[k] for k in poly]]


def _nonplanarity(points):
    """Max distance of the vertices to their least-squares plane / the polygon's diameter."""
    centred = points - points.mean(axis=0)
    normal = np.linalg.svd(centred)[2][2]
    diameter = max(np.linalg.norm(a - b) for a, b in itertools.combinations(points, 2))
    return float(np.abs(centred @ normal).max() / diameter)


def _in_plane_2d(points):
    centred = points - points.mean(axis=0)
    return centred @ np.linalg.svd(centred)[2][:2].T


def _cross(o, a, b):
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _segments_cross(p1, p2, q1, q2, eps):
    d1, d2 = _cross(q1, q2, p1), _cross(q1, q2, p2)
    d3, d4 = _cross(p1, p2, q1), _cross(p1, p2, q2)
    if ((d1 > eps and d2 < -eps) or (d1 < -eps and d2 > eps)) and (
            (d3 > eps and d4 < -eps) or (d3 < -eps and d4 > eps)):
        return True

    def on_segment(a, b, c):  # c on segment ab (collinear touching)
        return (abs(_cross(a, b, c)) <= eps and min(a[0], b[0]) - eps <= c[0] <= max(a[0], b[0])
                + eps and min(a[1], b[1]) - eps <= c[1] <= max(a[1], b[1]) + eps)

    return (on_segment(q1, q2, p1) or on_segment(q1, q2, p2) or on_segment(p1, p2, q1)
            or on_segment(p1, p2, q2))


def _is_simple(poly, rel_eps=1e-6):
    """A proper simple polygon: non-adjacent edges do not touch, no spike (an edge doubling
    back on the previous one), no repeated vertex, non-zero area."""
    n = len(poly)
    scale = np.abs(poly - poly.mean(axis=0)).max()
    eps = rel_eps * scale**2
    area = 0.5 * sum(_cross((0, 0), poly[i], poly[(i + 1) % n]) for i in range(n))
    if abs(area) <= 1e-3 * scale**2:
        return False
    for i in range(n):
        a, b, c = poly[i - 1], poly[i], poly[(i + 1) % n]
        if np.linalg.norm(b - a) <= 1e-6 * scale:
            return False
        if abs(_cross(a, b, c)) <= eps and np.dot(b - a, c - b) < 0:  # spike
            return False
    for i, j in itertools.combinations(range(n), 2):
        if j == i + 1 or (i == 0 and j == n - 1):
            continue
        if _segments_cross(poly[i], poly[(i + 1) % n], poly[j], poly[(j + 1) % n], eps):
            return False
    return True


def _reference_visibility(points, depth, tol):
    """Per-keypoint loop of the documented rule (generator module docstring)."""
    n, height, width = depth.shape
    out = np.zeros(points.shape[:2], dtype=bool)
    for i, k in itertools.product(range(n), range(points.shape[1])):
        x, y, z = (float(c) for c in points[i, k])
        if not (-0.5 <= x < width - 0.5 and -0.5 <= y < height - 0.5):
            continue
        cols = {min(max(math.floor(x) + d, 0), width - 1) for d in (0, 1)}
        rows = {min(max(math.floor(y) + d, 0), height - 1) for d in (0, 1)}
        out[i, k] = any(depth[i, r, c] >= z - tol for r in rows for c in cols)
    return out


def _inside_polygon(x, y, poly):
    inside = False
    for (x0, y0), (x1, y1) in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        if (y0 <= y < y1) or (y1 <= y < y0):
            if x0 + (y - y0) * (x1 - x0) / (y1 - y0) > x:
                inside = not inside
    return inside


def _analytic_visibility(points, planes, size, tol):
    """Keypoint hidden iff inside the image and some plane not containing it covers it in 2D
    with a depth (its plane equation) in front by more than tol."""
    n, k_count, _ = points.shape
    out = np.zeros((n, k_count), dtype=bool)
    for i, k in itertools.product(range(n), range(k_count)):
        x, y, z = points[i, k].astype(np.float64)
        if not (-0.5 <= x < size - 0.5 and -0.5 <= y < size - 0.5):
            continue
        hidden = False
        for row in planes:
            row = row[row >= 0]
            if k in row:
                continue
            poly = points[i, row].astype(np.float64)
            if not _inside_polygon(x, y, poly[:, :2]):
                continue
            a = np.c_[poly[:, :2], np.ones(len(row))]
            coef = np.linalg.lstsq(a, poly[:, 2], rcond=None)[0]
            if coef @ (x, y, 1.0) < z - tol:
                hidden = True
                break
        out[i, k] = not hidden
    return out


# --- templates ----------------------------------------------------------------------------


def test_template_keypoints_follow_the_hull_set(hulls):
    assert set(CATS) == set(hulls.categories)
    for c in CATS:
        assert templates.KEYPOINTS[c] == hulls.categories[c].keypoints
        assert templates.template(c).shape == (len(templates.KEYPOINTS[c]), 3)
        assert templates.shape_basis(c).shape == (len(templates.MODES[c]),
                                                  len(templates.KEYPOINTS[c]), 3)


def test_templates_pass_the_hull_check(hulls):
    report = check_hulls(hulls, {c: templates.template(c) for c in CATS})
    assert report.ok, report.violations
    assert sorted(report.checked) == sorted(CATS)


def test_template_planes_are_planar_and_simple(hulls):
    worst = {}
    for c in CATS:
        for name, pts in _plane_points(hulls.categories[c], templates.template(c)):
            worst[c] = max(worst.get(c, 0.0), _nonplanarity(pts))
            assert _is_simple(_in_plane_2d(pts)), f"{c}/{name} is not a simple polygon"
    print("template max non-planarity:", worst)
    assert max(worst.values()) < PLANAR_TOL


def test_sampled_shapes_stay_planar_and_simple(hulls):
    rng = np.random.default_rng(0)
    worst = {}
    for c in CATS:
        cat = hulls.categories[c]
        shapes = templates.sample_shapes(c, 120, rng, scale=1.0)
        d = templates.shape_basis(c).shape[0]
        corners = templates.template(c) + np.einsum(  # all-extreme coefficient vectors
            "nd,dkc->nkc", rng.choice([-2.0, 2.0], (24, d)), templates.shape_basis(c))
        for shape in np.concatenate([shapes, corners]):
            for name, pts in _plane_points(cat, shape):
                worst[c] = max(worst.get(c, 0.0), _nonplanarity(pts))
                assert _is_simple(_in_plane_2d(pts)), f"{c}/{name} not simple in a sample"
        for shape in corners[:3]:  # planes meet only along shared edges at the extremes too
            report = check_hulls(hulls.select([c]), {c: shape})
            assert report.ok, report.violations
    print("sampled max non-planarity:", worst)
    assert max(worst.values()) < PLANAR_TOL


def test_shape_basis_is_non_rigid_and_affine():
    rng = np.random.default_rng(1)
    for c in CATS:
        mean, basis = templates.template(c), templates.shape_basis(c)
        for d in range(basis.shape[0]):  # every mode is more than a similarity transform
            _, _, disparity = procrustes(mean, mean + 2.0 * basis[d])
            assert disparity > 1e-4, f"{c} mode {templates.MODES[c][d]} is (nearly) rigid"
        shapes = templates.sample_shapes(c, 50, rng)
        disparities = [procrustes(mean, s)[2] for s in shapes]
        assert np.median(disparities) > 1e-3
        assert np.all(np.isfinite(shapes))
    with pytest.raises(ValueError, match="no synthetic template"):
        templates.template("bicycle")


def test_sample_shapes_scale_zero_is_the_template():
    rng = np.random.default_rng(2)
    shapes = templates.sample_shapes("car", 3, rng, scale=0.0)
    np.testing.assert_array_equal(shapes, np.broadcast_to(templates.template("car"), shapes.shape))


# --- camera -------------------------------------------------------------------------------


def test_canonical_to_camera_conventions():
    zero = np.zeros(1)
    m = camera.canonical_to_camera(camera.Viewpoints(zero, zero, zero))[0]
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(m) == pytest.approx(-1.0)
    np.testing.assert_allclose(m @ [0, 0, 1], [0, 0, -1], atol=1e-12)  # front faces the camera
    np.testing.assert_allclose(m @ [1, 0, 0], [-1, 0, 0], atol=1e-12)  # its right on our left
    np.testing.assert_allclose(m @ [0, 1, 0], [0, -1, 0], atol=1e-12)  # up is image-up
    side = camera.canonical_to_camera(camera.Viewpoints(np.array([np.pi / 2]), zero, zero))[0]
    np.testing.assert_allclose(side @ [1, 0, 0], [0, 0, 1], atol=1e-12)  # sees the left side
    above = camera.canonical_to_camera(camera.Viewpoints(zero, np.array([0.5]), zero))[0]
    assert (above @ [0, 1, 0])[2] < 0  # elevation > 0: the top tilts toward the camera


def test_sample_viewpoints_cover_the_circle():
    rng = np.random.default_rng(3)
    v = camera.sample_viewpoints(4000, rng, (0.1, 0.6), 0.2)
    assert stats.kstest(v.azimuth / (2 * np.pi), "uniform").pvalue > 1e-3
    assert v.elevation.min() >= 0.1 and v.elevation.max() <= 0.6
    assert np.abs(v.tilt).max() <= 0.2


def test_place_in_image_fill_centre_and_truncation():
    rng = np.random.default_rng(4)
    n, size = 200, 64
    shapes = templates.sample_shapes("sofa", n, rng)
    rot = camera.canonical_to_camera(camera.sample_viewpoints(n, rng))
    placed = camera.place_in_image(shapes, rot, rng, size, (0.5, 0.6), 0.0, 0.0)
    xy = placed.points[..., :2]
    lo, hi = xy.min(axis=1), xy.max(axis=1)
    side = (hi - lo).max(axis=1)
    assert np.all((side >= 0.5 * size - 1e-9) & (side <= 0.6 * size + 1e-9))
    np.testing.assert_allclose(0.5 * (lo + hi), (size - 1) / 2, atol=1e-9)
    np.testing.assert_allclose(placed.points[..., 2].mean(axis=1), 0.0, atol=1e-9)
    # X_cam = scale * X_can @ M.T + offset
    recon = placed.scale[:, None, None] * np.einsum("nkc,nrc->nkr", shapes, rot)
    np.testing.assert_allclose(recon + placed.offset[:, None], placed.points, atol=1e-9)

    trunc = camera.place_in_image(shapes, rot, rng, size, (0.5, 0.6), 0.0, 1.0, (0.2, 0.3))
    assert trunc.truncated.all()
    xy = trunc.points[..., :2]
    lo, hi = xy.min(axis=1), xy.max(axis=1)
    outside = np.maximum(-0.5 - lo, 0) + np.maximum(hi - (size - 0.5), 0)  # (n, 2)
    frac = (outside / (hi - lo)).max(axis=1)
    assert np.all((frac >= 0.2 - 1e-9) & (frac <= 0.3 + 1e-9))


# --- appearance ---------------------------------------------------------------------------


def test_mirror_planes_share_appearance(hulls):
    rng = np.random.default_rng(5)
    for c in CATS:
        names = hulls.categories[c].plane_names
        cls, class_names = appearance.plane_classes(names)
        for p, name in enumerate(names):
            mirror = name.replace("left", "@").replace("right", "left").replace("@", "right")
            if mirror != name and mirror in names:
                assert cls[p] == cls[names.index(mirror)], f"{c}: {name} / {mirror}"
        assert len(class_names) == len(set(cls.tolist()))
        styles = appearance.class_styles(c, class_names)
        again = appearance.class_styles(c, class_names)  # fixed, not drawn from a seed
        assert all(np.array_equal(a, b) for a, b in zip(styles, again, strict=True))
        inst = appearance.sample_instance_styles(styles, 4, rng, 0.1)
        per_plane = [a[:, cls] for a in inst]  # every per-instance parameter, per plane
        for p, q in itertools.combinations(range(len(names)), 2):
            same = all(np.array_equal(a[:, p], a[:, q]) for a in per_plane)
            assert same == (cls[p] == cls[q]), f"{c}: {names[p]} / {names[q]}"
        # distinct classes of a category look different (colour and pattern kind)
        for i, j in itertools.combinations(range(len(class_names)), 2):
            assert np.abs(styles.base[i] - styles.base[j]).max() > 0.05
    assert appearance.plane_classes(("left", "right", "roof"))[1] == ("side", "roof")


def test_mirror_sides_render_alike(hulls):
    """Mirror planes have the same mean colour over many renders (no left/right cue)."""
    samples = generate(hulls, "car", 150, seed=6, config=SynthConfig(colour_jitter=0.0))
    cls = {p: hulls.plane_slice("car").start + i + 1
           for i, p in enumerate(hulls.categories["car"].plane_names)}
    means = [samples.images[samples.segmentation == cls[s]].mean(axis=0) for s in ("left",
                                                                                   "right")]
    roof = samples.images[samples.segmentation == cls["roof"]].mean(axis=0)
    assert np.abs(means[0] - means[1]).max() < 0.25 * np.abs(means[0] - roof).max() + 3.0


# --- generator ----------------------------------------------------------------------------


def test_generate_shapes_dtypes_and_projection(samples, hulls):
    size = SynthConfig().image_size
    for c, s in samples.items():
        k = hulls.categories[c].num_keypoints
        assert s.category == c
        assert s.images.shape == (24, size, size, 3) and s.images.dtype == np.uint8
        assert s.keypoints_2d.shape == (24, k, 2) and s.keypoints_2d.dtype == np.float32
        assert s.keypoints_3d.shape == (24, k, 3) and s.keypoints_3d.dtype == np.float32
        assert s.visibility.shape == (24, k) and s.visibility.dtype == bool
        assert s.segmentation.shape == (24, size, size) and s.segmentation.dtype == np.uint8
        np.testing.assert_array_equal(s.keypoints_2d, s.keypoints_3d[..., :2])
        assert s.visibility.mean() > 0.4
        assert s.images.std() > 10


def test_generate_is_deterministic(hulls):
    cfg = SynthConfig(chunk_size=5)
    a = generate(hulls, "chair", 12, seed=3, config=cfg)
    b = generate(hulls, "chair", 12, seed=np.random.default_rng(3), config=cfg)
    c = generate(hulls, "chair", 12, seed=4, config=cfg)
    for name in ("images", "keypoints_2d", "visibility", "keypoints_3d", "segmentation"):
        x, y, z = getattr(a, name), getattr(b, name), getattr(c, name)
        assert x.tobytes() == y.tobytes(), name
        assert x.tobytes() != z.tobytes() or name == "visibility", name
    assert generate(hulls, "car", 0, seed=1).images.shape == (0, 64, 64, 3)


def test_segmentation_matches_the_rasteriser_and_category(samples, hulls):
    for c, s in samples.items():
        cat = hulls.categories[c]
        start = hulls.plane_slice(c).start
        maps = render_planar_maps(s.keypoints_2d, s.keypoints_3d[..., 2], cat.local_planes(),
                                  64, 64, return_masks=False)
        expected = np.where(maps.planar_map >= 0, maps.planar_map + start + 1, 0)
        np.testing.assert_array_equal(s.segmentation, expected)
        labels = set(np.unique(s.segmentation).tolist())
        assert labels <= {0} | set(range(start + 1, start + cat.num_planes + 1))
        assert len(labels) > 2
        assert (s.segmentation > 0).mean(axis=(1, 2)).min() > 0.03


def test_visibility_follows_the_depth_test(samples, hulls):
    tol = SynthConfig().visibility_tol
    agree = []
    for c, s in samples.items():
        planes = hulls.categories[c].local_planes()
        maps = render_planar_maps(s.keypoints_2d, s.keypoints_3d[..., 2], planes, 64, 64,
                                  return_masks=False)
        ref = _reference_visibility(s.keypoints_3d, maps.depth, tol)
        np.testing.assert_array_equal(s.visibility, ref)
        np.testing.assert_array_equal(
            visibility_from_depth(s.keypoints_3d, maps.depth, tol), ref)
        analytic = _analytic_visibility(s.keypoints_3d, planes, 64, tol)
        agree.append((s.visibility == analytic).mean())
    print("agreement of the z-buffer visibility with the analytic one:", np.round(agree, 3))
    assert min(agree) > 0.9


def test_keypoints_outside_the_image_are_invisible(hulls):
    s = generate(hulls, "diningtable", 40, seed=8, config=SynthConfig(truncation_prob=1.0))
    xy = s.keypoints_2d
    outside = ((xy < -0.5) | (xy >= 63.5)).any(axis=-1)
    assert outside.any()
    assert not s.visibility[outside].any()


def test_azimuths_cover_the_full_circle(hulls):
    """The yaw of the car's left-to-right axis, read from keypoints_3d, is uniform."""
    s = generate(hulls, "car", 300, seed=9, config=SynthConfig(max_tilt=0.0))
    names = hulls.categories["car"].keypoints
    right = np.array(["right" in k for k in names])
    lateral = (s.keypoints_3d[:, right].mean(axis=1) - s.keypoints_3d[:, ~right].mean(axis=1))
    yaw = np.arctan2(-lateral[:, 2], lateral[:, 0]) % (2 * np.pi)  # azimuth + pi
    counts = np.histogram(yaw, bins=8, range=(0, 2 * np.pi))[0]
    assert counts.min() > 0
    assert stats.chisquare(counts).pvalue > 1e-3


def test_generate_mixed_is_independent_of_the_other_categories(hulls):
    both = generate_mixed(hulls, ["tvmonitor", "sofa"], 3, seed=5)
    alone = generate_mixed(hulls, ["sofa"], 3, seed=5)
    assert list(both) == ["tvmonitor", "sofa"]
    assert both["sofa"].images.tobytes() == alone["sofa"].images.tobytes()


def test_config_errors_name_the_field(hulls):
    with pytest.raises(ValueError, match="image_sise"):  # an unknown key
        SynthConfig(**{"image_sise": 32})
    with pytest.raises(ValueError, match="fill_range"):
        SynthConfig(fill_range=(0.9, 0.5))
    with pytest.raises(ValueError, match="truncation_prob"):
        SynthConfig(truncation_prob=1.5)
    with pytest.raises(ValueError, match="image_size"):
        SynthConfig(image_size=4)
    assert SynthConfig(elevation_range=[5, 10]).elevation_range == (5, 10)  # a YAML list
    with pytest.raises(ValueError, match="category 'bus'"):
        generate(hulls, "bus", 1, seed=0)
    with pytest.raises(ValueError, match="elevation_range"):
        SynthConfig(elevation_range=(10, 5))
    with pytest.raises(ValueError, match="max_tilt"):
        SynthConfig(max_tilt=float("nan"))


def test_other_image_sizes(hulls):
    s = generate(hulls, "tvmonitor", 4, seed=2, config=SynthConfig(image_size=40))
    assert s.images.shape == (4, 40, 40, 3) and s.segmentation.shape == (4, 40, 40)
    assert (s.keypoints_2d[s.visibility] >= -0.5).all()
    assert (s.keypoints_2d[s.visibility] < 39.5).all()
