"""Tests of pipeline.ops.raster against a per-pixel reference, cv2.fillPoly and hand-made cases."""

from __future__ import annotations

from fractions import Fraction

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pipeline.ops.raster import (
    PlanarMaps,
    planar_map_to_labels,
    plane_depth_coefficients,
    render_planar_maps,
)

DEPTH_TOL = 1e-4
TIE_TOL = 1e-9  # reference depths this close count as a tie the renderer may break either way
SCALE_TOL = 1e-9  # ... and this close relative to |a u| + |b v| + |c| (rounding of those terms)
COEF_LIMIT = 1e300  # documented: planes with |a|, |b| or |c| beyond this are not drawable

# ---------------------------------------------------------------------------------------------
# slow, obviously-correct reference: loops over pixels


def _reference_inside(poly: list[tuple[float, float]], u: float, v: float) -> bool:
    """Even-odd ray cast towards +x; an edge with y0 <= y1 counts when y0 <= v < y1."""
    inside = False
    for i in range(len(poly)):
        (x0, y0), (x1, y1) = sorted([poly[i], poly[(i + 1) % len(poly)]], key=lambda q: q[1])
        if y0 <= v < y1:
            x = x0 + (v - y0) * (x1 - x0) / (y1 - y0)
            if x > u:
                inside = not inside
    return inside


def _exact_plane(xy: np.ndarray, z: np.ndarray):
    """The least-squares plane z = a x + b y + c through the vertices (x, y, z), solved exactly
    in rational arithmetic on the float64 inputs: Fractions (a, b, c), or None when the 2D
    vertices are coincident or collinear (the centred scatter matrix is exactly singular)."""
    xs = [Fraction(float(v)) for v in xy[:, 0]]
    ys = [Fraction(float(v)) for v in xy[:, 1]]
    zs = [Fraction(float(v)) for v in z]
    n = len(zs)
    mx, my, mz = sum(xs) / n, sum(ys) / n, sum(zs) / n
    u = [x - mx for x in xs]
    w = [y - my for y in ys]
    t = [v - mz for v in zs]
    suu = sum(p * p for p in u)
    suw = sum(p * q for p, q in zip(u, w, strict=True))
    sww = sum(q * q for q in w)
    sut = sum(p * r for p, r in zip(u, t, strict=True))
    swt = sum(q * r for q, r in zip(w, t, strict=True))
    det = suu * sww - suw * suw
    if det == 0:
        return None
    a = (sww * sut - suw * swt) / det
    b = (suu * swt - suw * sut) / det
    return a, b, mz - a * mx - b * my


def _reference_plane(xy: np.ndarray, z: np.ndarray):
    """The documented depth rule from its definition: a function (u, v) -> (depth, scale) with
    the exact least-squares depth rounded once and the evaluation scale |a u| + |b v| + |c|
    (what float rounding of a x + b y + c is relative to); None if not drawable. Collinear or
    coincident vertices (exactly) take a = b = 0 and the mean depth."""
    exact = _exact_plane(xy, z)
    if exact is None:
        a, b, c = Fraction(0), Fraction(0), sum(Fraction(float(v)) for v in z) / len(z)
    else:
        a, b, c = exact
    if max(abs(a), abs(b), abs(c)) > COEF_LIMIT:
        return None

    def plane(u, v):
        return float(a * u + b * v + c), float(abs(a * u) + abs(b * v) + abs(c))

    return plane


def reference_render(vertices, depths, planes, height, width, valid=None, active=None):
    """Per-pixel reference: masks (B,P,H,W), plane_depths (B,P,H,W) +inf outside and the
    evaluation scales (B,P,H,W) of those depths, 0 outside."""
    n_batch, n_kp = depths.shape
    n_planes = len(planes)
    valid = np.ones((n_batch, n_kp), bool) if valid is None else valid
    active = np.ones((n_batch, n_planes), bool) if active is None else active
    masks = np.zeros((n_batch, n_planes, height, width), bool)
    plane_depths = np.full((n_batch, n_planes, height, width), np.inf)
    plane_scales = np.zeros((n_batch, n_planes, height, width))
    for b in range(n_batch):
        for p in range(n_planes):
            idx = [int(i) for i in planes[p] if i >= 0]
            xy, z = vertices[b, idx].astype(float), depths[b, idx].astype(float)
            ok = active[b, p] and all(valid[b, i] for i in idx)
            ok = ok and np.all(np.isfinite(xy)) and np.all(np.isfinite(z))
            ok = ok and np.abs(xy).max() <= 1e150 and np.abs(z).max() <= 1e150
            plane = _reference_plane(xy, z) if ok else None
            if plane is None:
                continue
            poly = [(float(x), float(y)) for x, y in xy]
            for v in range(height):
                for u in range(width):
                    if _reference_inside(poly, u, v):
                        masks[b, p, v, u] = True
                        plane_depths[b, p, v, u], plane_scales[b, p, v, u] = plane(u, v)
    return masks, plane_depths, plane_scales


def reference_planar_map(plane_depths):
    """Slow z-buffer over reference depths (B,P,H,W): front-most plane, lower index on ties."""
    n_batch, n_planes, height, width = plane_depths.shape
    planar_map = np.full((n_batch, height, width), -1)
    for b in range(n_batch):
        for v in range(height):
            for u in range(width):
                best = np.inf
                for p in range(n_planes):
                    if plane_depths[b, p, v, u] < best:
                        best = plane_depths[b, p, v, u]
                        planar_map[b, v, u] = p
    return planar_map


def assert_matches_reference(
    out: PlanarMaps, vertices, depths, planes, height, width, valid=None, active=None
):
    masks, plane_depths, plane_scales = reference_render(
        vertices, depths, planes, height, width, valid, active
    )
    n_batch, n_planes = masks.shape[:2]
    np.testing.assert_array_equal(out.masks, masks)
    np.testing.assert_array_equal(out.area, masks.sum(axis=(2, 3)))

    best = np.min(plane_depths, axis=1, initial=np.inf)  # (B, H, W)
    covered = np.isfinite(best)
    best0 = np.where(covered, best, 0)
    # What the renderer's float64 depths may be off by: the float32 output, and rounding of
    # a u + b v + c relative to its terms (large where the terms cancel).
    scale = np.max(plane_scales, axis=1, initial=0.0)
    tie = TIE_TOL * (1 + np.abs(best0)) + SCALE_TOL * scale
    np.testing.assert_array_equal(out.planar_map >= 0, covered)
    np.testing.assert_array_equal(np.isposinf(out.depth), ~covered)
    err = np.abs(out.depth.astype(float)[covered] - best[covered])
    assert np.all(err <= DEPTH_TOL * (1 + np.abs(best[covered])) + tie[covered]), (
        f"depth off the exact least-squares planes by up to {err.max()}"
    )
    # The front-most plane, lower index on ties; a near-tie may go either way.
    if n_planes:
        expected = reference_planar_map(plane_depths)
        chosen = np.take_along_axis(plane_depths, np.maximum(out.planar_map, 0)[:, None], axis=1)[
            :, 0
        ]
        gap = np.where(covered, chosen - best0, 0)
        near_tie = covered & (np.abs(gap) <= tie)
        differs = out.planar_map != expected
        assert not np.any(differs & ~near_tie), "planar_map differs from the reference"

    visible = np.stack(
        [(out.planar_map == p).sum(axis=(1, 2)) for p in range(n_planes)], axis=1
    ).reshape(n_batch, n_planes)
    np.testing.assert_array_equal(out.visible_area, visible)
    area = masks.sum(axis=(2, 3))
    hidden = np.where(area > 0, 1 - visible / np.maximum(area, 1), 1.0)
    np.testing.assert_allclose(out.hidden_fraction, hidden, rtol=0, atol=1e-12)


def assert_plane_matches_exact(coef, xy, z, points=(), tol=1e-12):
    """Kernel coefficients (a, b, c) against the exact least-squares plane: the depths at the
    vertices and at ``points`` agree within tol times the evaluation scale |a x| + |b y| + |c|
    there (exact coefficients; what rounding of a x + b y + c is relative to)."""
    exact = _exact_plane(np.asarray(xy, float), np.asarray(z, float))
    assert exact is not None, "the reference says degenerate"
    a, b, c = exact
    for x, y in [*np.asarray(xy, float).tolist(), *points]:
        fx, fy = Fraction(x), Fraction(y)
        ref = a * fx + b * fy + c
        got = Fraction(coef[0]) * fx + Fraction(coef[1]) * fy + Fraction(coef[2])
        allowed = tol * float(abs(a * fx) + abs(b * fy) + abs(c))
        assert abs(float(got - ref)) <= allowed, (
            f"depth at ({x}, {y}): kernel {float(got)}, exact {float(ref)}"
        )


def check_contract(out: PlanarMaps, n_batch, n_planes, height, width, with_masks=True):
    assert out.planar_map.shape == (n_batch, height, width)
    assert out.planar_map.dtype == np.int32
    assert out.depth.shape == (n_batch, height, width) and out.depth.dtype == np.float32
    assert out.area.shape == (n_batch, n_planes) and out.area.dtype == np.int64
    assert out.visible_area.shape == (n_batch, n_planes)
    assert out.visible_area.dtype == np.int64
    assert out.hidden_fraction.shape == (n_batch, n_planes)
    assert out.hidden_fraction.dtype == np.float64
    if with_masks:
        assert out.masks.shape == (n_batch, n_planes, height, width)
        assert out.masks.dtype == np.bool_
    else:
        assert out.masks is None
    assert np.all((out.planar_map >= -1) & (out.planar_map < n_planes))
    assert not np.any(np.isnan(out.depth))
    assert np.all(np.isposinf(out.depth) == (out.planar_map < 0))
    assert np.all((out.visible_area >= 0) & (out.visible_area <= out.area))
    assert np.all((out.hidden_fraction >= 0) & (out.hidden_fraction <= 1))
    assert np.all(out.hidden_fraction[out.area == 0] == 1.0)


# ---------------------------------------------------------------------------------------------
# random batches against the reference


def random_batch(rng, n_batch, n_planes, max_v, size, kind="mixed"):
    """Planes with their own keypoints: convex, star-shaped (non-convex) or random order."""
    n_kp = n_planes * max_v
    vertices = np.zeros((n_batch, n_kp, 2))
    depths = rng.uniform(1, 10, (n_batch, n_kp))
    planes = np.full((n_planes, max_v), -1)
    for p in range(n_planes):
        n = int(rng.integers(3, max_v + 1))
        planes[p, :n] = np.arange(p * max_v, p * max_v + n)
    for b in range(n_batch):
        for p in range(n_planes):
            centre = rng.uniform(-0.2 * size, 1.2 * size, 2)
            angles = rng.uniform(0, 2 * np.pi, max_v)
            shape = kind if kind != "mixed" else rng.choice(["convex", "star", "random"])
            if shape != "random":
                angles = np.sort(angles)
            radius = rng.uniform(1, 0.6 * size, max_v)
            if shape == "convex":
                radius[:] = radius[0]
            pts = centre + radius[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])
            vertices[b, p * max_v : (p + 1) * max_v] = pts
    return vertices, depths, planes


@pytest.mark.parametrize(
    ("n_batch", "n_planes", "max_v", "size", "seed"),
    [(1, 1, 3, 9, 0), (3, 4, 4, 13, 1), (2, 6, 6, 16, 2), (4, 3, 5, 11, 3)],
)
def test_matches_reference_random(n_batch, n_planes, max_v, size, seed):
    rng = np.random.default_rng(seed)
    vertices, depths, planes = random_batch(rng, n_batch, n_planes, max_v, size)
    valid = rng.random(depths.shape) > 0.05
    active = rng.random((n_batch, n_planes)) > 0.2
    height, width = size, size + 3
    out = render_planar_maps(vertices, depths, planes, height, width, valid, active)
    check_contract(out, n_batch, n_planes, height, width)
    assert_matches_reference(out, vertices, depths, planes, height, width, valid, active)


@pytest.mark.parametrize("kind", ["convex", "star", "random"])
def test_matches_reference_each_shape(kind):
    rng = np.random.default_rng(7)
    vertices, depths, planes = random_batch(rng, 2, 5, 6, 14, kind)
    out = render_planar_maps(vertices, depths, planes, 14, 14)
    assert_matches_reference(out, vertices, depths, planes, 14, 14)


def test_batched_equals_per_sample():
    rng = np.random.default_rng(11)
    vertices, depths, planes = random_batch(rng, 5, 4, 5, 20)
    valid = rng.random(depths.shape) > 0.1
    active = rng.random((5, 4)) > 0.2
    out = render_planar_maps(vertices, depths, planes, 20, 20, valid, active)
    for b in range(5):
        one = render_planar_maps(
            vertices[b : b + 1],
            depths[b : b + 1],
            planes,
            20,
            20,
            valid[b : b + 1],
            active[b : b + 1],
        )
        for name in PlanarMaps._fields:
            np.testing.assert_array_equal(getattr(one, name), getattr(out, name)[b : b + 1])


def test_without_masks_same_maps():
    rng = np.random.default_rng(12)
    vertices, depths, planes = random_batch(rng, 3, 4, 5, 16)
    full = render_planar_maps(vertices, depths, planes, 16, 16)
    lean = render_planar_maps(vertices, depths, planes, 16, 16, return_masks=False)
    check_contract(lean, 3, 4, 16, 16, with_masks=False)
    for name in ("planar_map", "depth", "area", "visible_area", "hidden_fraction"):
        np.testing.assert_array_equal(getattr(lean, name), getattr(full, name))


def test_depth_coefficients_exact_for_planar_polygons():
    rng = np.random.default_rng(5)
    vertices = rng.uniform(0, 30, (4, 5, 2))
    abc = rng.normal(size=(4, 3))
    depths = vertices[..., 0] * abc[:, :1] + vertices[..., 1] * abc[:, 1:2] + abc[:, 2:]
    coef, drawable = plane_depth_coefficients(vertices, depths, np.array([[0, 1, 2, 3, 4]]))
    assert drawable.all()
    np.testing.assert_allclose(coef[:, 0], abc, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# the plane fit against the exact least-squares plane (Fractions), on hard geometry


def _planar(xy, abc):
    xy = np.asarray(xy, float)
    return xy[:, 0] * abc[0] + xy[:, 1] * abc[1] + abc[2]


_SQUARE30 = [[0, 0], [30, 0], [30, 30], [0, 30]]
_FIT_CASES = {
    # the issue: one vertex 1e5 times the others' spread away, plane z = x
    "issue": ([[0, 0], [30, 0], [0, 3e6]], [0, 30, 0]),
    "far_vertex_1e5": (
        [*_SQUARE30, [3e6, -2e6]],
        _planar([*_SQUARE30, [3e6, -2e6]], [0.5, -0.25, 2]),
    ),
    "far_vertex_1e10": (
        [*_SQUARE30, [1e10, 3e10]],
        _planar([*_SQUARE30, [1e10, 3e10]], [0.5, -0.25, 2]),
    ),
    "far_vertex_1e150": (
        [*_SQUARE30, [1e150, 1e150]],
        _planar([*_SQUARE30, [1e150, 1e150]], [0.5, -0.25, 1]),
    ),
    "far_triangle_1e150": (
        [[0, 0], [30, 0], [-7e149, 7e149]],
        _planar([[0, 0], [30, 0], [-7e149, 7e149]], [1, 0.25, 3]),
    ),
    "far_first_vertex": (
        [[4e7, -9e7], [0, 0], [30, 0], [30, 30]],
        _planar([[4e7, -9e7], [0, 0], [30, 0], [30, 30]], [0.3, 0.7, -5]),
    ),
    "huge_square": (
        [[-1e150, -1e150], [1e150, -1e150], [1e150, 1e150], [-1e150, 1e150]],
        _planar(
            [[-1e150, -1e150], [1e150, -1e150], [1e150, 1e150], [-1e150, 1e150]], [0.25, 0.5, 3]
        ),
    ),
    "huge_triangle": (
        [[5, 5], [1e12, 5], [5, 1e12]],
        _planar([[5, 5], [1e12, 5], [5, 1e12]], [1e-3, 2e-3, 7]),
    ),
    "huge_offset": ([[1e12, 1e12], [1e12 + 10, 1e12], [1e12 + 4, 1e12 + 10]], [3, 8, 6.5]),
    # near-collinear but not degenerate: thin (1e-7, 1e-9 relative) and long (1 x 1e6) slivers
    "thin_1e-7": ([[0, 0], [10, 0], [5, 1e-6]], _planar([[0, 0], [10, 0], [5, 1e-6]], [2, 3, 1])),
    "thin_1e-9": ([[0, 0], [1, 1], [2, 2 + 2e-9], [3, 3]], [1, 6, 11, 16]),
    "long_1e6": ([[0, 0], [1e6, 0], [1e6, 1]], [5, 5, 7]),
    # not planar: the least-squares plane itself, with far vertices
    "nonplanar_far_1e6": ([*_SQUARE30, [3e6, 1e6]], [1, 2.5, 4, 3.25, 7]),
    "nonplanar_far_1e150": ([*_SQUARE30, [1e150, -1e150]], [1, 2.5, 4, 3.25, 5]),
    "nonplanar_two_far": ([*_SQUARE30, [1e9, 0], [0, -1e12]], [1, 2.5, 4, 3.25, 5, -2]),
}
# Rectangles 100 x h with one extra vertex and non-planar depths, across the aspect ratio
# (~1e-2) where the kernel changes method: the result must not jump.
for _h in (0.5, 0.99, 1.01, 2.0):
    _FIT_CASES[f"aspect_{_h}"] = (
        [[0, 0], [100, 0], [100, _h], [0, _h], [50, _h / 3]],
        [1, 2, 4, 3, 2.75],
    )


@pytest.mark.parametrize("name", list(_FIT_CASES))
def test_plane_fit_matches_exact_least_squares(name):
    xy, z = _FIT_CASES[name]
    xy, z = np.array(xy, float), np.array(z, float)
    # The vertex order is irrelevant, and so is the scale of x or y (powers of two: exact).
    for order, axis_scale in [
        (np.arange(len(z)), (1.0, 1.0)),
        (np.arange(len(z))[::-1], (1.0, 1.0)),
        (np.arange(len(z)), (2.0**-40, 2.0**10)),
    ]:
        sxy = xy * np.array(axis_scale)
        if np.abs(sxy).max() > 1e150:
            continue
        inside = sxy[:3].mean(axis=0).tolist()  # inside the polygon (of its first corners)
        coef, drawable = plane_depth_coefficients(
            sxy[order][None], z[order][None], np.arange(len(z))[None]
        )
        assert drawable[0, 0]
        assert_plane_matches_exact(coef[0, 0], sxy, z, points=[inside], tol=1e-12)


def test_issue_far_vertex_coefficients_and_z_buffer():
    """The reported case: plane 0 is exactly z = x; with the old relative det test it was
    'collinear', got the mean depth 10 and won the z-buffer at u = 16..29 of row 4."""
    vertices = np.array(
        [[[0, 0], [30, 0], [0, 3e6], [-1, -1], [40, -1], [40, 40], [-1, 40]]], float
    )
    depths = np.array([[0, 30, 0, 15, 15, 15, 15]], float)
    planes = np.array([[0, 1, 2, -1], [3, 4, 5, 6]])
    coef, drawable = plane_depth_coefficients(vertices, depths, planes)
    assert drawable.all()
    np.testing.assert_allclose(coef[0, 0], [1, 0, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(coef[0, 1], [0, 0, 15], rtol=0, atol=1e-12)
    out = render_planar_maps(vertices, depths, planes, 8, 32)
    _, plane_depths, _ = reference_render(vertices, depths, planes, 8, 32)
    expected = reference_planar_map(plane_depths)
    np.testing.assert_array_equal(out.planar_map, expected)
    # Row 4: plane 0 (z = u) in front for u < 15, the tie at u = 15 to plane 0, then plane 1.
    np.testing.assert_array_equal(out.planar_map[0, 4], [0] * 16 + [1] * 16)
    assert_matches_reference(out, vertices, depths, planes, 8, 32)


@pytest.mark.parametrize("far", [3e6, 1e12, 1e150])
def test_far_vertex_plane_renders_its_exact_depths(far):
    vertices = np.array(
        [[[0, 0], [30, 0], [0, far], [-1, -1], [40, -1], [40, 40], [-1, 40]]], float
    )
    depths = np.array([[1, 16, 1, 8, 8, 8, 8]], float)  # plane 0: z = 1 + u / 2
    planes = np.array([[0, 1, 2, -1], [3, 4, 5, 6]])
    out = render_planar_maps(vertices, depths, planes, 8, 32)
    assert_matches_reference(out, vertices, depths, planes, 8, 32)
    np.testing.assert_array_equal(out.planar_map[0, 2], [0] * 15 + [1] * 17)  # tie at 14: 0
    np.testing.assert_allclose(out.depth[0, 2, :15], 1 + np.arange(15) / 2, rtol=1e-7)


def test_long_thin_triangle_gets_its_plane():
    """1 px tall and 1e6 px long (far from collinear for the rule): row 0 shows its depth 5."""
    vertices = np.array([[[0, 0], [1e6, 0], [1e6, 1]]], float)
    depths = np.array([[5, 5, 7]], float)  # z = 5 + 2 y
    planes = np.array([[0, 1, 2]])
    coef, _ = plane_depth_coefficients(vertices, depths, planes)
    np.testing.assert_allclose(coef[0, 0], [0, 2, 5], rtol=0, atol=1e-9)
    out = render_planar_maps(vertices, depths, planes, 4, 32)
    assert out.area[0, 0] == 32 and np.all(out.depth[0, 0] == 5.0)
    assert_matches_reference(out, vertices, depths, planes, 4, 32)


@st.composite
def _far_vertex_hulls(draw):
    """A convex polygon on a quarter-pixel grid over a 12 x 12 image plus one vertex 1e3 to
    1e149 away, planar or not, in front of or behind a constant-depth square."""
    n = draw(st.integers(3, 5))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    angles = np.sort(rng.uniform(0, 2 * np.pi, n))
    near = np.round((6 + 5 * np.column_stack([np.cos(angles), np.sin(angles)])) * 4) / 4
    # The near vertices span the plane (else the far vertex sets its tilt, as a long lever: an
    # ill-conditioned problem for any float arithmetic).
    shoelace = np.sum(near[:, 0] * np.roll(near[:, 1], -1) - np.roll(near[:, 0], -1) * near[:, 1])
    assume(abs(shoelace) / 2 >= 8)
    far_dist = 10.0 ** draw(st.integers(3, 149))
    direction = draw(st.sampled_from([(1, 0), (0, 1), (-1, 1), (0.6, -0.8), (-0.28, -0.96)]))
    far = np.array(direction) * far_dist
    xy = np.vstack([near, far])
    slope = rng.uniform(-0.5, 0.5, 2) * 0.5
    z = 6 + (xy - 6) @ slope
    if draw(st.booleans()):
        z[:n] += rng.uniform(-0.5, 0.5, n)  # not planar
    pos = draw(st.integers(0, n))  # where the far vertex sits in the polygon
    order = [*range(pos), n, *range(pos, n)]
    square = np.array([[-1, -1], [13, -1], [13, 13], [-1, 13]], float)
    vertices = np.vstack([xy[order], square])[None]
    depths = np.concatenate([z[order], np.full(4, draw(st.sampled_from([4.0, 6.0, 8.0])))])
    planes = np.full((2, n + 1), -1)
    planes[0] = np.arange(n + 1)
    planes[1, :4] = np.arange(n + 1, n + 5)
    return vertices, depths[None], planes


@settings(max_examples=40, deadline=None)
@given(_far_vertex_hulls())
def test_property_far_vertex_planes(hull):
    vertices, depths, planes = hull
    idx = planes[0]
    coef, drawable = plane_depth_coefficients(vertices, depths, planes)
    assert drawable.all()
    assert_plane_matches_exact(
        coef[0, 0], vertices[0, idx], depths[0, idx], points=[[6.0, 6.0]], tol=1e-12
    )
    out = render_planar_maps(vertices, depths, planes, 12, 12)
    check_contract(out, 1, 2, 12, 12)
    assert_matches_reference(out, vertices, depths, planes, 12, 12)


# ---------------------------------------------------------------------------------------------
# against OpenCV


def _segment_distance(points, a, b):
    ab = b - a
    t = np.clip(((points - a) @ ab) / max(ab @ ab, 1e-12), 0, 1)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def test_masks_match_fillpoly_away_from_edges():
    """Non-overlapping convex integer polygons: masks equal cv2.fillPoly's, except on pixels
    whose centre lies within 1 px of the boundary (fillPoly also draws boundary pixels, the
    top-left rule drops right and bottom ones); pixels farther than 1 px must match exactly."""
    rng = np.random.default_rng(3)
    height, width, cell = 48, 64, 16
    polys = []
    for r0 in range(0, height, cell):
        for c0 in range(0, width, cell):
            n = int(rng.integers(3, 7))
            angles = np.sort(rng.uniform(0, 2 * np.pi, n))
            radius = rng.uniform(4, 7.4)
            pts = np.array([c0 + 7.5, r0 + 7.5]) + radius * np.column_stack(
                [np.cos(angles), np.sin(angles)]
            )
            polys.append(np.round(pts))
    n_planes = len(polys)
    vertices = np.zeros((1, n_planes * 6, 2))
    planes = np.full((n_planes, 6), -1)
    for p, pts in enumerate(polys):
        vertices[0, p * 6 : p * 6 + len(pts)] = pts
        planes[p, : len(pts)] = np.arange(p * 6, p * 6 + len(pts))
    depths = np.full((1, n_planes * 6), 3.0)
    out = render_planar_maps(vertices, depths, planes, height, width)
    grid = np.stack(np.meshgrid(np.arange(width), np.arange(height)), axis=-1).reshape(-1, 2)
    checked_interior = 0
    for p, pts in enumerate(polys):
        cv_mask = np.zeros((height, width), np.uint8)
        cv2.fillPoly(cv_mask, [pts.astype(np.int32)], 1)
        dist = np.min(
            [
                _segment_distance(grid.astype(float), pts[i], pts[(i + 1) % len(pts)])
                for i in range(len(pts))
            ],
            axis=0,
        ).reshape(height, width)
        far = dist > 1.0
        np.testing.assert_array_equal(out.masks[0, p][far], cv_mask.astype(bool)[far])
        checked_interior += int((far & out.masks[0, p]).sum())
    assert checked_interior > 150  # the comparison is not vacuous
    assert np.all(out.visible_area == out.area)  # non-overlapping: nothing hidden


# ---------------------------------------------------------------------------------------------
# known geometry


def _squares(depth_a, depth_b, order_ab=True):
    """Square A covers centres [2, 12)^2, square B [7, 17)^2: overlap 5 x 5 = 25 pixels."""
    sq_a = [[2, 2], [12, 2], [12, 12], [2, 12]]
    sq_b = [[7, 7], [17, 7], [17, 17], [7, 17]]
    pts = sq_a + sq_b if order_ab else sq_b + sq_a
    da, db = [depth_a] * 4, [depth_b] * 4
    vertices = np.array([pts], float)
    depths = np.array([da + db if order_ab else db + da], float)
    return vertices, depths, np.array([[0, 1, 2, 3], [4, 5, 6, 7]])


@pytest.mark.parametrize("order_ab", [True, False])
def test_nearer_plane_wins_and_hidden_fraction_is_overlap(order_ab):
    vertices, depths, planes = _squares(5.0, 2.0, order_ab)  # B is nearer
    out = render_planar_maps(vertices, depths, planes, 20, 20)
    a, b = (0, 1) if order_ab else (1, 0)
    np.testing.assert_array_equal(out.area[0], [100, 100])
    assert out.visible_area[0, a] == 75 and out.visible_area[0, b] == 100
    assert out.hidden_fraction[0, a] == pytest.approx(0.25)
    assert out.hidden_fraction[0, b] == 0.0
    assert np.all(out.planar_map[0, 7:17, 7:17] == b)
    assert np.all(out.depth[0, 7:17, 7:17] == 2.0)
    assert np.all(out.depth[0, 2:7, 2:12] == 5.0)
    assert np.all(out.planar_map[0, :2] == -1) and np.all(np.isposinf(out.depth[0, :2]))
    labels = planar_map_to_labels(out.planar_map)
    assert labels.dtype == np.uint8
    np.testing.assert_array_equal(labels, out.planar_map + 1)


def test_equal_depth_tie_goes_to_lower_index():
    vertices, depths, planes = _squares(4.0, 4.0)
    out = render_planar_maps(vertices, depths, planes, 20, 20)
    assert np.all(out.planar_map[0, 7:12, 7:12] == 0)
    np.testing.assert_array_equal(out.visible_area[0], [100, 75])


def test_shared_edges_cover_each_pixel_once():
    """Four triangles fanning a square from its centre tile it with no gap or double count."""
    corners = [[1.5, 2.0], [13.0, 2.0], [13.0, 11.5], [1.5, 11.5]]
    vertices = np.array([[*corners, [7.25, 6.75]]])
    planes = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    out = render_planar_maps(vertices, np.full((1, 5), 2.0), planes, 16, 16)
    union = out.masks[0].sum(axis=0)
    assert union.max() == 1
    assert union.sum() == 11 * 10  # centres u in [2, 13), v in [2, 12)
    np.testing.assert_array_equal(out.visible_area, out.area)


def test_sloped_plane_depth():
    vertices = np.array([[[0, 0], [10, 0], [10, 10], [0, 10]]], float)
    depths = 1 + 0.5 * vertices[..., 0] + 0.25 * vertices[..., 1]
    out = render_planar_maps(vertices, depths, np.array([[0, 1, 2, 3]]), 10, 10)
    v, u = np.mgrid[0:10, 0:10]
    np.testing.assert_allclose(out.depth[0], 1 + 0.5 * u + 0.25 * v, rtol=1e-6)


# ---------------------------------------------------------------------------------------------
# degenerate input


def _one_plane(points, depth=2.0):
    vertices = np.array([points], float)
    depths = np.full((1, len(points)), depth)
    return vertices, depths, np.array([list(range(len(points)))])


@pytest.mark.parametrize(
    "points",
    [
        [[2, 2], [8, 8], [5, 5]],  # collinear
        [[3, 3], [3, 3], [3, 3]],  # coincident
        [[0, 4], [9, 4], [5, 4], [2, 4]],  # horizontal line
        [[4, 0], [4, 9], [4, 3]],  # vertical line through centres
    ],
)
def test_degenerate_planes_use_mean_depth(points):
    vertices, depths, planes = _one_plane(points)
    depths[0, 0] = 4.0
    coef, drawable = plane_depth_coefficients(vertices, depths, planes)
    assert drawable[0, 0]
    np.testing.assert_allclose(coef[0, 0], [0, 0, depths.mean()])
    out = render_planar_maps(vertices, depths, planes, 10, 10)
    check_contract(out, 1, 1, 10, 10)
    assert out.area[0, 0] <= 10  # a line covers (almost) no centre
    assert np.all(out.depth[out.planar_map >= 0] == np.float32(depths.mean()))
    assert_matches_reference(out, vertices, depths, planes, 10, 10)


@pytest.mark.parametrize(
    "points",
    [
        [[0, 0], [3, 1], [0.3, 0.1]],  # on y = x / 3 but for the rounding of 0.3 and 0.1
        [[0.1, 0.3], [0.2, 0.6], [0.3, 0.9], [0.7, 2.1]],  # on y = 3 x, rounded
        [[0, 0], [3e140, 1e140], [0.3e140, 0.1e140]],  # the same at 1e140
        [[1, 1], [2, 2], [1e150, 1e150]],  # collinear with a far vertex
        [[0, 0], [3e-9, 1e-9], [0.3e-9, 0.1e-9]],  # the same at 1e-9
        [[5, 7], [5 + 2**-30, 7 + 3 * 2**-30], [5 + 2**-27, 7 + 3 * 2**-27]],  # tiny, exact
    ],
)
def test_collinear_to_rounding_is_degenerate(points):
    """Vertices collinear but for float rounding (the exact plane would be an artefact of the
    rounding, with slopes up to ~1e16) count as degenerate, whatever the scale of x or y."""
    vertices, depths, planes = _one_plane(points)
    depths[0] = np.arange(1, len(points) + 1)
    for axis_scale in [(1.0, 1.0), (2.0**-40, 1.0), (1.0, 2.0**-300), (3.0, 1.0)]:
        if np.abs(vertices * axis_scale).max() > 1e150:
            continue
        coef, drawable = plane_depth_coefficients(vertices * axis_scale, depths, planes)
        assert drawable[0, 0]
        np.testing.assert_allclose(coef[0, 0], [0, 0, depths.mean()], rtol=1e-15, atol=0)
    out = render_planar_maps(vertices, depths, planes, 10, 10)
    assert out.area[0, 0] <= 10
    assert np.all(out.depth[out.planar_map >= 0] == np.float32(depths.mean()))


@pytest.mark.parametrize(
    ("points", "area"),
    [
        ([[-30, -30], [-20, -30], [-20, -20]], 0),  # fully left-above
        ([[40, 2], [50, 2], [50, 8]], 0),  # fully right
        ([[2, 40], [8, 40], [8, 60]], 0),  # fully below
        ([[-5, -5], [5, -5], [5, 5], [-5, 5]], 25),  # partly off-image: centres [0, 5)^2
        ([[-1e9, -1e9], [1e9, -1e9], [1e9, 1e9], [-1e9, 1e9]], 100),  # huge: the whole image
        ([[5, 5], [1e12, 5], [5, 1e12]], 25),  # huge triangle's corner: centres [5, 10)^2
        ([[-1e300, 0], [1e300, 0], [0, 1e300]], 0),  # beyond the 1e150 limit: invalid
    ],
)
def test_off_image_and_huge_polygons(points, area):
    vertices, depths, planes = _one_plane(points)
    out = render_planar_maps(vertices, depths, planes, 10, 10)
    check_contract(out, 1, 1, 10, 10)
    assert out.area[0, 0] == area
    assert out.visible_area[0, 0] == area
    assert np.all(out.depth[out.planar_map >= 0] == 2.0)


def test_huge_sloped_plane_stays_finite():
    vertices = np.array([[[-1e9, -1e9], [1e9, -1e9], [0, 1e9]]])
    depths = np.array([[1.0, 1e9, 5.0]])
    out = render_planar_maps(vertices, depths, np.array([[0, 1, 2]]), 8, 8)
    assert out.area[0, 0] == 64 and np.all(np.isfinite(out.depth))
    assert_matches_reference(out, vertices, depths, np.array([[0, 1, 2]]), 8, 8)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", ["x", "y", "depth"])
def test_non_finite_vertices_are_invalid(bad, where):
    vertices, depths, planes = _squares(5.0, 2.0)
    if where == "depth":
        depths[0, 5] = bad
    else:
        vertices[0, 5, 0 if where == "x" else 1] = bad
    out = render_planar_maps(vertices, depths, planes, 20, 20)
    check_contract(out, 1, 2, 20, 20)
    np.testing.assert_array_equal(out.area[0], [100, 0])
    np.testing.assert_array_equal(out.visible_area[0], [100, 0])
    np.testing.assert_array_equal(out.hidden_fraction[0], [0.0, 1.0])
    coef, drawable = plane_depth_coefficients(vertices, depths, planes)
    np.testing.assert_array_equal(drawable[0], [True, False])
    assert np.all(np.isnan(coef[0, 1]))


def test_valid_and_active_masks():
    vertices, depths, planes = _squares(5.0, 2.0)
    out = render_planar_maps(
        vertices, depths, planes, 20, 20, valid=np.array([[True] * 7 + [False]])
    )
    np.testing.assert_array_equal(out.area[0], [100, 0])
    out = render_planar_maps(vertices, depths, planes, 20, 20, active=np.array([[False, True]]))
    np.testing.assert_array_equal(out.area[0], [0, 100])
    assert out.hidden_fraction[0, 0] == 1.0


def test_padded_planes_and_empty_batch():
    vertices, depths, _ = _squares(5.0, 2.0)
    planes = np.array([[0, 1, 2, 3, -1], [4, 5, 6, -1, -1]])
    out = render_planar_maps(vertices, depths, planes, 20, 20)
    assert out.area[0, 0] == 100 and 0 < out.area[0, 1] < 100
    empty = render_planar_maps(vertices[:0], depths[:0], planes, 5, 6)
    check_contract(empty, 0, 2, 5, 6)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"vertices": np.zeros((1, 4, 3))}, "vertices must have shape"),
        ({"depths": np.zeros((1, 5))}, "depths must have shape"),
        ({"planes": np.array([[0, 1, 4]])}, r"keypoint indices in \[0, K=4\)"),
        ({"planes": np.array([[0, -2, 1]])}, "keypoint indices"),
        ({"planes": np.array([[0, -1, 1, 2]])}, "padded with -1 only at the end"),
        ({"planes": np.array([[0, 1, -1, -1]])}, "at least 3 real vertices"),
        ({"planes": np.array([[0.0, 1.0, 2.0]])}, "integer array"),
        ({"planes": np.array([[0, 1]])}, "V >= 3"),
        ({"valid": np.ones((1, 3), bool)}, "valid must be a bool array"),
        ({"valid": np.ones((1, 4))}, "valid must be a bool array"),
        ({"active": np.ones((2, 1), bool)}, "active must be a bool array"),
        ({"height": 0}, "height must be in"),
        ({"width": 2.5}, "width must be an integer"),
    ],
)
def test_bad_input_errors(kwargs, message):
    args = {
        "vertices": np.zeros((1, 4, 2)),
        "depths": np.ones((1, 4)),
        "planes": np.array([[0, 1, 2, 3]]),
        "height": 4,
        "width": 4,
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        render_planar_maps(**args)


def test_labels_reject_out_of_range():
    with pytest.raises(ValueError, match="plane indices in"):
        planar_map_to_labels(np.array([[300]]))


# ---------------------------------------------------------------------------------------------
# property test

_SPECIAL = [np.nan, np.inf, -np.inf, 1e9, -1e9, 1e6, -40.0, 60.0, 1e200]


_DEPTH_SPECIAL = [np.nan, np.inf, 3.0, 1e9]


@st.composite
def _hulls(draw):
    """Hulls sharing keypoints on a quarter-pixel grid over and around a 12 x 12 image (so
    centres fall on edges), with a few extreme or non-finite values and collinear planes."""
    n_batch = draw(st.integers(1, 2))
    n_kp = draw(st.integers(3, 7))
    n_planes = draw(st.integers(1, 4))
    max_v = draw(st.integers(3, 6))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    vertices = rng.integers(-16, 65, (n_batch, n_kp, 2)) / 4
    depths = rng.uniform(0.5, 20, (n_batch, n_kp))
    for _ in range(draw(st.integers(0, 3))):
        b, k = draw(st.integers(0, n_batch - 1)), draw(st.integers(0, n_kp - 1))
        vertices[b, k, draw(st.integers(0, 1))] = draw(st.sampled_from(_SPECIAL))
    for _ in range(draw(st.integers(0, 2))):
        b, k = draw(st.integers(0, n_batch - 1)), draw(st.integers(0, n_kp - 1))
        depths[b, k] = draw(st.sampled_from(_DEPTH_SPECIAL))
    planes = np.full((n_planes, max_v), -1)
    repeats = draw(st.booleans())  # allow repeated vertices within a plane
    for p in range(n_planes):
        n = int(rng.integers(3, max_v + 1))
        planes[p, :n] = rng.choice(n_kp, n, replace=repeats or n > n_kp)
    if draw(st.booleans()):  # put sample 0's first plane on a line
        idx = planes[0][planes[0] >= 0]
        step = draw(st.sampled_from([(1.0, 1.0), (0.5, 0.0), (0.0, 1.0), (0.0, 0.0)]))
        vertices[0, idx] = vertices[0, idx[:1]] + np.arange(len(idx))[:, None] * np.array(step)
    valid = rng.random((n_batch, n_kp)) > draw(st.sampled_from([0.0, 0.1]))
    active = rng.random((n_batch, n_planes)) > draw(st.sampled_from([0.0, 0.2]))
    return vertices, depths, planes, valid, active


@settings(max_examples=50, deadline=None)
@given(_hulls())
def test_property_random_hulls(hull):
    vertices, depths, planes, valid, active = hull
    size = 12
    out = render_planar_maps(vertices, depths, planes, size, size, valid, active)
    check_contract(out, vertices.shape[0], planes.shape[0], size, size)
    assert_matches_reference(out, vertices, depths, planes, size, size, valid, active)
