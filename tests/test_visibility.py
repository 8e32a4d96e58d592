"""Visibility with depth reversal, and the segmentation pseudo-labels (agreement.py).

References are per-sample loops that recount occlusion and agreement from the rasteriser's
full masks (independent of the batched code paths).
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.ops.raster import render_planar_maps
from pipeline.pseudo.agreement import UNCERTAIN, PseudoLabels, make_pseudo_labels
from pipeline.pseudo.mc import MCResult
from pipeline.pseudo.visibility import VisibilityResult, estimate_visibility

H = W = 48
# Cube corners i = 4x + 2y + z (bits), faces as ordered quads.
CUBE_PLANES = np.array([[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6],
                        [0, 2, 6, 4], [1, 3, 7, 5]])
CORNERS = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], float) * 2 - 1


def cube_keypoints(angles_deg, size=H, half=None, center=None):
    """(8, 3) cube corners rotated by 'yx' Euler angles: x-y in pixels, z depth."""
    half = size * 0.28 if half is None else half
    center = (size / 2, size / 2) if center is None else center
    x = CORNERS @ Rotation.from_euler("yx", angles_deg, degrees=True).as_matrix().T
    return np.concatenate([x[:, :2] * half + np.asarray(center), x[:, 2:]], axis=1)


def to_classes(planar_map, class_offset):
    return np.where(planar_map >= 0, planar_map + class_offset + 1, 0).astype(np.uint8)


def reference_visibility(kp3d, planes, class_offset, labels, certain, threshold):
    n_batch = kp3d.shape[0]
    direction = np.zeros(n_batch, np.int8)
    visible = np.zeros((n_batch, len(planes)), bool)
    agreement = np.zeros((n_batch, 2))
    for b in range(n_batch):
        per_dir = []
        for j, sign in enumerate([1.0, -1.0]):
            maps = render_planar_maps(kp3d[b:b + 1, :, :2], sign * kp3d[b:b + 1, :, 2],
                                      planes, H, W, return_masks=True)
            pm = maps.planar_map[0]
            vis = np.zeros(len(planes), bool)
            for p in range(len(planes)):
                area = int(maps.masks[0, p].sum())
                shown = int((pm == p).sum())
                vis[p] = area > 0 and (area - shown) / area <= threshold
            hits = 0
            n_cert = 0
            for v in range(H):
                for u in range(W):
                    if certain[b, v, u]:
                        n_cert += 1
                        c = 0 if pm[v, u] < 0 else pm[v, u] + class_offset + 1
                        hits += int(c == labels[b, v, u])
            agreement[b, j] = hits / n_cert if n_cert else np.nan
            per_dir.append(vis)
        rev = agreement[b, 1] > agreement[b, 0]
        direction[b] = -1 if rev else 1
        visible[b] = per_dir[1] if rev else per_dir[0]
    return direction, visible, agreement


def random_batch(seed, n_batch=6):
    rng = np.random.default_rng(seed)
    kp = np.stack([cube_keypoints(rng.uniform(-60, 60, 2)) for _ in range(n_batch)])
    kp[..., :2] += rng.normal(0, 1.5, kp[..., :2].shape)  # non-planar noise
    true_sign = rng.choice([-1.0, 1.0], n_batch)
    gt = render_planar_maps(kp[..., :2], kp[..., 2] * true_sign[:, None], CUBE_PLANES, H, W,
                            return_masks=False)
    labels = to_classes(gt.planar_map, 3)
    flip = rng.random(labels.shape) < 0.1  # label noise
    labels[flip] = rng.integers(0, 12, flip.sum())
    certain = rng.random(labels.shape) < 0.8
    return kp, labels, certain, true_sign


@pytest.mark.parametrize("threshold", [0.5, 0.2])
def test_matches_slow_reference(threshold):
    kp, labels, certain, _ = random_batch(0)
    res = estimate_visibility(kp, CUBE_PLANES, 3, labels, certain, threshold=threshold)
    assert isinstance(res, VisibilityResult)
    direction, visible, agreement = reference_visibility(kp, CUBE_PLANES, 3, labels, certain,
                                                         threshold)
    np.testing.assert_array_equal(res.direction, direction)
    np.testing.assert_array_equal(res.plane_visible, visible)
    np.testing.assert_allclose(res.agreement, agreement, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(res.depths, kp[..., 2] * direction[:, None])
    assert res.direction.dtype == np.int8 and res.plane_visible.dtype == np.bool_


def test_depth_reversal_recovers_true_direction():
    kp, labels, certain, true_sign = random_batch(1, n_batch=8)
    res = estimate_visibility(kp, CUBE_PLANES, 3, labels, certain)
    np.testing.assert_array_equal(res.direction, true_sign.astype(np.int8))
    gt = render_planar_maps(kp[..., :2], kp[..., 2] * true_sign[:, None], CUBE_PLANES, H, W,
                            return_masks=False)
    np.testing.assert_array_equal(res.plane_visible, gt.hidden_fraction <= 0.5)
    assert (res.plane_visible.sum(axis=1) >= 3).all()  # a cube shows 3 faces (+ edge-on ones)


def test_box_seen_from_behind_picks_reversed():
    """The prediction has the box's depth flipped; only the reversed depth explains the labels."""
    kp = cube_keypoints([35, 25])
    truth = render_planar_maps(kp[None, :, :2], kp[None, :, 2], CUBE_PLANES, H, W)
    labels = to_classes(truth.planar_map, 0)
    pred = kp.copy()
    pred[:, 2] *= -1
    res = estimate_visibility(pred[None], CUBE_PLANES, 0, labels)
    assert res.direction.tolist() == [-1]
    assert res.agreement[0, 1] == 1.0 and res.agreement[0, 0] < 0.9
    np.testing.assert_array_equal(res.depths[0], kp[:, 2])
    np.testing.assert_array_equal(res.plane_visible[0], truth.visible_area[0] > 0)
    # the same box predicted the right way round keeps its direction
    res = estimate_visibility(kp[None], CUBE_PLANES, 0, labels)
    assert res.direction.tolist() == [1]


def two_squares():
    """Plane 0 at x in [4, 24), plane 1 at x in [14, 34); plane 0 in front as predicted."""
    xy = np.array([[4, 4], [24, 4], [24, 24], [4, 24], [14, 4], [34, 4], [34, 24], [14, 24]],
                  float)
    z = np.array([1.0] * 4 + [2.0] * 4)
    planes = np.array([[0, 1, 2, 3], [4, 5, 6, 7]])
    return xy, z, planes


def test_ties_and_no_certain_pixels_keep_predicted_direction():
    xy, z, planes = two_squares()
    kp = np.concatenate([xy, z[:, None]], axis=1)[None]
    labels = np.zeros((1, H, W), np.uint8)  # only background: both directions agree equally
    res = estimate_visibility(kp, planes, 0, labels)
    assert res.direction.tolist() == [1] and res.agreement[0, 0] == res.agreement[0, 1]
    res = estimate_visibility(kp, planes, 0, labels, certain=np.zeros((1, H, W), bool))
    assert res.direction.tolist() == [1] and np.isnan(res.agreement).all()


def test_occlusion_threshold_and_empty_planes():
    xy, z, planes = two_squares()  # plane 1 is half hidden behind plane 0 (10 of 20 columns)
    kp = np.concatenate([xy, z[:, None]], axis=1)[None]
    labels = np.zeros((1, H, W), np.uint8)
    assert estimate_visibility(kp, planes, 0, labels).plane_visible.tolist() == [[True, True]]
    res = estimate_visibility(kp, planes, 0, labels, threshold=0.49)
    assert res.plane_visible.tolist() == [[True, False]]
    kp_off = kp.copy()
    kp_off[0, 4:, 0] += 1000  # plane 1 off the image: covers nothing -> occluded
    res = estimate_visibility(kp_off, planes, 0, labels, threshold=1.0)
    assert res.plane_visible.tolist() == [[True, False]]


def test_visibility_input_errors():
    labels = np.zeros((1, H, W), np.uint8)
    with pytest.raises(ValueError, match=r"\(B, K, 3\)"):
        estimate_visibility(np.zeros((1, 8, 2)), CUBE_PLANES, 0, labels)
    with pytest.raises(ValueError, match="uint8"):
        estimate_visibility(np.zeros((1, 8, 3)), CUBE_PLANES, 0, labels.astype(np.int32))
    with pytest.raises(ValueError, match="254"):
        estimate_visibility(np.zeros((1, 8, 3)), CUBE_PLANES, 250, labels)


# ---------------------------------------------------------------------------------------------
# make_pseudo_labels


def mc_result(labels, certain):
    shape = labels.shape
    return MCResult(labels=labels, second=np.zeros(shape, np.uint8),
                    p_value=np.where(certain, 0.0, 1.0).astype(np.float32), certain=certain,
                    mean_prob=np.ones(shape, np.float32))


def square_case():
    xy, z, planes = two_squares()
    pm = render_planar_maps(xy[None], z[None], planes, H, W, return_masks=False).planar_map
    return xy, z, planes, pm


def test_pseudo_labels_constructed_case():
    xy, z, planes, pm = square_case()
    off = 5
    labels = to_classes(pm, off)  # perfect labels: plane 0 -> 6, plane 1 -> 7
    labels[0, 30:40, 30:40] = 7  # plane 1 label where the map shows background: disagrees
    labels[0, 40:44, 0:4] = 2  # a foreign category's plane: always uncertain
    certain = np.ones(labels.shape, bool)
    certain[0, 0:2, :] = False  # MC-uncertain rows
    res = make_pseudo_labels(mc_result(labels, certain), xy[None], z[None],
                             np.array([[True, True]]), planes, off, H, W)
    assert isinstance(res, PseudoLabels)
    np.testing.assert_array_equal(res.planar_map, pm)
    expected = labels.copy()
    expected[0, 0:2, :] = UNCERTAIN
    expected[0, 30:40, 30:40] = UNCERTAIN
    expected[0, 40:44, 0:4] = UNCERTAIN
    np.testing.assert_array_equal(res.labels, expected)
    assert res.removed_mc.tolist() == [2 * W]
    assert res.removed_visibility.tolist() == [0]
    assert res.removed_agreement.tolist() == [100 + 16]


def test_occluded_plane_pixels_become_uncertain():
    xy, z, planes, pm = square_case()
    labels = to_classes(pm, 0)
    certain = np.ones(labels.shape, bool)
    res = make_pseudo_labels(mc_result(labels, certain), xy[None], z[None],
                             np.array([[True, False]]), planes, 0, H, W)
    assert (res.labels[labels == 2] == UNCERTAIN).all()
    keep = labels != 2
    np.testing.assert_array_equal(res.labels[keep], labels[keep])
    assert res.removed_visibility.tolist() == [int((labels == 2).sum())]


def test_wrong_depth_order_disagrees_in_overlap():
    xy, z, planes, pm = square_case()
    labels = to_classes(pm, 0)
    overlap = (labels == 1) & (np.arange(W)[None, None] >= 14)
    labels[overlap] = 2  # segmentation says plane 1 is in front in the overlap
    res = make_pseudo_labels(mc_result(labels, np.ones(labels.shape, bool)), xy[None], z[None],
                             np.ones((1, 2), bool), planes, 0, H, W)
    assert (res.labels[overlap] == UNCERTAIN).all()
    assert (res.labels[~overlap] == labels[~overlap]).all()
    # reversed depths agree everywhere
    res = make_pseudo_labels(mc_result(labels, np.ones(labels.shape, bool)), xy[None], -z[None],
                             np.ones((1, 2), bool), planes, 0, H, W)
    np.testing.assert_array_equal(res.labels, labels)


def test_switches_for_ablations():
    xy, z, planes, pm = square_case()
    labels = to_classes(pm, 0)
    labels[0, 30:40, 30:40] = 1  # disagreeing
    labels[0, 44:, 44:] = 9  # foreign
    certain = np.ones(labels.shape, bool)
    certain[0, 0, :] = False
    mc = mc_result(labels, certain)
    args = (mc, xy[None], z[None], np.array([[False, True]]), planes, 0, H, W)
    off = make_pseudo_labels(*args, use_mc=False, use_visibility=False, use_agreement=False)
    expected = labels.copy()
    expected[0, 44:, 44:] = UNCERTAIN  # foreign labels are dropped whatever the switches
    np.testing.assert_array_equal(off.labels, expected)
    only_mc = make_pseudo_labels(*args, use_visibility=False, use_agreement=False)
    assert (only_mc.labels[0, 0] == UNCERTAIN).all()
    assert only_mc.removed_mc.tolist() == [W]
    only_vis = make_pseudo_labels(*args, use_mc=False, use_agreement=False)
    assert (only_vis.labels[labels == 1] == UNCERTAIN).all()
    assert only_vis.removed_mc.tolist() == [0]
    full = make_pseudo_labels(*args)
    assert (full.labels[0, 30:40, 30:40] == UNCERTAIN).all()
    assert (full.labels[(full.labels != UNCERTAIN)] == pm_classes(pm)[full.labels
                                                                     != UNCERTAIN]).all()


def pm_classes(pm):
    return to_classes(pm, 0)


def test_pseudo_label_input_errors():
    xy, z, planes, pm = square_case()
    labels = to_classes(pm, 0)
    mc = mc_result(labels, np.ones(labels.shape, bool))
    with pytest.raises(ValueError, match="plane_visible"):
        make_pseudo_labels(mc, xy[None], z[None], np.ones((1, 3), bool), planes, 0, H, W)
    with pytest.raises(ValueError, match=r"mc.labels"):
        make_pseudo_labels(mc, xy[None], z[None], np.ones((1, 2), bool), planes, 0, H, W + 1)
