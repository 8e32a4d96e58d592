"""Keypoint visibility and the ground-truth planar segmentation of a PASCAL3D+ sample.

Visibility (the prepared ``visibility`` column): ``kp_vis`` and defined and inside the bbox
enlarged the way C3DPO's loader does it: every side moved out by ``(bbox_enlarge - 1)`` times
the box's width (left, right) or height (top, bottom), 10 % at the default 1.1 (C3DPO's
``bbox_kp_visibility``, :func:`c3dpo_box_visibility`). This box is not the crop: along the
longer bbox side the crop is tighter, so a visible keypoint may lie slightly outside the network
image.

Ground-truth segmentation (labeled and test samples alike) from the 2D keypoints and the
visibility only, never from ``kp_loc_3d``. Per keypoint of the class (:func:`keypoint_states`):
*seen* when visible (as above) and inside the crop; *truncated* when outside the C3DPO box, the
crop or the source image (its visibility says nothing about occlusion); *occluded* when defined
and neither. Per plane of the hull (:func:`plane_visibility`): *drawn* when all its vertices are
defined (planes with an undefined vertex, e.g. the round top of a rectangular table, do not exist
for the sample and cover nothing); *visible* when drawn, none of its vertices is occluded and at
least one is seen. Each drawn plane's 2D polygon is filled (even-odd rule,
:func:`pipeline.ops.raster.render_planar_maps` masks, no depth). A pixel is then
(:func:`segmentation_from_keypoints`)

- the plane's class (global plane ``p`` -> ``p + 1``) where exactly one visible plane covers it
  and the pixel shows the source image;
- 255 (ignore) where two or more visible planes cover it (their order is unknown without
  depth), where only drawn planes that are not visible cover it (hidden or uncertain), or where
  a drawn plane covers the zero padding outside the source image;
- 0 (background) where no drawn plane covers it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pipeline import UNCERTAIN
from pipeline.hulls import CategoryHull
from pipeline.ops.crop import CropWindow
from pipeline.ops.raster import render_planar_maps

__all__ = [
    "KeypointStates",
    "c3dpo_box_visibility",
    "keypoint_states",
    "plane_visibility",
    "segmentation_from_keypoints",
]


def c3dpo_box_visibility(keypoints: np.ndarray, bbox: np.ndarray, enlarge: float) -> np.ndarray:
    """``(K, 2)`` source pixels -> ``(K,)`` bool: inside the bbox enlarged as C3DPO does.

    Every side moves out by ``(enlarge - 1)`` times the box's width or height (C3DPO's
    ``bbox_kp_visibility`` with ``ctx = 0.1`` at ``enlarge = 1.1``); the border is inside.
    """
    bx, by, bw, bh = (float(v) for v in bbox)
    m = enlarge - 1.0
    x, y = keypoints[:, 0], keypoints[:, 1]
    in_x = (x >= bx - m * bw) & (x <= bx + bw * (1 + m))
    in_y = (y >= by - m * bh) & (y <= by + bh * (1 + m))
    return in_x & in_y


class KeypointStates(NamedTuple):
    """A sample's keypoint states, each ``(k_z,)`` bool (module docstring)."""

    visible: np.ndarray  # the visibility column: kp_vis, defined, inside the C3DPO box
    seen: np.ndarray  # visible and not truncated
    truncated: np.ndarray  # defined, outside the C3DPO box, the crop or the source image


def keypoint_states(
    kp_loc: np.ndarray,
    kp_vis: np.ndarray,
    defined: np.ndarray,
    bbox: np.ndarray,
    enlarge: float,
    window: CropWindow,
    height: int,
    width: int,
) -> KeypointStates:
    """The states of one sample's keypoints.

    Args:
        kp_loc: ``(k_z, 2)`` source pixels; kp_vis, defined: ``(k_z,)`` bool from the file.
        bbox: ``(4,)`` the entry's ``[x, y, w, h]``; enlarge: ``bbox_enlarge``.
        window: the sample's crop; height, width: the source image's size.
    """
    net2 = window.to_network(kp_loc)
    in_box = c3dpo_box_visibility(kp_loc, bbox, enlarge)
    in_crop = np.all((net2 >= -0.5) & (net2 < window.size - 0.5), axis=1)
    in_image = (
        (kp_loc[:, 0] >= -0.5)
        & (kp_loc[:, 0] < width - 0.5)
        & (kp_loc[:, 1] >= -0.5)
        & (kp_loc[:, 1] < height - 0.5)
    )
    visible = kp_vis & defined & in_box
    truncated = defined & ~(in_box & in_crop & in_image)
    return KeypointStates(visible, visible & ~truncated, truncated)


def plane_visibility(
    cat: CategoryHull, defined: np.ndarray, seen: np.ndarray, truncated: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Drawn and visible planes of one sample from its keypoint states.

    Args:
        cat: the category's hull (``s_z`` planes over ``k_z`` keypoints).
        defined, seen, truncated: ``(k_z,)`` bool keypoint states (module docstring).

    Returns:
        ``drawn`` ``(s_z,)`` bool (every vertex defined) and ``visible`` ``(s_z,)`` bool (drawn,
        no vertex occluded, at least one vertex seen).
    """
    member = cat.plane_membership()  # (s_z, k_z)
    occluded = defined & ~seen & ~truncated
    drawn = ~(member & ~defined[None]).any(1)
    visible = drawn & ~(member & occluded[None]).any(1) & (member & seen[None]).any(1)
    return drawn, visible


def segmentation_from_keypoints(
    cat: CategoryHull,
    class_offset: int,
    keypoints_2d: np.ndarray,
    defined: np.ndarray,
    seen: np.ndarray,
    truncated: np.ndarray,
    inside_image: np.ndarray,
) -> np.ndarray:
    """Ground-truth planar segmentation of one sample (rule in the module docstring).

    Args:
        cat: the category's hull.
        class_offset: global planes before the category (``HullSet.class_offset``).
        keypoints_2d: ``(k_z, 2)`` network pixel coordinates (undefined ones are ignored).
        defined, seen, truncated: ``(k_z,)`` bool keypoint states.
        inside_image: ``(H, W)`` bool, pixels that show the source image (not zero padding).

    Returns:
        ``(H, W)`` uint8: 0 background, ``class_offset + p + 1`` for local plane p, 255 ignore.
    """
    height, width = inside_image.shape
    drawn, visible = plane_visibility(cat, defined, seen, truncated)
    maps = render_planar_maps(
        keypoints_2d[None].astype(np.float64),
        np.zeros((1, cat.num_keypoints)),
        cat.local_planes(),
        height,
        width,
        valid=defined[None].astype(bool),
        return_masks=True,
    )
    masks = maps.masks[0]  # (s_z, H, W) full masks, no occlusion
    covered = masks[drawn].any(0)
    n_visible = masks[visible].sum(0)
    labels = np.zeros((height, width), np.uint8)
    labels[covered] = UNCERTAIN
    if visible.any():
        which = np.flatnonzero(visible)[np.argmax(masks[visible], axis=0)]  # first covering
        single = (n_visible == 1) & inside_image
        labels[single] = (class_offset + 1 + which[single]).astype(np.uint8)
    return labels
