"""Z-buffered planar-map rasteriser: draws the planes of a piecewise planar hull into pixel maps.

Conventions (they hold for every function in this module):

* Keypoints are row vectors. 2D vertices ``(B, K, 2)`` are pixel coordinates in the OpenCV
  convention: the centre of the pixel in column ``u``, row ``v`` is at ``(x, y) = (u, v)``;
  x points right, y points down. Depths ``(B, K)``: the camera looks along +z and smaller z is
  closer, so the front-most plane at a pixel is the one of minimum depth.
* A hull is ``planes``: an integer array ``(P, V)`` of keypoint indices into K, each row one
  plane's polygon in order, padded at the end with -1 (at least 3 real vertices per row).
  ``active`` ``(B, P)`` says which planes exist for each sample (a multi-category batch uses the
  global plane list and each sample only its category's planes); ``valid`` ``(B, K)`` which
  keypoints are defined. A vertex is *invalid* when ``valid`` is False, or its x, y or depth is
  not finite or beyond +-1e150 (no image reaches that far; the bound keeps the edge arithmetic
  finite). A plane is *drawable* for a sample when all its vertices are valid and its depth
  coefficients are finite with magnitude <= 1e300; the renderer also needs it to be active.
  Planes that are not drawable cover nothing.
* Coverage: pixel ``(u, v)`` is inside a plane when its centre is inside the polygon by the
  even-odd rule (self-intersecting polygons are allowed). Tie rule for centres exactly on an
  edge (the top-left rule): an edge from ``(x0, y0)`` to ``(x1, y1)``, named so that
  ``y0 <= y1``, meets row ``v`` when ``y0 <= v < y1`` (horizontal edges never do), at
  ``x = x0 + (v - y0) * (x1 - x0) / (y1 - y0)`` in float64; the sorted crossings
  ``x_0 <= x_1 <= ...`` give spans ``x_2i <= u < x_2i+1``. Equivalently, the centre is inside
  when an odd number of such crossings lie strictly right of it (``x > u``). Centres on a left
  or top boundary are inside, on a right or bottom boundary outside, so polygons that share an
  edge cover each pixel once.
* Depth inside a plane: ``z = a x + b y + c``, the least-squares plane through the plane's
  vertices ``(x, y, z)``, to rounding (so the exact plane of a planar polygon, also when one
  vertex is far from the others or coordinates are huge). The fit is degenerate when the 2D
  vertices are coincident or collinear to rounding, i.e. every triangle of three of them is
  flat. For a triangle, take the corner where ``perm = |e1x e2y| + |e2x e1y|`` is smallest
  (``e1``, ``e2`` the edge vectors from that corner in float64; the first corner in polygon
  order on ties); the triangle is flat when twice its signed area there,
  ``D = e1x e2y - e2x e1y``, has ``|D| <= 1e-12 * perm`` (so D is below ~2000 times its
  rounding error, about 4 eps perm; exactly collinear vertices make flat triangles). The rule
  does not depend on translation or on scaling x or y (each axis separately, up to rounding),
  nor on far-away vertices (a far vertex and two near ones out of line with it make a triangle
  that is not flat). Then ``a = b = 0`` and ``c`` is the mean vertex depth; such a polygon
  covers (almost) no centres.
* Z-buffer: depths are compared in float64; each pixel shows the front-most (minimum depth)
  covering plane, ties going to the lower plane index. The ``depth`` output is float32 (depths
  beyond float32's range saturate to +-inf; ``planar_map`` tells background apart).

Everything for a batch runs in one single-threaded numba call: per drawable plane, a scanline
fill of its bounding box clipped to the image (so off-image or huge polygons cost no more than
the image), with the z-buffer test per covered pixel. The call releases the GIL, so threads
can render separate batches at once (the search does).
"""

from __future__ import annotations

import math
import operator
from typing import NamedTuple

import numba
import numpy as np

__all__ = [
    "PlanarMaps",
    "planar_map_to_labels",
    "plane_depth_coefficients",
    "render_planar_maps",
]

COORD_LIMIT = 1e150  # vertices with |x|, |y| or |z| beyond this are invalid
COEF_LIMIT = 1e300  # planes with |a|, |b| or |c| beyond this are not drawable
DEGENERATE_RTOL = 1e-12  # a triangle is flat when |D| <= DEGENERATE_RTOL * perm (docstring)
FAST_RTOL = 1e-4  # det S > FAST_RTOL * trace(S)**2: normal equations (cond S < ~1e4) ...
FAST_LRATIO = 64.0  # ... and max / min vertex depth terms <= FAST_LRATIO (see _fit_plane)
MAX_IMAGE_SIZE = 1_000_000  # height and width bound (keeps a*u + b*v + c finite)


class PlanarMaps(NamedTuple):
    """Rendered planar maps of a batch of hulls (B samples, P planes, H x W pixels)."""

    planar_map: np.ndarray  # (B, H, W) int32: front-most plane index in [0, P), -1 = background
    depth: np.ndarray  # (B, H, W) float32: depth of the front-most plane, +inf on background
    masks: np.ndarray | None  # (B, P, H, W) bool: each plane's full mask, ignoring occlusion
    area: np.ndarray  # (B, P) int64: pixels in each plane's full mask
    visible_area: np.ndarray  # (B, P) int64: pixels where the plane is front-most
    hidden_fraction: np.ndarray  # (B, P) float64: 1 - visible_area / area; 1.0 where area == 0


# ---------------------------------------------------------------------------------------------
# numba kernels


@numba.njit(cache=True)
def _gather(vertices, depths, planes, nverts, valid, b, p, xs, ys, zs):
    """Copies plane p's vertices of sample b into xs, ys, zs; returns their count, -1 if invalid."""
    n = nverts[p]
    for i in range(n):
        k = planes[p, i]
        x = vertices[b, k, 0]
        y = vertices[b, k, 1]
        z = depths[b, k]
        # `not (|.| <= limit)` is also true for NaN.
        if not (
            valid[b, k]
            and abs(x) <= COORD_LIMIT
            and abs(y) <= COORD_LIMIT
            and abs(z) <= COORD_LIMIT
        ):
            return -1
        xs[i] = x
        ys[i] = y
        zs[i] = z
    return n


@numba.njit(cache=True)
def _fit_plane(xs, ys, zs, n):
    """Least-squares z = a x + b y + c through n vertices; returns (a, b, c, ok).

    Well-conditioned polygons (centred scatter matrix with ``det S > FAST_RTOL * trace(S)**2``
    and no vertex far nearer the origin in depth terms than the others) solve the centred,
    scaled normal equations; all others go to :func:`_fit_plane_triangles`, which also decides
    degeneracy. Both give the least-squares plane to rounding.
    """
    mx = 0.0
    my = 0.0
    mz = 0.0
    for i in range(n):
        mx += xs[i]
        my += ys[i]
        mz += zs[i]
    mx /= n
    my /= n
    mz /= n
    s = 0.0
    for i in range(n):
        s = max(s, abs(xs[i] - mx), abs(ys[i] - my))
    if s > 0.0:
        suu = 0.0
        suw = 0.0
        sww = 0.0
        sut = 0.0
        swt = 0.0
        for i in range(n):
            u = (xs[i] - mx) / s
            w = (ys[i] - my) / s
            t = zs[i] - mz
            suu += u * u
            suw += u * w
            sww += w * w
            sut += u * t
            swt += w * t
        det = suu * sww - suw * suw
        tr = suu + sww
        if det > FAST_RTOL * tr * tr:
            # Condition number of S below ~1 / FAST_RTOL: the normal equations lose at most
            # ~n * eps / FAST_RTOL, and such a polygon is never degenerate (no flat triangles).
            a = (sww * sut - suw * swt) / det / s
            bb = (suu * swt - suw * sut) / det / s
            c = mz - a * mx - bb * my
            # The centroid form has rounding errors ~eps * max_i L_i with L_i the depth terms
            # |z| + |a x| + |b y| at vertex i: fine unless some vertex has far smaller terms
            # (nearer the origin in depth), as with far-away vertices.
            lmin = np.inf
            lmax = 0.0
            for i in range(n):
                li = abs(zs[i]) + abs(a * xs[i]) + abs(bb * ys[i])
                lmin = min(lmin, li)
                lmax = max(lmax, li)
            if lmax <= FAST_LRATIO * lmin:
                return a, bb, c, _coefficients_ok(a, bb, c)
    a, bb, c = _fit_plane_triangles(xs, ys, zs, n, mz)
    return a, bb, c, _coefficients_ok(a, bb, c)


@numba.njit(cache=True)
def _coefficients_ok(a, bb, c):
    """Whether the plane is drawable: |a|, |b|, |c| <= COEF_LIMIT (False for NaN)."""
    return abs(a) <= COEF_LIMIT and abs(bb) <= COEF_LIMIT and abs(c) <= COEF_LIMIT


@numba.njit(cache=True)
def _fit_plane_triangles(xs, ys, zs, n, mean_z):
    """Least-squares plane by Jacobi's formula; (0, 0, mean_z) when every triangle is flat.

    The least-squares solution is the average of the exact planes ``(a_T, b_T, c_T)`` through
    every triangle T of three vertices, weighted by the squared doubled areas ``D_T**2``
    (Jacobi's theorem, from Cauchy-Binet). Per triangle:

    * D from the corner with the smallest ``perm = |e1x e2y| + |e2x e1y|`` (e1, e2 the edge
      vectors from that corner): its rounding error is below ~4 eps * perm there, whatever the
      polygon's scale or how far the other vertices are (the flatness test of the docstring);
    * the triangle's plane from the 2x2 system ``e1 . (a, b) = dz1, e2 . (a, b) = dz2`` by
      Gaussian elimination with scaled partial pivoting (backward stable row by row: the plane
      passes through the vertices to rounding even for slivers, whose tilt the data hardly
      fix, and for edges of very different lengths), and
      ``c_T = z - a_T x - b_T y`` at the corner where those terms are smallest (a far vertex
      does not swamp it). Flat triangles count too (their weight is tiny unless the polygon is
      a sliver anyway), except for planes beyond COEF_LIMIT.

    Sums are scaled by a power of two just above max |D| (exact, no overflow for coordinates up
    to COORD_LIMIT). O(n**3): for the few polygons that the normal equations would get wrong.
    """
    nonflat = False
    w = 0.0
    sa = 0.0
    sb = 0.0
    sc = 0.0
    inv = 1.0  # 2**-ex, the scale of the sums
    dlim = 0.0  # 2**ex: a larger |D| rescales
    ex = -1100
    for i in range(n - 2):
        xi = xs[i]
        yi = ys[i]
        zi = zs[i]
        for j in range(i + 1, n - 1):
            xj = xs[j]
            yj = ys[j]
            zj = zs[j]
            ax = xj - xi  # edge i -> j
            ay = yj - yi
            az = zj - zi
            for k in range(j + 1, n):
                xk = xs[k]
                yk = ys[k]
                zk = zs[k]
                bx = xk - xi  # edge i -> k
                by = yk - yi
                bz = zk - zi
                cx = xk - xj  # edge j -> k
                cy = yk - yj
                cz = zk - zj
                p1 = ax * by  # D = p1 - p2 from corner i, p4 - p3 from j, p5 - p6 from k
                p2 = bx * ay
                p3 = cx * ay
                p4 = ax * cy
                p5 = bx * cy
                p6 = cx * by
                mi = abs(p1) + abs(p2)
                mj = abs(p3) + abs(p4)
                mk = abs(p5) + abs(p6)
                if mi <= mj and mi <= mk:  # e1 = i->j, e2 = i->k
                    d = p1 - p2
                    perm = mi
                    e1x, e1y, e1z, e2x, e2y, e2z = ax, ay, az, bx, by, bz
                elif mj <= mk:  # e1 = j->k, e2 = j->i
                    d = p4 - p3
                    perm = mj
                    e1x, e1y, e1z, e2x, e2y, e2z = cx, cy, cz, -ax, -ay, -az
                else:  # e1 = k->i, e2 = k->j
                    d = p5 - p6
                    perm = mk
                    e1x, e1y, e1z, e2x, e2y, e2z = -bx, -by, -bz, -cx, -cy, -cz
                ad = abs(d)
                if ad >= dlim:  # new scale 2**e > |D|; rescaling by powers of two is exact
                    e = max(math.frexp(ad)[1], -1020)
                    f = math.ldexp(1.0, 2 * (ex - e))
                    w *= f
                    sa *= f
                    sb *= f
                    sc *= f
                    ex = e
                    inv = math.ldexp(1.0, -e)
                    dlim = math.ldexp(1.0, e)
                if ad > DEGENERATE_RTOL * perm:
                    nonflat = True
                if d == 0.0:
                    continue  # no weight
                # The triangle's plane: e1 . (a, b) = e1z, e2 . (a, b) = e2z, eliminating x with
                # scaled partial pivoting (pivot row: larger |ex| / max(|ex|, |ey|)), so a long
                # edge to a far vertex never contaminates a short one.
                if abs(e1x) * max(abs(e2x), abs(e2y)) >= abs(e2x) * max(abs(e1x), abs(e1y)):
                    px, py, pz, qx, qy, qz = e1x, e1y, e1z, e2x, e2y, e2z
                else:
                    px, py, pz, qx, qy, qz = e2x, e2y, e2z, e1x, e1y, e1z
                m = qx / px  # px != 0 as D != 0
                pivot = qy - m * py
                if pivot == 0.0:
                    continue  # only for a flat triangle, to rounding
                tb = (qz - m * pz) / pivot
                ta = (pz - py * tb) / px
                li = abs(zi) + abs(ta * xi) + abs(tb * yi)
                lj = abs(zj) + abs(ta * xj) + abs(tb * yj)
                lk = abs(zk) + abs(ta * xk) + abs(tb * yk)
                if li <= lj and li <= lk:
                    tc = zi - ta * xi - tb * yi
                elif lj <= lk:
                    tc = zj - ta * xj - tb * yj
                else:
                    tc = zk - ta * xk - tb * yk
                if not (abs(ta) <= COEF_LIMIT and abs(tb) <= COEF_LIMIT and abs(tc) <= COEF_LIMIT):
                    continue  # a flat triangle's plane beyond the drawable range (or NaN)
                r = d * inv
                rr = r * r
                w += rr
                sa += rr * ta
                sb += rr * tb
                sc += rr * tc
    if not nonflat:
        return 0.0, 0.0, mean_z
    if w == 0.0:  # every triangle's plane beyond COEF_LIMIT: not drawable
        return np.nan, np.nan, np.nan
    return sa / w, sb / w, sc / w


@numba.njit(cache=True)
def _coefficients_kernel(vertices, depths, planes, nverts, valid, coef, drawable):
    """Fills coef (B, P, 3) and drawable (B, P) for every sample and plane."""
    n_batch = vertices.shape[0]
    n_planes, max_v = planes.shape
    xs = np.empty(max_v)
    ys = np.empty(max_v)
    zs = np.empty(max_v)
    for b in range(n_batch):
        for p in range(n_planes):
            n = _gather(vertices, depths, planes, nverts, valid, b, p, xs, ys, zs)
            a, bb, c, ok = 0.0, 0.0, 0.0, False
            if n > 0:
                a, bb, c, ok = _fit_plane(xs, ys, zs, n)
            if ok:
                coef[b, p, 0] = a
                coef[b, p, 1] = bb
                coef[b, p, 2] = c
            else:
                coef[b, p, :] = np.nan
            drawable[b, p] = ok


@numba.njit(cache=True, nogil=True)
def _render_kernel(
    vertices,
    depths,
    planes,
    nverts,
    valid,
    active,
    with_masks,
    planar_map,
    depth,
    masks,
    area,
    visible_area,
):
    """Rasterises every active, drawable plane of every sample into the preallocated outputs."""
    n_batch, height, width = planar_map.shape
    n_planes, max_v = planes.shape
    xs = np.empty(max_v)
    ys = np.empty(max_v)
    zs = np.empty(max_v)
    xc = np.empty(max_v)  # edge crossings of the current row, sorted
    zbuf = np.empty((height, width))  # float64 z-buffer of the current sample
    for b in range(n_batch):
        zbuf[:, :] = np.inf
        planar_map[b, :, :] = -1
        depth[b, :, :] = np.inf
        for p in range(n_planes):
            area[b, p] = 0
            visible_area[b, p] = 0
        for p in range(n_planes):
            if not active[b, p]:
                continue
            n = _gather(vertices, depths, planes, nverts, valid, b, p, xs, ys, zs)
            if n < 0:
                continue
            a, bb, c, ok = _fit_plane(xs, ys, zs, n)
            if not ok:
                continue
            ymin = ys[0]
            ymax = ys[0]
            for i in range(1, n):
                ymin = min(ymin, ys[i])
                ymax = max(ymax, ys[i])
            # Rows v with ymin <= v < ymax, clipped in float before any int conversion.
            fv0 = max(np.ceil(ymin), 0.0)
            fv1 = min(np.ceil(ymax) - 1.0, height - 1.0)
            if fv0 > fv1:
                continue
            count = 0
            for v in range(int(fv0), int(fv1) + 1):
                y = float(v)
                m = 0
                for i in range(n):
                    j = i + 1 if i + 1 < n else 0
                    # Endpoint 0 is the one of smaller y, so an edge shared by two polygons
                    # (in either direction) gives bit-identical crossings.
                    if ys[i] <= ys[j]:
                        x0, y0, x1, y1 = xs[i], ys[i], xs[j], ys[j]
                    else:
                        x0, y0, x1, y1 = xs[j], ys[j], xs[i], ys[i]
                    if y0 <= y < y1:
                        x = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
                        k = m
                        while k > 0 and xc[k - 1] > x:
                            xc[k] = xc[k - 1]
                            k -= 1
                        xc[k] = x
                        m += 1
                zrow = bb * y + c
                for s in range(0, m - 1, 2):
                    fu0 = max(np.ceil(xc[s]), 0.0)
                    fu1 = min(np.ceil(xc[s + 1]) - 1.0, width - 1.0)
                    if fu0 > fu1:
                        continue
                    u0 = int(fu0)
                    u1 = int(fu1)
                    count += u1 - u0 + 1
                    for u in range(u0, u1 + 1):
                        if with_masks:
                            masks[b, p, v, u] = True
                        z = a * u + zrow
                        if z < zbuf[v, u]:
                            old = planar_map[b, v, u]
                            if old >= 0:
                                visible_area[b, old] -= 1
                            visible_area[b, p] += 1
                            zbuf[v, u] = z
                            planar_map[b, v, u] = p
                            depth[b, v, u] = z
            area[b, p] = count


# ---------------------------------------------------------------------------------------------
# boundary checks


def _check_inputs(vertices, depths, planes, valid, active=None, check_active=False):
    """Validates and converts inputs; returns contiguous float64/int64/bool arrays and nverts."""
    try:
        vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        depths = np.ascontiguousarray(depths, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"vertices and depths must be numeric arrays: {err}") from None
    if vertices.ndim != 3 or vertices.shape[2] != 2:
        raise ValueError(f"vertices must have shape (B, K, 2), got {vertices.shape}")
    n_batch, n_kp = vertices.shape[:2]
    if depths.shape != (n_batch, n_kp):
        raise ValueError(
            f"depths must have shape (B, K) = {(n_batch, n_kp)} to match vertices, "
            f"got {depths.shape}"
        )

    planes = np.asarray(planes)
    if planes.ndim != 2 or not np.issubdtype(planes.dtype, np.integer):
        raise ValueError(
            f"planes must be an integer array (P, V) of keypoint indices, "
            f"got dtype {planes.dtype} and shape {planes.shape}"
        )
    if planes.shape[1] < 3:
        raise ValueError(f"planes must have V >= 3 vertex slots, got shape {planes.shape}")
    planes = np.ascontiguousarray(planes, dtype=np.int64)
    bad = (planes < -1) | (planes >= n_kp)
    if bad.any():
        p = int(np.argwhere(bad)[0, 0])
        raise ValueError(
            f"planes must hold keypoint indices in [0, K={n_kp}) or -1 padding; "
            f"plane {p} is {planes[p].tolist()}"
        )
    real = planes >= 0
    gaps = real[:, 1:] & ~real[:, :-1]
    if gaps.any():
        p = int(np.argwhere(gaps)[0, 0])
        raise ValueError(
            f"planes must be padded with -1 only at the end of a row; "
            f"plane {p} is {planes[p].tolist()}"
        )
    nverts = real.sum(axis=1).astype(np.int64)
    if (nverts < 3).any():
        p = int(np.argmax(nverts < 3))
        raise ValueError(
            f"each plane needs at least 3 real vertices; plane {p} is {planes[p].tolist()}"
        )

    valid = _check_mask(valid, "valid", (n_batch, n_kp), "(B, K)")
    if check_active:
        active = _check_mask(active, "active", (n_batch, planes.shape[0]), "(B, P)")
    return vertices, depths, planes, nverts, valid, active


def _check_mask(mask, name, shape, shape_name):
    if mask is None:
        return np.ones(shape, dtype=np.bool_)
    mask = np.asarray(mask)
    if mask.dtype != np.bool_ or mask.shape != shape:
        raise ValueError(
            f"{name} must be a bool array of shape {shape_name} = {shape}, "
            f"got dtype {mask.dtype} and shape {mask.shape}"
        )
    return np.ascontiguousarray(mask)


def _check_size(value, name):
    try:
        value = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {value!r}") from None
    if not 1 <= value <= MAX_IMAGE_SIZE:
        raise ValueError(f"{name} must be in [1, {MAX_IMAGE_SIZE}], got {value}")
    return value


# ---------------------------------------------------------------------------------------------
# public API


def plane_depth_coefficients(
    vertices: np.ndarray,
    depths: np.ndarray,
    planes: np.ndarray,
    valid: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares depth plane z = a x + b y + c of every plane of every sample.

    Args:
        vertices: (B, K, 2) float pixel coordinates of the keypoints.
        depths: (B, K) float keypoint depths.
        planes: (P, V) int keypoint indices per plane, -1 padded at the end.
        valid: (B, K) bool, which keypoints are defined; None means all.

    Returns:
        coef: (B, P, 3) float64 ``(a, b, c)``; NaN where the plane is not drawable.
        drawable: (B, P) bool, all vertices valid and coefficients finite (see module docstring;
            ``active`` is not considered here).
    """
    vertices, depths, planes, nverts, valid, _ = _check_inputs(vertices, depths, planes, valid)
    n_batch, n_planes = vertices.shape[0], planes.shape[0]
    coef = np.empty((n_batch, n_planes, 3), dtype=np.float64)
    drawable = np.empty((n_batch, n_planes), dtype=np.bool_)
    _coefficients_kernel(vertices, depths, planes, nverts, valid, coef, drawable)
    return coef, drawable


def render_planar_maps(
    vertices: np.ndarray,
    depths: np.ndarray,
    planes: np.ndarray,
    height: int,
    width: int,
    valid: np.ndarray | None = None,
    active: np.ndarray | None = None,
    return_masks: bool = True,
) -> PlanarMaps:
    """Z-buffered rendering of each sample's planes into a planar map, depth map and masks.

    Args:
        vertices: (B, K, 2) float pixel coordinates of the keypoints (module conventions).
        depths: (B, K) float keypoint depths, smaller is closer.
        planes: (P, V) int keypoint indices per plane polygon, -1 padded at the end.
        height: H, image rows, in [1, 1e6].
        width: W, image columns, in [1, 1e6].
        valid: (B, K) bool, which keypoints are defined; None means all.
        active: (B, P) bool, which planes exist for each sample; None means all.
        return_masks: whether to return the (B, P, H, W) full masks (area is always computed).

    Returns:
        PlanarMaps with planar_map (B, H, W) int32, depth (B, H, W) float32, masks
        (B, P, H, W) bool or None, area (B, P) int64, visible_area (B, P) int64 and
        hidden_fraction (B, P) float64 (1.0 for planes covering no pixel).
    """
    height = _check_size(height, "height")
    width = _check_size(width, "width")
    vertices, depths, planes, nverts, valid, active = _check_inputs(
        vertices, depths, planes, valid, active, check_active=True
    )
    n_batch, n_planes = vertices.shape[0], planes.shape[0]

    planar_map = np.empty((n_batch, height, width), dtype=np.int32)
    depth = np.empty((n_batch, height, width), dtype=np.float32)
    if return_masks:
        masks = np.zeros((n_batch, n_planes, height, width), dtype=np.bool_)
    else:
        masks = np.zeros((1, 1, 1, 1), dtype=np.bool_)  # placeholder, never written
    area = np.empty((n_batch, n_planes), dtype=np.int64)
    visible_area = np.empty((n_batch, n_planes), dtype=np.int64)
    _render_kernel(
        vertices,
        depths,
        planes,
        nverts,
        valid,
        active,
        bool(return_masks),
        planar_map,
        depth,
        masks,
        area,
        visible_area,
    )

    hidden_fraction = np.ones((n_batch, n_planes), dtype=np.float64)
    covered = area > 0
    hidden_fraction[covered] = 1.0 - visible_area[covered] / area[covered]
    return PlanarMaps(
        planar_map=planar_map,
        depth=depth,
        masks=masks if return_masks else None,
        area=area,
        visible_area=visible_area,
        hidden_fraction=hidden_fraction,
    )


def planar_map_to_labels(planar_map: np.ndarray) -> np.ndarray:
    """Segmentation labels of a planar map: plane p is class p + 1, background (-1) is 0.

    Args:
        planar_map: (..., H, W) int plane indices in [-1, 254].

    Returns:
        (..., H, W) uint8 labels.
    """
    planar_map = np.asarray(planar_map)
    if planar_map.size and (planar_map.min() < -1 or planar_map.max() > 254):
        raise ValueError(
            f"planar_map must hold plane indices in [-1, 254] to fit uint8 labels, "
            f"got range [{planar_map.min()}, {planar_map.max()}]"
        )
    return (planar_map + 1).astype(np.uint8)
