"""2D pseudo-target search (eqs. 6-8): fast path == slow per-sample reference, and behaviour."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from pipeline.ops.raster import render_planar_maps
from pipeline.pseudo import search as search_module
from pipeline.pseudo.search import (
    CHUNK,
    SearchResult,
    draw_noise,
    search_pseudo_targets,
    sigma_to_px,
)

H = W = 64
UNC = 255
CUBE_PLANES = np.array([[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6],
                        [0, 2, 6, 4], [1, 3, 7, 5]])
CORNERS = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], float) * 2 - 1


def cube(angles_deg=(35.0, 25.0), half=14.0):
    """(8, 2) pixel corners and (8,) depths of a rotated cube showing 3 faces at 64 x 64."""
    x = CORNERS @ Rotation.from_euler("yx", angles_deg, degrees=True).as_matrix().T
    return x[:, :2] * half + W / 2, x[:, 2]


def class_labels(planar_map, class_offset):
    return np.where(planar_map >= 0, planar_map + class_offset + 1, 0).astype(np.uint8)


# ---------------------------------------------------------------------------------------------
# slow reference: loops over samples, candidates, planes and keypoints; IoU on boolean masks


def slow_search(kp, depths, labels, planes, class_offset, noise):
    n_batch, n_kp, _ = kp.shape
    n_planes = len(planes)
    n_q = noise.shape[1]
    targets = np.zeros((n_batch, n_kp, 2))
    chosen_plane = np.full((n_batch, n_kp), -1)
    chosen_cand = np.full((n_batch, n_kp), -1)
    chosen_iou = np.full((n_batch, n_kp), np.nan)
    members = [set(row[row >= 0].tolist()) for row in planes]
    for b in range(n_batch):
        lab = labels[b]
        certain = lab != UNC
        cands = [kp[b]] + [kp[b] + noise[b, q] for q in range(n_q)]
        iou = np.zeros((n_q + 1, n_planes))
        for q, c in enumerate(cands):
            pm = render_planar_maps(c[None], depths[b][None], planes, H, W,
                                    return_masks=False).planar_map[0]
            for p in range(n_planes):
                vis = pm == p
                mine = lab == class_offset + p + 1
                inter = int((vis & mine).sum())
                union = int(((vis | mine) & certain).sum())
                iou[q, p] = inter / union if union > 0 else 0.0
        best_q = []
        for p in range(n_planes):
            q_best = 0
            for q in range(1, n_q + 1):
                if iou[q, p] > iou[q_best, p]:
                    q_best = q
            best_q.append(q_best)
        hat = [None] * n_kp
        for i in range(n_kp):
            best_val = -1.0
            for p in range(n_planes):
                n_label = int((lab == class_offset + p + 1).sum())
                if i in members[p] and n_label > 0 and iou[0, p] > 0 and iou[0, p] > best_val:
                    hat[i], best_val = p, iou[0, p]
        union_set = sorted({p for p in hat if p is not None})
        for i in range(n_kp):
            if hat[i] is None:
                targets[b, i] = kp[b, i]
                continue
            total = np.zeros(2)
            count = 0
            for p in union_set:
                if i in members[p]:
                    total = total + cands[best_q[p]][i]
                    count += 1
            targets[b, i] = total / count
            chosen_plane[b, i] = hat[i]
            chosen_cand[b, i] = best_q[hat[i]]
            chosen_iou[b, i] = iou[best_q[hat[i]], hat[i]]
    return targets.astype(np.float32), chosen_plane, chosen_cand, chosen_iou.astype(np.float32)


def assert_fast_equals_slow(kp, depths, labels, planes, class_offset, noise):
    res = search_pseudo_targets(kp, depths, labels, planes, class_offset,
                                n_candidates=noise.shape[1], noise=noise)
    targets, plane, cand, iou = slow_search(kp, depths, labels, planes, class_offset, noise)
    assert isinstance(res, SearchResult)
    np.testing.assert_array_equal(res.chosen_plane, plane)
    np.testing.assert_array_equal(res.chosen_candidate, cand)
    np.testing.assert_array_equal(res.iou, iou)  # NaN == NaN here
    np.testing.assert_array_equal(res.targets, targets)
    np.testing.assert_array_equal(res.moved, (targets != kp.astype(np.float32)).any(-1))
    return res


def noisy_cube_batch(seed, n_batch, pred_sigma=2.0, class_offset=0):
    rng = np.random.default_rng(seed)
    xy, z = cube()
    gt = render_planar_maps(xy[None], z[None], CUBE_PLANES, H, W, return_masks=False)
    labels = np.repeat(class_labels(gt.planar_map, class_offset), n_batch, axis=0)
    pred = xy[None] + rng.normal(0.0, pred_sigma, (n_batch, 8, 2))
    depths = np.repeat(z[None], n_batch, axis=0)
    return xy, pred, depths, labels, rng


@pytest.mark.parametrize("class_offset", [0, 7])
def test_fast_equals_slow_reference(class_offset):
    _, pred, depths, labels, rng = noisy_cube_batch(0, 4, class_offset=class_offset)
    labels[rng.random(labels.shape) < 0.2] = UNC  # scattered uncertain pixels
    labels[1, 20:40, 20:40] = UNC
    labels[2][labels[2] == class_offset + 5] = UNC  # one face entirely uncertain
    labels[3, :8, :8] = 3 + class_offset + 6  # a foreign class (never any plane's)
    noise = draw_noise(rng, 4, 6, 8, 1.0)
    res = assert_fast_equals_slow(pred, depths, labels, CUBE_PLANES, class_offset, noise)
    assert res.moved.any() and (res.chosen_plane >= 0).any()


def test_rng_determinism_and_noise_argument():
    _, pred, depths, labels, _ = noisy_cube_batch(1, 3)
    a = search_pseudo_targets(pred, depths, labels, CUBE_PLANES, 0, 8, 1.0, rng=5)
    b = search_pseudo_targets(pred, depths, labels, CUBE_PLANES, 0, 8, 1.0,
                              rng=np.random.default_rng(5))
    c = search_pseudo_targets(pred, depths, labels, CUBE_PLANES, 0, 8, 1.0,
                              noise=draw_noise(5, 3, 8, 8, 1.0))
    for x, y in [(a, b), (a, c)]:
        for f in SearchResult._fields:
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f))


@pytest.mark.parametrize("n_batch", [1, CHUNK, 2 * CHUNK + 3])
def test_threads_and_chunks_change_no_byte(n_batch, monkeypatch):
    """Batches of one, exactly one and several chunks (the last one partial): every thread
    count, and a chunk of a single sample, give the one-thread result bit for bit."""
    _, pred, depths, labels, rng = noisy_cube_batch(2, n_batch, class_offset=3)
    labels[rng.random(labels.shape) < 0.1] = UNC
    noise = draw_noise(rng, n_batch, 5, 8, 1.0)

    def run(threads):
        return search_pseudo_targets(pred, depths, labels, CUBE_PLANES, 3, 5, noise=noise,
                                     threads=threads)

    one = run(1)
    assert one.moved.any()
    results = [run(2), run(3)]
    monkeypatch.setattr(search_module, "CHUNK", 1)
    results += [run(1), run(2)]
    for res in results:
        for f in SearchResult._fields:
            np.testing.assert_array_equal(getattr(res, f), getattr(one, f))


def test_chunked_counts_equal_one_render():
    """The per-chunk counts equal the counts over one render of every map at once."""
    _, pred, depths, labels, rng = noisy_cube_batch(3, CHUNK + 2)
    noise = draw_noise(rng, CHUNK + 2, 4, 8, 1.0)
    cand = np.concatenate([pred[:, None], pred[:, None] + noise], axis=1)
    flat = labels.reshape(len(pred), H * W)
    maps = render_planar_maps(cand.reshape(-1, 8, 2), np.repeat(depths, 5, axis=0), CUBE_PLANES,
                              H, W, return_masks=False).planar_map.reshape(len(pred), 5, H * W)
    whole = search_module._iou_counts(maps, flat, 0, len(CUBE_PLANES))
    chunked = search_module._candidate_counts(cand, depths, flat, CUBE_PLANES, 0, H, W, 2)
    for a, b in zip(whole, chunked, strict=True):
        np.testing.assert_array_equal(a, b)
    assert whole[0].sum() > 0


def test_no_candidates_keeps_predictions():
    _, pred, depths, labels, _ = noisy_cube_batch(2, 3)
    res = search_pseudo_targets(pred, depths, labels, CUBE_PLANES, 0, n_candidates=0)
    np.testing.assert_array_equal(res.targets, pred.astype(np.float32))
    assert not res.moved.any()
    assert set(np.unique(res.chosen_candidate).tolist()) <= {-1, 0}


def test_search_moves_targets_towards_ground_truth():
    """Measured demonstration: GT planar map as pseudo-label, predictions 2 px off the truth."""
    n_batch = 40
    xy, pred, depths, labels, rng = noisy_cube_batch(3, n_batch)
    res = search_pseudo_targets(pred, depths, labels, CUBE_PLANES, 0, n_candidates=64,
                                sigma_px=1.0, rng=rng)
    err_pred = np.linalg.norm(pred - xy, axis=-1)  # (B, K)
    err_tgt = np.linalg.norm(res.targets - xy, axis=-1)
    assert err_tgt.mean() < 0.9 * err_pred.mean()  # measured ~2.47 -> ~1.99 px
    assert (err_tgt < err_pred).mean() > 0.6
    # a corner that lies only on hidden faces (no label pixel) is never chosen, never moved
    visible = render_planar_maps(xy[None], depths[:1], CUBE_PLANES, H, W,
                                 return_masks=False).visible_area[0] > 0
    hidden = [k for k in range(8) if not any(visible[p] for p in range(6)
                                             if k in CUBE_PLANES[p])]
    assert hidden, "the test cube should hide a corner"
    assert (res.chosen_plane[:, hidden] == -1).all() and not res.moved[:, hidden].any()


def test_keypoint_with_all_planes_uncertain_never_moves():
    xy, pred, depths, labels, rng = noisy_cube_batch(4, 20)
    visible = render_planar_maps(xy[None], depths[:1], CUBE_PLANES, H, W,
                                 return_masks=False).visible_area[0] > 0
    # a silhouette corner on exactly one visible face; make that face's pixels uncertain
    corner = next(k for k in range(8)
                  if sum(visible[p] for p in range(6) if k in CUBE_PLANES[p]) == 1)
    face = next(p for p in range(6) if visible[p] and corner in CUBE_PLANES[p])
    labels[labels == face + 1] = UNC
    res = search_pseudo_targets(pred, depths, labels, CUBE_PLANES, 0, 32, 1.0, rng=rng)
    assert (res.chosen_plane[:, corner] == -1).all()
    assert not res.moved[:, corner].any()
    np.testing.assert_array_equal(res.targets[:, corner], pred[:, corner].astype(np.float32))
    assert res.moved.any()  # the other faces still move keypoints


def test_no_certain_pixel_keeps_predictions():
    _, pred, depths, labels, _ = noisy_cube_batch(5, 3)
    labels[:] = UNC
    res = search_pseudo_targets(pred, depths, labels, CUBE_PLANES, 0, 16, 1.0, rng=0)
    np.testing.assert_array_equal(res.targets, pred.astype(np.float32))
    assert (res.chosen_plane == -1).all() and (res.chosen_candidate == -1).all()
    assert np.isnan(res.iou).all() and not res.moved.any()


def test_all_certain_random_labels_terminate_finite():
    _, pred, depths, _, rng = noisy_cube_batch(6, 3)
    labels = rng.integers(0, 7, (3, H, W)).astype(np.uint8)
    res = search_pseudo_targets(pred, depths, labels, CUBE_PLANES, 0, 16, 1.0, rng=0)
    assert np.isfinite(res.targets).all()
    ok = res.chosen_plane >= 0
    assert ((res.iou[ok] > 0) & (res.iou[ok] <= 1)).all()


def test_sigma_to_px():
    assert sigma_to_px(0.01, 64, 128) == (1.28, 0.64)


def test_search_input_errors():
    _, pred, depths, labels, _ = noisy_cube_batch(7, 2)
    with pytest.raises(ValueError, match="noise"):
        search_pseudo_targets(pred, depths, labels, CUBE_PLANES, 0, 4,
                              noise=np.zeros((2, 3, 8, 2)))
    with pytest.raises(ValueError, match="uint8"):
        search_pseudo_targets(pred, depths, labels.astype(np.int64), CUBE_PLANES, 0, 4)
    with pytest.raises(ValueError, match="finite"):
        search_pseudo_targets(np.full_like(pred, np.nan), depths, labels, CUBE_PLANES, 0, 4)
    with pytest.raises(ValueError, match="sigma_px"):
        search_pseudo_targets(pred, depths, labels, CUBE_PLANES, 0, 4, sigma_px=-1.0)
    with pytest.raises(ValueError, match="threads"):
        search_pseudo_targets(pred, depths, labels, CUBE_PLANES, 0, 4, rng=0, threads=0)


# ---------------------------------------------------------------------------------------------
# hypothesis: odd inputs (degenerate keypoints, label patterns), fast == slow on all of them

coords = st.floats(-20.0, 84.0, allow_nan=False, allow_infinity=False)


@st.composite
def odd_inputs(draw):
    n_batch = draw(st.integers(1, 2))
    n_q = draw(st.integers(0, 3))
    mode = draw(st.sampled_from(["random", "coincident", "collinear", "cube"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if mode == "random":
        kp = rng.uniform(-10, 74, (n_batch, 8, 2))
    elif mode == "coincident":
        kp = np.broadcast_to(np.array([draw(coords), draw(coords)]), (n_batch, 8, 2)).copy()
    elif mode == "collinear":
        t = rng.uniform(0, 1, (n_batch, 8, 1))
        kp = np.array([draw(coords), draw(coords)]) + t * np.array([30.0, 12.0])
    else:
        xy, _ = cube()
        kp = np.broadcast_to(xy, (n_batch, 8, 2)) + rng.normal(0, 3, (n_batch, 8, 2))
    depths = rng.normal(0, 1, (n_batch, 8))
    label_mode = draw(st.sampled_from(["none_certain", "all_certain", "mixed"]))
    labels = rng.integers(0, 8, (n_batch, H, W)).astype(np.uint8)
    if label_mode == "none_certain":
        labels[:] = UNC
    elif label_mode == "mixed":
        labels[rng.random(labels.shape) < 0.5] = UNC
    sigma = draw(st.sampled_from([0.0, 0.5, 3.0]))
    noise = draw_noise(rng, n_batch, n_q, 8, sigma)
    return kp, depths, labels, noise, label_mode


@settings(max_examples=40, deadline=None)
@given(odd_inputs())
def test_property_odd_inputs(args):
    kp, depths, labels, noise, label_mode = args
    res = assert_fast_equals_slow(kp, depths, labels, CUBE_PLANES, 0, noise)
    assert np.isfinite(res.targets).all()
    none = res.chosen_plane < 0
    np.testing.assert_array_equal(res.targets[none], kp.astype(np.float32)[none])
    assert (res.chosen_candidate[none] == -1).all() and np.isnan(res.iou[none]).all()
    assert ((res.chosen_candidate[~none] >= 0)
            & (res.chosen_candidate[~none] <= noise.shape[1])).all()
    assert ((res.iou[~none] > 0) & (res.iou[~none] <= 1)).all()
    if label_mode == "none_certain":
        assert none.all()
