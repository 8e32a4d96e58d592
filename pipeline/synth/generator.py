"""The procedural dataset: images of planar objects with keypoints, visibility and planar maps.

Conventions (they hold for every function in this module):

* Keypoints are row vectors: ``keypoints_2d (N, K, 2)`` in pixels (OpenCV pixel-centre
  convention, the image spans [-0.5, size - 0.5]), ``keypoints_3d (N, K, 3)`` in the camera
  frame in pixel units (orthographic: x right, y down, z forward, larger z farther; the mean
  keypoint depth of each sample is 0), and ``keypoints_2d == keypoints_3d[..., :2]`` exactly.
  K and the keypoint order are those of the hull set's category.
* ``segmentation (N, H, W)`` uint8 holds *global* classes: 0 background, global plane p is
  class p + 1 (``hulls.plane_slice(category).start + local plane + 1``), from the z-buffered
  planar map of :func:`pipeline.ops.raster.render_planar_maps` (every plane drawn, front-most wins).
* Visibility (a depth test against the rendered z-buffer): keypoint k at (x, y, z) is visible
  iff it lies inside the image (``-0.5 <= x < W - 0.5`` and the same for y) and at least one of
  the (up to) four pixel centres around it -- columns ``floor(x)`` and ``floor(x) + 1``, rows
  ``floor(y)`` and ``floor(y) + 1``, clipped to the image -- shows background or a surface not
  in front of it: ``depth[v, u] >= z - visibility_tol``. Keypoints lie on plane boundaries,
  so the pixels next to a visible keypoint show one of its own planes (depth close to z),
  another plane behind it, or background; a hidden one has an occluder at all four. A keypoint
  within about a pixel of an occluder's silhouette can count as visible.
* Generation is deterministic: the same seed (an int, or a fresh ``np.random.Generator`` in the
  same state) gives byte-identical arrays; the work runs in chunks of ``chunk_size`` samples.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from typing import Any, NamedTuple

import cv2
import numpy as np

from pipeline.args.synth import SynthConfig
from pipeline.ops.raster import render_planar_maps
from pipeline.synth import appearance, camera, templates

__all__ = ["SynthConfig", "SynthSamples", "generate", "generate_mixed", "visibility_from_depth"]


class SynthSamples(NamedTuple):
    """N generated samples of one category (K keypoints, H x W images)."""

    images: np.ndarray  # (N, H, W, 3) uint8 RGB
    keypoints_2d: np.ndarray  # (N, K, 2) float32 pixels
    visibility: np.ndarray  # (N, K) bool, depth test against the z-buffer
    keypoints_3d: np.ndarray  # (N, K, 3) float32 camera frame, pixel units
    segmentation: np.ndarray  # (N, H, W) uint8 global classes (0 background, plane p -> p + 1)
    category: str


def visibility_from_depth(points: np.ndarray, depth: np.ndarray, tol: float) -> np.ndarray:
    """The visibility rule of the module docstring.

    Args:
        points: (N, K, 3) camera-frame keypoints (x, y pixels; z depth).
        depth: (N, H, W) rendered depth, +inf on background.
        tol: depth tolerance (pixel units).

    Returns:
        (N, K) bool.
    """
    n, height, width = depth.shape
    x, y, z = points[..., 0], points[..., 1], points[..., 2]  # (N, K)
    inside = (x >= -0.5) & (x < width - 0.5) & (y >= -0.5) & (y < height - 0.5)
    fx = np.floor(np.where(inside, x, 0.0)).astype(np.int64)
    fy = np.floor(np.where(inside, y, 0.0)).astype(np.int64)
    rows = np.arange(n)[:, None]
    best = np.full(x.shape, -np.inf)
    for du in (0, 1):
        for dv in (0, 1):
            u = np.clip(fx + du, 0, width - 1)
            v = np.clip(fy + dv, 0, height - 1)
            best = np.maximum(best, depth[rows, v, u])
    return inside & (best >= z - tol)


def _newell_normals(points: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """``(N, P, 3)`` polygon normals (Newell) of ``points (N, K, 3)``, ``planes (P, V)``."""
    idx = np.where(planes >= 0, planes, planes[:, :1])  # pad with the first vertex
    v = points[:, idx]  # (N, P, V, 3)
    return np.cross(v, np.roll(v, -1, axis=2)).sum(axis=2)


class _Category(NamedTuple):
    """Everything about one category that does not change between samples."""

    name: str
    perm: np.ndarray  # (K,) template index of each hull keypoint
    planes: np.ndarray  # (P, V) local keypoint indices, -1 padded
    class_offset: int  # global plane index of local plane 0
    class_of_plane: np.ndarray  # (P,)
    plane_sign: np.ndarray  # (P,) -1 for planes of the object's left half, else +1
    styles: appearance.ClassStyles
    object_size: float
    decorations: tuple


def _resolve(hulls: Any, category: str) -> _Category:
    if category not in hulls.categories:
        raise ValueError(
            f"category {category!r} is not in the hull set; "
            f"expected one of {', '.join(hulls.categories)}")
    if category not in templates.KEYPOINTS:
        raise ValueError(
            f"no synthetic template for category {category!r}; "
            f"expected one of {', '.join(templates.CATEGORIES)}")
    if hulls.num_classes > 256:
        raise ValueError(
            f"the hull set has {hulls.num_classes} classes; uint8 segmentation needs <= 256")
    cat = hulls.categories[category]
    names = templates.KEYPOINTS[category]
    missing = [k for k in cat.keypoints if k not in names]
    if missing:
        raise ValueError(
            f"category {category}: keypoints {', '.join(missing)} of the hull set have no "
            f"synthetic template point; expected names among {', '.join(names)}")
    perm = np.array([names.index(k) for k in cat.keypoints], dtype=np.int64)
    class_of_plane, class_names = appearance.plane_classes(tuple(cat.plane_names))
    template = templates.template(category)
    local = {k: i for i, k in enumerate(cat.keypoints)}
    ordered = template[perm]  # (K, 3) in the hull's keypoint order
    planes = cat.local_planes()
    centre_x = np.array([ordered[row[row >= 0], 0].mean() for row in planes])  # (P,)
    plane_sign = np.where(centre_x < -1e-6 * np.abs(ordered).max(), -1.0, 1.0)
    decorations = []
    for deco in appearance.DECORATIONS.get(category, ()):
        segs = [(local[a], local[b]) for a, b in deco.segments if a in local and b in local]
        mask = np.isin(np.array([class_names[c] for c in class_of_plane]), deco.classes)
        if segs and mask.any():
            ends = np.array(segs, dtype=np.int64)
            decorations.append(
                (ends[:, 0], ends[:, 1], deco.half_width, mask, np.array(deco.colour)))
    return _Category(
        name=category,
        perm=perm,
        planes=planes,
        class_offset=int(hulls.plane_slice(category).start),
        class_of_plane=class_of_plane,
        plane_sign=plane_sign,
        styles=appearance.class_styles(category, class_names),
        object_size=float(np.linalg.norm(template.max(axis=0) - template.min(axis=0))),
        decorations=tuple(decorations),
    )


def _chunk(cat: _Category, m: int, rng: np.random.Generator, cfg: SynthConfig) -> tuple:
    size = cfg.image_size
    shapes = templates.sample_shapes(cat.name, m, rng, cfg.shape_scale)[:, cat.perm]  # (m,K,3)
    views = camera.sample_viewpoints(
        m, rng, tuple(np.deg2rad(cfg.elevation_range)), np.deg2rad(cfg.max_tilt))
    rotation = camera.canonical_to_camera(views)  # (m, 3, 3)
    placed = camera.place_in_image(
        shapes, rotation, rng, size, cfg.fill_range, cfg.translation_jitter,
        cfg.truncation_prob, cfg.truncation_range)
    kp3 = placed.points.astype(np.float32)  # (m, K, 3): rendered exactly as returned
    maps = render_planar_maps(kp3[..., :2], kp3[..., 2], cat.planes, size, size,
                              return_masks=False)

    normals = _newell_normals(shapes, cat.planes) @ rotation.transpose(0, 2, 1)  # (m, P, 3)
    light, ambient, diffuse = appearance.sample_lights(m, rng, cfg.light_jitter)
    shade = appearance.plane_shading(normals, light, ambient, diffuse)  # (m, P)
    instance = appearance.sample_instance_styles(cat.styles, m, rng, cfg.colour_jitter)
    image = appearance.backgrounds(m, size, rng)  # (m, H, W, 3)
    coef = appearance.texture_coefficients(
        rotation, placed.scale, placed.offset, cat.plane_sign, cat.class_of_plane, cat.styles,
        instance, cat.object_size)  # (m, P, 2, 4)
    appearance.paint_objects(
        image, maps.planar_map, maps.depth, kp3, placed.scale, coef,
        instance.base[:, cat.class_of_plane], instance.second[:, cat.class_of_plane],
        cat.styles.kind[cat.class_of_plane], shade, cat.decorations)

    sigma = rng.uniform(*cfg.blur_sigma_range, m)
    noise_std = rng.uniform(*cfg.noise_std_range, m).astype(np.float32)
    noise = rng.standard_normal(image.shape, dtype=np.float32)  # (m, H, W, 3)
    for i in range(m):
        if sigma[i] > 0:
            image[i] = cv2.GaussianBlur(image[i], (0, 0), float(sigma[i]),
                                        borderType=cv2.BORDER_REFLECT)
    image *= np.float32(255.0)
    image += noise_std[:, None, None, None] * noise
    image += np.float32(0.5)  # round half up by truncation below
    out = np.clip(image, 0.0, 255.0, out=image).astype(np.uint8)
    segmentation = np.where(maps.planar_map >= 0, maps.planar_map + (cat.class_offset + 1), 0)
    visibility = visibility_from_depth(kp3, maps.depth, cfg.visibility_tol)
    return out, kp3, visibility, segmentation.astype(np.uint8)


def generate(
    hulls: Any,
    category: str,
    n: int,
    seed: int | np.random.Generator,
    config: SynthConfig | None = None,
) -> SynthSamples:
    """``n`` synthetic samples of ``category``.

    Args:
        hulls: a :class:`pipeline.hulls.HullSet` (uses ``categories[category].keypoints``,
            ``.planes``, ``.plane_names``, ``.local_planes()``, ``plane_slice`` and
            ``num_classes``); its category's keypoints must be template keypoint names.
        category: one of the categories of both ``hulls`` and :data:`templates.CATEGORIES`.
        n: number of samples (>= 0).
        seed: int seed or a ``np.random.Generator`` (consumed).
        config: the knobs; None means ``SynthConfig()``.

    Returns:
        :class:`SynthSamples` with images (n, H, W, 3) uint8, keypoints_2d (n, K, 2) float32,
        visibility (n, K) bool, keypoints_3d (n, K, 3) float32, segmentation (n, H, W) uint8.
    """
    config = SynthConfig() if config is None else config
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"n must be an integer >= 0, got {n!r}")
    cat = _resolve(hulls, category)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    parts = [_chunk(cat, min(config.chunk_size, n - s), rng, config)
             for s in range(0, n, config.chunk_size)]
    size, k = config.image_size, len(cat.perm)
    if not parts:
        return SynthSamples(
            np.zeros((0, size, size, 3), np.uint8), np.zeros((0, k, 2), np.float32),
            np.zeros((0, k), bool), np.zeros((0, k, 3), np.float32),
            np.zeros((0, size, size), np.uint8), category)
    images, kp3, vis, seg = (np.concatenate(a) for a in zip(*parts, strict=True))
    return SynthSamples(images, np.ascontiguousarray(kp3[..., :2]), vis, kp3, seg, category)


def generate_mixed(
    hulls: Any,
    categories: Sequence[str],
    n_per_category: int,
    seed: int,
    config: SynthConfig | None = None,
) -> dict[str, SynthSamples]:
    """``n_per_category`` samples of each category, ``{category: SynthSamples}``.

    Each category gets its own stream seeded by ``(seed, crc32(category))``, so a category's
    samples do not depend on which other categories are asked for.
    """
    return {
        c: generate(hulls, c, n_per_category,
                    np.random.default_rng([int(seed), zlib.crc32(c.encode())]), config)
        for c in categories
    }
