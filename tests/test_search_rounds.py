"""Iterated search (``search.n_rounds``) in :func:`pipeline.pseudo.labelling.search_targets`: one
round is the single-step search with the per-sample noise stream; R rounds equal R chained
single-step calls (slow reference); more rounds bring targets closer to the truth."""

import numpy as np

from pipeline.data.split import category_rng
from pipeline.hulls import HullSet, load_hulls
from pipeline.ops.raster import render_planar_maps
from pipeline.pseudo.labelling import search_targets
from pipeline.pseudo.search import draw_noise, search_pseudo_targets

H = W = 64


def _scene(n, seed=0, pred_sigma=2.5):
    """Category ``tvmonitor`` samples: GT-rendered labels, noisy predictions."""
    hulls: HullSet = load_hulls("synthetic")
    cat = "tvmonitor"
    planes = hulls[cat].local_planes()
    k = hulls[cat].num_keypoints
    rng = np.random.default_rng(seed)
    base = rng.uniform(18, 46, (k, 2))
    gt = base[None] + rng.normal(0, 1.0, (n, k, 2))
    depth = rng.normal(0, 5, (n, k))
    pm = render_planar_maps(gt, depth, planes, H, W, return_masks=False).planar_map
    off = hulls.class_offset(cat)
    labels = np.where(pm >= 0, pm + off + 1, 0).astype(np.uint8)
    pred = gt + rng.normal(0, pred_sigma, gt.shape)
    kp3 = np.concatenate([pred, depth[..., None]], axis=-1)
    ids = [f"s{i:03d}" for i in range(n)]
    return hulls, cat, planes, off, gt, pred, kp3, labels, ids


def _run(hulls, cat, pred, kp3, labels, ids, rounds, sigma=1.0 / W, n_q=16, seed=3):
    n = len(ids)
    return search_targets(hulls, [cat] * n, list(pred.astype(np.float32)),
                          list(kp3.astype(np.float32)), np.ones(n, np.int8), labels, ids,
                          n_q, sigma, seed, n_rounds=rounds)


def _slow_rounds(planes, off, pred, kp3, labels, ids, rounds, sigma_px, n_q, seed):
    """Reference: per sample, R single-step searches, round t using the t-th noise draw."""
    out = []
    for i, sid in enumerate(ids):
        rng = category_rng(seed, "search", sid)
        cur = pred[i:i + 1].astype(np.float32).astype(np.float64)
        depths = kp3[i:i + 1, :, 2].astype(np.float32).astype(np.float64)
        for _ in range(rounds):
            noise = draw_noise(rng, 1, n_q, cur.shape[1], sigma_px)
            r = search_pseudo_targets(cur, depths, labels[i:i + 1], planes, off,
                                      n_candidates=n_q, noise=noise)
            cur = r.targets.astype(np.float64)
        out.append(r.targets[0])
    return np.stack(out)


def test_rounds_equal_chained_single_steps():
    hulls, cat, planes, off, _, pred, kp3, labels, ids = _scene(5)
    for rounds in (1, 4):
        res = _run(hulls, cat, pred, kp3, labels, ids, rounds)
        ref = _slow_rounds(planes, off, pred, kp3, labels, ids, rounds, 1.0, 16, 3)
        np.testing.assert_array_equal(np.stack(res.targets), ref)
        moved = np.stack(res.targets) != pred.astype(np.float32)
        np.testing.assert_array_equal(np.stack(res.moved), moved.any(-1))


def test_more_rounds_bring_targets_closer():
    """30 samples with exact labels, predictions 2.5 px (per coordinate) off; measured mean
    error 3.18 px (prediction), 2.94 (1 round), 2.31 (10 rounds)."""
    hulls, cat, _, _, gt, pred, kp3, labels, ids = _scene(30, seed=1)
    err = {}
    for rounds in (1, 10):
        t = np.stack(_run(hulls, cat, pred, kp3, labels, ids, rounds).targets)
        err[rounds] = np.linalg.norm(t - gt, axis=-1).mean()
    before = np.linalg.norm(pred - gt, axis=-1).mean()
    assert err[1] < before
    assert err[10] < err[1] - 0.2


def test_rounds_must_be_positive():
    hulls, cat, _, _, _, pred, kp3, labels, ids = _scene(2)
    try:
        _run(hulls, cat, pred, kp3, labels, ids, 0)
    except ValueError as exc:
        assert "n_rounds" in str(exc)
    else:
        raise AssertionError("n_rounds=0 accepted")


def test_rows_follow_the_arguments_and_do_not_depend_on_the_batch():
    """The returned rows are the ``targets`` artifact's, in argument order; a sample's targets
    are the same searched alone or among others (what sharding the search relies on)."""
    hulls, cat, _, _, _, pred, kp3, labels, ids = _scene(6, seed=2)
    together = _run(hulls, cat, pred, kp3, labels, ids, 3)
    assert together.sample_ids == ids and together.categories == [cat] * 6
    for i in (4, 1):
        alone = _run(hulls, cat, pred[i:i + 1], kp3[i:i + 1], labels[i:i + 1], ids[i:i + 1], 3)
        for name in ("targets", "chosen_plane", "chosen_candidate", "iou", "moved"):
            np.testing.assert_array_equal(getattr(alone, name)[0], getattr(together, name)[i])
