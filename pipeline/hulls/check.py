"""Geometric validation of a hull set against 3D templates (the PPH rules, paper sec. 3.3).

Given a 3D template ``(k_z, 3)`` of a category (its mean shape, any units), every plane is
checked for

- **non-planarity**: distances of its vertices to their least-squares plane, reported as the RMS
  and the maximum relative to the plane's diameter (a report, not a violation);
- **intersections**: no two planes may intersect in 3D except along a shared edge (two
  vertices consecutive in both polygons) or at a shared vertex. Each polygon is triangulated by
  ear clipping in its best-fit plane; every triangle pair of the two planes is intersected
  (edge/triangle crossings, coplanar overlaps) and every intersection point farther than
  ``tol`` from the allowed shared set is a violation naming both planes and the nearest
  keypoint.

``tol`` is relative: ``rel_tol`` times the template's bounding-box diagonal.
"""

from __future__ import annotations

from itertools import combinations
from typing import NamedTuple

import numpy as np

from pipeline.hulls.model import CategoryHull, HullSet


class PlaneReport(NamedTuple):
    category: str
    plane: str
    nonplanarity_rms: float  # RMS vertex distance to the LS plane / plane diameter
    nonplanarity_max: float  # max vertex distance to the LS plane / plane diameter


class HullReport(NamedTuple):
    name: str
    violations: list[str]
    planes: list[PlaneReport]
    checked: list[str]  # categories validated against a template
    unchecked: list[str]  # categories without a template (structure only)

    @property
    def ok(self) -> bool:
        return not self.violations


def _plane_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid ``(3,)``, in-plane basis ``(2, 3)`` and unit normal ``(3,)`` of the LS plane."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre)
    return centre, vt[:2], vt[2]


def _signed_area(poly2d: np.ndarray) -> float:
    x, y = poly2d[:, 0], poly2d[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _point_in_triangle(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> bool:
    def cross(o, u, v):
        return (u[0] - o[0]) * (v[1] - o[1]) - (u[1] - o[1]) * (v[0] - o[0])

    d1, d2, d3 = cross(a, b, p), cross(b, c, p), cross(c, a, p)
    return (d1 >= 0 and d2 >= 0 and d3 >= 0) or (d1 <= 0 and d2 <= 0 and d3 <= 0)


def triangulate(poly3d: np.ndarray) -> list[tuple[int, int, int]]:
    """Ear-clipping triangulation of a (near-planar) polygon ``(V, 3)`` -> index triples."""
    _, basis, _ = _plane_frame(poly3d)
    pts = (poly3d - poly3d.mean(axis=0)) @ basis.T
    idx = list(range(len(pts)))
    if _signed_area(pts) < 0:
        idx.reverse()
    tris: list[tuple[int, int, int]] = []
    guard = 0
    while len(idx) > 3 and guard < 1000:
        guard += 1
        for j in range(len(idx)):
            i0, i1, i2 = idx[j - 1], idx[j], idx[(j + 1) % len(idx)]
            a, b, c = pts[i0], pts[i1], pts[i2]
            convex = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) > 1e-12
            if convex and not any(
                _point_in_triangle(pts[k], a, b, c) for k in idx if k not in (i0, i1, i2)
            ):
                tris.append((i0, i1, i2))
                idx.pop(j)
                break
        else:  # no ear (degenerate polygon): fall back to a fan
            break
    tris.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
    return tris


def _segment_triangle(p0, p1, tri, tol) -> list[np.ndarray]:
    """Intersection points of segment p0-p1 with triangle ``(3, 3)``."""
    a, b, c = tri
    n = np.cross(b - a, c - a)
    nn = np.linalg.norm(n)
    if nn < 1e-15:
        return []
    n = n / nn
    d0, d1 = float(np.dot(p0 - a, n)), float(np.dot(p1 - a, n))
    if abs(d0) <= tol and abs(d1) <= tol:  # segment lies in the triangle's plane: clip in 2D
        u = b - a
        u = u / np.linalg.norm(u)
        v = np.cross(n, u)
        t2 = np.array([[np.dot(q - a, u), np.dot(q - a, v)] for q in tri])
        s0, s1 = np.array([np.dot(p0 - a, u), np.dot(p0 - a, v)]), np.array(
            [np.dot(p1 - a, u), np.dot(p1 - a, v)]
        )
        lo, hi = 0.0, 1.0
        orient = np.sign(_signed_area(t2)) or 1.0
        for k in range(3):
            e0, e1 = t2[k], t2[(k + 1) % 3]
            normal = orient * np.array([e1[1] - e0[1], e0[0] - e1[0]])  # outward
            num = float(np.dot(normal, s0 - e0))
            den = float(np.dot(normal, s1 - s0))
            if abs(den) < 1e-15:
                if num > tol * np.linalg.norm(normal):
                    return []
                continue
            t = -num / den
            if den > 0:
                hi = min(hi, t)
            else:
                lo = max(lo, t)
        if lo > hi:
            return []
        return [p0 + (p1 - p0) * t for t in np.linspace(lo, hi, 5)]
    if (d0 > tol and d1 > tol) or (d0 < -tol and d1 < -tol):
        return []
    t = d0 / (d0 - d1) if abs(d0 - d1) > 1e-15 else 0.0
    x = p0 + (p1 - p0) * min(max(t, 0.0), 1.0)
    # barycentric inside test with tolerance
    v0, v1, v2 = b - a, c - a, x - a
    d00, d01, d11 = v0 @ v0, v0 @ v1, v1 @ v1
    d20, d21 = v2 @ v0, v2 @ v1
    den = d00 * d11 - d01 * d01
    if abs(den) < 1e-20:
        return []
    bv = (d11 * d20 - d01 * d21) / den
    bw = (d00 * d21 - d01 * d20) / den
    scale = np.sqrt(max(d00, d11))
    eps = tol / scale
    if bv >= -eps and bw >= -eps and bv + bw <= 1 + eps:
        return [x]
    return []


def _distance_to_segment(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip(np.dot(x - a, ab) / max(float(np.dot(ab, ab)), 1e-30), 0.0, 1.0))
    return float(np.linalg.norm(x - (a + t * ab)))


def _edges(poly: tuple[str, ...]) -> set[frozenset[str]]:
    return {frozenset((poly[i], poly[(i + 1) % len(poly)])) for i in range(len(poly))}


def _pair_violation(
    cat: CategoryHull, template: np.ndarray, p: str, q: str, tol: float
) -> str | None:
    poly_p, poly_q = cat.planes[p], cat.planes[q]
    index = {k: i for i, k in enumerate(cat.keypoints)}
    shared = set(poly_p) & set(poly_q)
    shared_edges = [tuple(e) for e in _edges(poly_p) & _edges(poly_q)]
    allowed_pts = [template[index[k]] for k in shared]
    allowed_segs = [(template[index[a]], template[index[b]]) for a, b in shared_edges]

    def allowed(x: np.ndarray) -> bool:
        if any(np.linalg.norm(x - v) <= tol for v in allowed_pts):
            return True
        return any(_distance_to_segment(x, a, b) <= tol for a, b in allowed_segs)

    xp = template[[index[k] for k in poly_p]]
    xq = template[[index[k] for k in poly_q]]
    for tp in triangulate(xp):
        for tq in triangulate(xq):
            ta, tb = xp[list(tp)], xq[list(tq)]
            points: list[np.ndarray] = []
            for e0, e1 in ((0, 1), (1, 2), (2, 0)):
                points += _segment_triangle(ta[e0], ta[e1], tb, tol)
                points += _segment_triangle(tb[e0], tb[e1], ta, tol)
            points += [0.5 * (u + v) for u, v in combinations(points, 2)]
            for x in points:
                if not allowed(x):
                    nearest = cat.keypoints[int(np.argmin(np.linalg.norm(template - x, axis=1)))]
                    return (
                        f"category {cat.name}: planes {p} and {q} intersect away from a shared "
                        f"edge (near keypoint {nearest})"
                    )
    return None


def _nonplanarity(points: np.ndarray) -> tuple[float, float]:
    centre, _, normal = _plane_frame(points)
    dist = np.abs((points - centre) @ normal)
    diameter = max(float(np.max(np.linalg.norm(points[:, None] - points[None], axis=-1))), 1e-12)
    return float(np.sqrt(np.mean(dist**2)) / diameter), float(dist.max() / diameter)


def check_hulls(
    hulls: HullSet, templates: dict[str, np.ndarray] | None = None, rel_tol: float = 1e-3
) -> HullReport:
    """Validate ``hulls`` against per-category templates ``{category: (k_z, 3)}``.

    Categories without a template are reported as unchecked (their structure was already
    validated when the hull set was parsed).
    """
    templates = templates or {}
    violations: list[str] = []
    planes: list[PlaneReport] = []
    checked, unchecked = [], []
    for name, cat in hulls.categories.items():
        if name not in templates:
            unchecked.append(name)
            continue
        template = np.asarray(templates[name], dtype=np.float64)
        if template.shape != (cat.num_keypoints, 3) or not np.all(np.isfinite(template)):
            violations.append(
                f"category {name}: template must be a finite ({cat.num_keypoints}, 3) array, "
                f"got shape {template.shape}"
            )
            continue
        checked.append(name)
        index = {k: i for i, k in enumerate(cat.keypoints)}
        for pname, poly in cat.planes.items():
            rms, mx = _nonplanarity(template[[index[k] for k in poly]])
            planes.append(PlaneReport(name, pname, rms, mx))
        span = template.max(axis=0) - template.min(axis=0)
        tol = rel_tol * float(np.linalg.norm(span))
        for p, q in combinations(cat.plane_names, 2):
            msg = _pair_violation(cat, template, p, q, tol)
            if msg:
                violations.append(msg)
    return HullReport(hulls.name, violations, planes, checked, unchecked)
