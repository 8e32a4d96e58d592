"""Appearance of the synthetic images: plane-class textures, shading, backgrounds, decorations.

Conventions (they hold for every function in this module):

* Images are float32 ``(N, H, W, 3)`` RGB in [0, 1] until the generator quantises them.
* A *plane class* groups the planes that look alike: a plane and its mirror (names that differ
  only by a ``left`` <-> ``right`` token, e.g. the car's ``left`` and ``right`` sides, class
  ``side``) share one class, so only context tells them apart (why the paper needs CoordConv).
  Every other plane is its own class.
* A class has a fixed style per (category, class): a base and a second colour, a pattern kind
  (stripes, checker, grid, waves), a frequency and direction, derived deterministically from
  the names (``zlib.crc32``), so the look of a class never depends on the seed. Per instance
  the colours are jittered, the pattern phase is random and the frequency varies by a few
  percent -- identically for every plane of one class.
* Textures are *solid*: a function of the canonical 3D point under the pixel (recovered from
  the z-buffer depth), with x negated on the planes of the object's left half, so mirror planes
  get mirror-image patterns and the texture sticks to the object when it turns.
* Shading is Lambertian with an ambient term, with the plane normal oriented toward the camera
  (open hulls such as the chair show both faces of a plane).
* Decorations (car wheels and windows, chair and table legs, tv bezel) paint keypoint-anchored
  discs and bars onto given plane classes; they are listed for both sides.
* Everything is vectorised over the batch (flat object-pixel arrays with per-(instance, plane)
  tables); the only loop over pixels is the small numba kernel that paints background blobs.
"""

from __future__ import annotations

import colorsys
import zlib
from typing import NamedTuple

import numba
import numpy as np

__all__ = [
    "DECORATIONS",
    "ClassStyles",
    "Decoration",
    "InstanceStyles",
    "backgrounds",
    "class_styles",
    "paint_objects",
    "plane_classes",
    "plane_shading",
    "sample_instance_styles",
    "sample_lights",
    "texture_coefficients",
]

N_KINDS = 4  # pattern kinds: 0 stripes, 1 checker, 2 grid lines, 3 waves
_SIDE_TOKENS = {"left": "right", "right": "left"}


class ClassStyles(NamedTuple):
    """Fixed style of the C plane classes of one category."""

    names: tuple[str, ...]  # (C,)
    base: np.ndarray  # (C, 3) float64 RGB in [0, 1]
    second: np.ndarray  # (C, 3) float64 RGB in [0, 1]
    kind: np.ndarray  # (C,) int64 in [0, N_KINDS)
    freq: np.ndarray  # (C,) cycles per object size (template bounding-box diagonal)
    direction: np.ndarray  # (C, 2, 3) two unit directions in canonical space


class InstanceStyles(NamedTuple):
    """Per-instance draws of the class styles (N instances, C classes)."""

    base: np.ndarray  # (N, C, 3) jittered base colours
    second: np.ndarray  # (N, C, 3) jittered second colours
    freq: np.ndarray  # (N, C)
    phase: np.ndarray  # (N, C, 2) radians


class Decoration(NamedTuple):
    """Discs (a == b) or bars between keypoints, painted onto some plane classes."""

    segments: tuple[tuple[str, str], ...]  # keypoint-name pairs, both sides listed
    half_width: float  # metres
    classes: tuple[str, ...]  # plane classes painted on
    colour: tuple[float, float, float]  # RGB in [0, 1]


def _both(pairs: tuple[tuple[str, str], ...]) -> tuple[tuple[str, str], ...]:
    mirrored = tuple((a.replace("left", "right"), b.replace("left", "right")) for a, b in pairs)
    return pairs + mirrored


DECORATIONS: dict[str, tuple[Decoration, ...]] = {
    "car": (
        Decoration(_both((("upper_left_rearwindow", "upper_left_windshield"),)), 0.4,
                   ("side",), (0.16, 0.2, 0.27)),
        Decoration((("upper_left_windshield", "upper_right_windshield"),), 0.42,
                   ("front",), (0.16, 0.2, 0.27)),
        Decoration((("upper_left_rearwindow", "upper_right_rearwindow"),), 0.32,
                   ("back",), (0.16, 0.2, 0.27)),
        Decoration(_both((("left_back_wheel",) * 2, ("left_front_wheel",) * 2)), 0.34,
                   ("side",), (0.08, 0.08, 0.09)),
        Decoration(_both((("left_back_wheel",) * 2, ("left_front_wheel",) * 2)), 0.15,
                   ("side",), (0.62, 0.63, 0.66)),
    ),
    "chair": (
        Decoration(_both((("leg_lower_left", "seat_lower_left"),
                          ("leg_upper_left", "back_upper_left"))), 0.025,
                   ("side",), (0.22, 0.14, 0.08)),
    ),
    "diningtable": (
        Decoration(_both((("leg_lower_left", "top_lower_left"),
                          ("leg_upper_left", "top_upper_left"))), 0.045,
                   ("front", "back", "side"), (0.25, 0.16, 0.09)),
        Decoration((*_both((("top_lower_left", "top_upper_left"),)),
                    ("top_lower_left", "top_lower_right"), ("top_upper_left", "top_upper_right")),
                   0.07, ("front", "back", "side"), (0.3, 0.2, 0.12)),
    ),
    "tvmonitor": (
        Decoration((("front_bottom_left", "front_bottom_right"),
                    ("front_top_left", "front_top_right"),
                    ("front_bottom_left", "front_top_left"),
                    ("front_bottom_right", "front_top_right")), 0.03,
                   ("screen",), (0.07, 0.07, 0.08)),
    ),
    "sofa": (),
}


def _mirror_name(name: str) -> str:
    return "_".join(_SIDE_TOKENS.get(t, t) for t in name.split("_"))


def plane_classes(plane_names: tuple[str, ...]) -> tuple[np.ndarray, tuple[str, ...]]:
    """Plane classes of a category's planes.

    Args:
        plane_names: (P,) the category's plane names in hull order.

    Returns:
        ``(class_of_plane (P,) int64, class_names (C,))``: mirror pairs (names differing by
        left <-> right tokens) share the class whose name has that token replaced by ``side``;
        classes are numbered in order of first appearance.
    """
    names = set(plane_names)
    class_names: list[str] = []
    out = np.empty(len(plane_names), dtype=np.int64)
    for p, name in enumerate(plane_names):
        mirror = _mirror_name(name)
        if mirror != name and mirror in names:
            cname = "_".join("side" if t in _SIDE_TOKENS else t for t in name.split("_"))
        else:
            cname = name
        if cname not in class_names:
            class_names.append(cname)
        out[p] = class_names.index(cname)
    return out, tuple(class_names)


def class_styles(category: str, class_names: tuple[str, ...]) -> ClassStyles:
    """Deterministic style of each plane class of ``category`` (independent of any seed).

    Hues are spread evenly over the classes of a category (from a per-category start), pattern
    kinds cycle, so classes of one category differ in both colour and texture.
    """
    c = len(class_names)
    rng = np.random.default_rng(zlib.crc32(category.encode()))
    hue0 = rng.random()
    kind0 = int(rng.integers(N_KINDS))
    base = np.empty((c, 3))
    second = np.empty((c, 3))
    kind = np.empty(c, dtype=np.int64)
    freq = np.empty(c)
    direction = np.empty((c, 2, 3))
    for j, cname in enumerate(class_names):
        r = np.random.default_rng(zlib.crc32(f"{category}/{cname}".encode()))
        hue = (hue0 + j / c + 0.05 * r.standard_normal()) % 1.0
        sat, val = r.uniform(0.45, 0.8), r.uniform(0.6, 0.9)
        base[j] = colorsys.hsv_to_rgb(hue, sat, val)
        second[j] = colorsys.hsv_to_rgb((hue + r.uniform(-0.06, 0.06)) % 1.0,
                                        min(1.0, sat + 0.15), val * r.uniform(0.45, 0.65))
        kind[j] = (kind0 + j) % N_KINDS
        freq[j] = r.uniform(3.0, 7.0)
        d = r.standard_normal((2, 3))
        d[0] /= np.linalg.norm(d[0])
        d[1] -= d[0] * (d[1] @ d[0])
        d[1] /= np.linalg.norm(d[1])
        direction[j] = d
    return ClassStyles(tuple(class_names), base, second, kind, freq, direction)


def sample_instance_styles(
    styles: ClassStyles, n: int, rng: np.random.Generator, colour_jitter: float = 0.1
) -> InstanceStyles:
    """Per-instance colour jitter (multiplicative, per channel), frequency and phase per class."""
    c = len(styles.names)
    gain = 1.0 + colour_jitter * rng.standard_normal((n, 1, 1))  # brightness
    tint = 1.0 + 0.5 * colour_jitter * rng.standard_normal((n, c, 3))
    base = np.clip(styles.base[None] * gain * tint, 0.0, 1.0)
    second = np.clip(styles.second[None] * gain * tint, 0.0, 1.0)
    freq = styles.freq[None] * (1.0 + 0.08 * rng.standard_normal((n, c)))
    phase = rng.uniform(0.0, 2.0 * np.pi, (n, c, 2))
    return InstanceStyles(base, second, freq, phase)


def sample_lights(
    n: int, rng: np.random.Generator, jitter: float = 0.35
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(direction (n, 3), ambient (n,), diffuse (n,))``: unit vectors toward the light in the
    camera frame, roughly from above the camera (toward -y, -z), jittered."""
    d = np.array([0.0, -0.6, -1.0])[None] + jitter * rng.standard_normal((n, 3))
    d[:, 2] = -np.abs(d[:, 2]) - 0.2  # keep the light on the camera's side
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ambient = rng.uniform(0.3, 0.5, n)
    diffuse = rng.uniform(0.5, 0.75, n)
    return d, ambient, diffuse


def plane_shading(
    normals: np.ndarray, light: np.ndarray, ambient: np.ndarray, diffuse: np.ndarray
) -> np.ndarray:
    """Lambertian shade ``(N, P)`` of planes with camera-frame normals ``(N, P, 3)``.

    Normals are first oriented toward the camera (negative z), so a plane seen from either side
    is lit as the face the camera sees.
    """
    n = normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
    n = np.where(n[..., 2:3] > 0, -n, n)
    cos = np.einsum("npc,nc->np", n, light)
    return ambient[:, None] + diffuse[:, None] * np.maximum(cos, 0.0)


def _smooth_field(rng: np.random.Generator, n: int, size: int, grid: int, ch: int) -> np.ndarray:
    """``(n, size, size, ch)`` float32 bilinear upsampling of a random ``grid x grid`` field."""
    g = rng.random((n, ch, grid, grid), dtype=np.float32)
    pos = np.linspace(0.0, grid - 1.0, size)
    i0 = np.minimum(pos.astype(np.int64), grid - 2)
    w = pos - i0
    up = np.zeros((size, grid), dtype=np.float32)
    up[np.arange(size), i0] = 1.0 - w
    up[np.arange(size), i0 + 1] = w
    return np.ascontiguousarray((up @ g @ up.T).transpose(0, 2, 3, 1))  # (n, H, W, ch)


@numba.njit(cache=True)
def _paint_blobs(img, cx, cy, rad, aspect, present, colour):
    """Paints soft-edged ellipses (centre, radius in pixels) in order, in place.

    Pixel (u, v) is at distance ``hypot((u - cx) * aspect, (v - cy) / aspect)``; the opacity
    ramps linearly from 1 to 0 over 1.5 px around ``rad``.
    """
    n, height, width, _ = img.shape
    for b in range(n):
        for k in range(cx.shape[1]):
            if not present[b, k]:
                continue
            reach = rad[b, k] + 1.5
            u0 = max(int(np.floor(cx[b, k] - reach / aspect[b, k])), 0)
            u1 = min(int(np.ceil(cx[b, k] + reach / aspect[b, k])), width - 1)
            v0 = max(int(np.floor(cy[b, k] - reach * aspect[b, k])), 0)
            v1 = min(int(np.ceil(cy[b, k] + reach * aspect[b, k])), height - 1)
            for v in range(v0, v1 + 1):
                dy = (v - cy[b, k]) / aspect[b, k]
                for u in range(u0, u1 + 1):
                    dx = (u - cx[b, k]) * aspect[b, k]
                    a = (rad[b, k] - np.sqrt(dx * dx + dy * dy)) / 1.5 + 0.5
                    if a <= 0.0:
                        continue
                    a = min(a, 1.0)
                    for ch in range(3):
                        img[b, v, u, ch] += a * (colour[b, k, ch] - img[b, v, u, ch])


def backgrounds(n: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, size, size, 3)`` float32 clutter: a smooth colour field, random image-space
    stripes, soft blobs of random colours and fine grain, different per image."""
    f32 = np.float32
    yy, xx = (np.mgrid[0:size, 0:size] / size).astype(f32)  # (H, W)
    img = f32(0.15) + f32(0.7) * _smooth_field(rng, n, size, 4, 3)  # (n, H, W, 3)
    grey = img.mean(axis=-1, keepdims=True)
    img = grey + rng.uniform(0.25, 0.8, (n, 1, 1, 1)).astype(f32) * (img - grey)  # desaturate
    # stripes
    theta = rng.uniform(0.0, np.pi, n)
    freq = 2.0 * np.pi * rng.uniform(2.0, 9.0, n)
    amp = rng.uniform(0.0, 0.5, n) * (rng.random(n) < 0.7)
    phase = rng.uniform(0.0, 2.0 * np.pi, n)
    kx = (freq * np.cos(theta)).astype(f32)[:, None, None]
    ky = (freq * np.sin(theta)).astype(f32)[:, None, None]
    wave = np.sin(kx * xx + ky * yy + phase.astype(f32)[:, None, None])  # (n, H, W)
    stripe_col = (amp[:, None] * (rng.random((n, 3)) - 0.5)).astype(f32)  # (n, 3)
    img += wave[..., None] * stripe_col[:, None, None, :]
    # blobs: soft-edged ellipses painted in order
    m = 6
    cx, cy = rng.uniform(-0.1, 1.1, (2, n, m)) * size
    rad = rng.uniform(0.06, 0.3, (n, m)) * size
    aspect = rng.uniform(0.5, 2.0, (n, m))
    present = rng.random((n, m)) < 0.6
    colour = rng.random((n, m, 3))
    colour = (colour.mean(-1, keepdims=True) + 0.6 * (colour - colour.mean(-1, keepdims=True)))
    _paint_blobs(img, cx, cy, rad, aspect, present, colour.astype(f32))
    # grain
    grain = rng.uniform(0.0, 0.05, n).astype(f32)[:, None, None, None]
    img += grain * rng.standard_normal((n, size, size, 1), dtype=f32)
    return np.clip(img, 0.0, 1.0, out=img)


def _pattern(kind: np.ndarray, theta1: np.ndarray, theta2: np.ndarray) -> np.ndarray:
    """Pattern value in [-1, 1] per pixel for the kinds of :data:`N_KINDS`; each kind is only
    evaluated on its own pixels."""
    out = np.empty_like(theta1)
    for k in range(N_KINDS):
        sel = np.flatnonzero(kind == k)
        if sel.size == 0:
            continue
        s1, t2 = np.sin(theta1[sel]), theta2[sel]
        if k == 0:  # stripes
            out[sel] = np.tanh(3.0 * s1)
        elif k == 1:  # checker
            out[sel] = np.tanh(6.0 * s1 * np.sin(t2))
        elif k == 2:  # grid lines
            out[sel] = np.where((np.abs(s1) < 0.22) | (np.abs(np.sin(t2)) < 0.22), -1.0, 1.0)
        else:  # waves
            out[sel] = np.clip(s1 + 0.7 * np.sin(2.0 * t2 + 1.3 * s1), -1.0, 1.0)
    return out


def texture_coefficients(
    rotation: np.ndarray,
    scale: np.ndarray,
    offset: np.ndarray,
    plane_sign: np.ndarray,
    class_of_plane: np.ndarray,
    styles: ClassStyles,
    instance: InstanceStyles,
    object_size: float,
) -> np.ndarray:
    """Per-plane affine maps from camera points to the two pattern phases.

    The solid texture of plane p (class c) has phases ``theta_j = 2 pi f_c d_cj . X' / size +
    phase_cj`` with ``X' = diag(s_p, 1, 1) X_can`` (``s_p`` = -1 on planes of the left half,
    so mirror planes get mirror patterns). With ``X_can = M^T (X_cam - offset) / scale`` this
    is affine in the camera point: ``theta_j = g_j . X_cam + c_j``.

    Args:
        rotation, scale, offset: (N, 3, 3), (N,), (N, 3) placement
            (``X_cam = scale * M X_can + offset``).
        plane_sign: (P,) +-1.
        class_of_plane: (P,) plane class of each plane.
        styles, instance: the category's class styles and their per-instance draws.
        object_size: template bounding-box diagonal (metres).

    Returns:
        (N, P, 2, 4) float32 ``(g_x, g_y, g_z, c)`` per instance, plane and phase.
    """
    d = styles.direction[class_of_plane].copy()  # (P, 2, 3)
    d[..., 0] *= np.asarray(plane_sign, dtype=np.float64)[:, None]  # S_p d
    f = 2.0 * np.pi * instance.freq[:, class_of_plane] / (object_size * scale[:, None])  # (N, P)
    g = f[..., None, None] * np.einsum("nrc,pjc->npjr", rotation, d)  # (N, P, 2, 3)
    c = instance.phase[:, class_of_plane] - np.einsum("npjr,nr->npj", g, offset)  # (N, P, 2)
    return np.concatenate([g, c[..., None]], axis=-1).astype(np.float32)


def _segment_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances ``(M, S)`` of points ``(M, 3)`` to segments with ends ``(M, S, 3)``."""
    ab = b - a
    ax = x[:, None, :] - a
    den = np.maximum(np.einsum("msc,msc->ms", ab, ab), 1e-12)
    t = np.clip(np.einsum("msc,msc->ms", ax, ab) / den, 0.0, 1.0)
    r = ax - t[..., None] * ab
    return np.sqrt(np.einsum("msc,msc->ms", r, r))


def paint_objects(
    image: np.ndarray,
    planar_map: np.ndarray,
    depth: np.ndarray,
    points: np.ndarray,
    scale: np.ndarray,
    coef: np.ndarray,
    base: np.ndarray,
    second: np.ndarray,
    kind: np.ndarray,
    shade: np.ndarray,
    decorations: tuple[tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray], ...] = (),
) -> np.ndarray:
    """Paints the object pixels of ``image`` in place and returns it.

    Args:
        image: (N, H, W, 3) float32 background, overwritten where ``planar_map >= 0``.
        planar_map: (N, H, W) int local plane index, -1 background.
        depth: (N, H, W) camera depth of the front-most plane (pixel units).
        points: (N, K, 3) camera-frame keypoints (pixel units), for the decorations.
        scale: (N,) pixels per metre.
        coef: (N, P, 2, 4) pattern phase maps (:func:`texture_coefficients`).
        base, second: (N, P, 3) the two colours of each plane's pattern.
        kind: (P,) pattern kind of each plane.
        shade: (N, P) Lambertian shade per plane (:func:`plane_shading`).
        decorations: resolved decorations ``(ends_a (S,), ends_b (S,), half_width (metres),
            plane_mask (P,) bool, colour (3,))`` with keypoint indices for the segment ends.
    """
    _, height, width = planar_map.shape
    n_planes = coef.shape[1]
    flat = planar_map.reshape(-1)
    idx = np.flatnonzero(flat >= 0)  # (M,) object pixels
    b, rem = np.divmod(idx, height * width)
    v, u = np.divmod(rem, width)
    p = flat[idx]
    bp = b * n_planes + p  # (M,) flat (instance, plane)
    cam = np.stack([u, v, depth.reshape(-1)[idx]], axis=-1).astype(np.float32)  # (M, 3)
    k = coef.reshape(-1, 2, 4)[bp]  # (M, 2, 4)
    theta = np.einsum("mjc,mc->mj", k[..., :3], cam) + k[..., 3]  # (M, 2)
    t = _pattern(kind[p], theta[:, 0], theta[:, 1])  # (M,)
    w = (0.5 * (t + 1.0))[:, None]
    lo = second.reshape(-1, 3).astype(np.float32)[bp]
    colour = lo + w * (base.reshape(-1, 3).astype(np.float32)[bp] - lo)  # (M, 3)
    for ends_a, ends_b, half_width, plane_mask, deco_colour in decorations:
        sel = np.flatnonzero(plane_mask[p])
        if sel.size == 0:
            continue
        bs = b[sel]
        dist = _segment_distance(
            cam[sel], points[bs[:, None], ends_a[None]], points[bs[:, None], ends_b[None]])
        hw = (half_width * scale[bs]).astype(np.float32)  # (m,) pixels
        alpha = np.clip((hw - dist.min(axis=1)) / np.maximum(0.15 * hw, 0.5) + 0.5, 0.0, 1.0)
        colour[sel] += alpha[:, None] * (np.asarray(deco_colour, np.float32) - colour[sel])
    colour *= shade.reshape(-1).astype(np.float32)[bp][:, None]
    image[b, v, u] = colour
    return image
