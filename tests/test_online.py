"""Online pseudo-target search inside training steps (pipeline.train.online)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from defaults import committed_params

from pipeline.errors import DataError
from pipeline.hulls import load_hulls
from pipeline.ops.coords import to_normalised, to_pixels
from pipeline.ops.raster import render_planar_maps
from pipeline.pseudo.search import draw_noise, search_pseudo_targets
from pipeline.train.losses import Targets
from pipeline.train.online import _STREAM, OnlineSearch, OnlineSearchArgs, OnlineSetup
from pipeline.train.run import train_recursion
from tests.test_engine import DATA, MODEL_ARGS, TRAIN_ARGS, pseudo_inputs
from tests.test_engine import HULLS as TRAIN_HULLS

HULLS = load_hulls("synthetic", ["car", "chair"])
SIZE = 64
ARGS = OnlineSearchArgs(every=1, start_epoch=0, n_candidates=8, sigma=0.02, seed=3)
N_LAB = 3  # labeled rows first, then the pseudo-labeled ones
# every training row's offline target (ground truth for the labeled rows)
OFFLINE = torch.rand((N_LAB + 5, HULLS.num_keypoints, 2),
                     generator=torch.Generator().manual_seed(1))


def _scene(seed: int = 0):
    """Pseudo-labeled samples of both categories: ground-truth keypoints (global, pixels), their
    rendered search labels, predictions one to two pixels off and their depths."""
    rng = np.random.default_rng(seed)
    categories = ["car", "chair", "car", "chair", "car"]
    n, k = len(categories), HULLS.num_keypoints
    truth = np.zeros((n, k, 2))
    depth = np.zeros((n, k))
    labels = np.zeros((n, SIZE, SIZE), np.uint8)
    for i, cat in enumerate(categories):
        own = HULLS.keypoint_slice(cat)
        m = own.stop - own.start
        angle = rng.uniform(0, 2 * np.pi, m)
        truth[i, own] = SIZE / 2 + rng.uniform(8, 22, (m, 1)) * np.stack(
            [np.cos(angle), np.sin(angle)], -1)
        depth[i, own] = rng.uniform(4.0, 6.0, m)
        planar = render_planar_maps(truth[i, own][None], depth[i, own][None],
                                    HULLS[cat].local_planes(), SIZE, SIZE,
                                    return_masks=False).planar_map[0]
        offset = HULLS.class_offset(cat)
        labels[i] = np.where(planar >= 0, planar + offset + 1, 0)
        labels[i][rng.random((SIZE, SIZE)) < 0.1] = 255
    pred = truth + rng.normal(0.0, 1.5, truth.shape)
    direction = np.array([1, -1, 1, 1, -1], np.int8)
    return categories, pred, depth, labels, direction


def _batch(rows, pred, depth, direction):
    """The step's tensors for training rows ``rows``: predictions and offline targets."""
    unl = np.asarray(rows) - N_LAB
    b, k = len(rows), HULLS.num_keypoints
    kp2 = torch.full((b, k, 2), 0.5)
    kp3 = torch.ones((b, k, 3))
    is_unl = unl >= 0
    kp2[is_unl] = torch.from_numpy(to_normalised(pred[unl[is_unl]], SIZE)).float()
    # the lifted depth, so that direction * z is the depth the search should use
    z = depth[unl[is_unl]] * direction[unl[is_unl], None]
    kp3[is_unl, :, 2] = torch.from_numpy(z).float()
    targets = Targets(
        keypoints_2d=OFFLINE[torch.from_numpy(np.asarray(rows))].clone(),
        target_mask=torch.ones((b, k), dtype=torch.bool),
        is_labeled=torch.from_numpy(~is_unl),
        segmentation=None,
        class_mask=torch.ones((b, k), dtype=torch.bool),
    )
    return targets, kp2, kp3


def _searcher(args=ARGS):
    categories, _, _, labels, direction = _scene()
    return OnlineSearch(HULLS, N_LAB, categories, labels, direction, args)


def test_apply_equals_a_search_per_sample():
    categories, pred, depth, labels, direction = _scene()
    rows = np.array([0, 3, 4, 1, 5, 6, 7])  # labeled 0 and 1, every pseudo-labeled sample
    targets, kp2, kp3 = _batch(rows, pred, depth, direction)
    searcher = _searcher()
    got = searcher.apply(targets, rows, kp2, kp3, epoch=2, step=5).keypoints_2d
    for j, row in enumerate(rows):
        if row < N_LAB:  # labeled: the ground truth stays
            assert torch.equal(got[j], targets.keypoints_2d[j])
            continue
        i, cat = row - N_LAB, categories[row - N_LAB]
        own = HULLS.keypoint_slice(cat)
        m = own.stop - own.start
        noise = draw_noise(np.random.default_rng([ARGS.seed, 2, 5, int(row), _STREAM]), 1,
                           ARGS.n_candidates, m, ARGS.sigma * SIZE)
        # the reference searches from the step's own float32 prediction and lifted depth (in the
        # filtered direction), as apply receives them
        start = to_pixels(kp2[j, own].double().numpy(), SIZE)[None]
        z = kp3[j, own, 2].double().numpy() * direction[i]
        want = search_pseudo_targets(start, z[None], labels[i][None],
                                     HULLS[cat].local_planes(), HULLS.class_offset(cat),
                                     ARGS.n_candidates, noise=noise).targets[0]
        want = torch.from_numpy(to_normalised(want, SIZE).astype(np.float32))
        assert torch.equal(got[j, own], want)
        others = torch.ones(HULLS.num_keypoints, dtype=torch.bool)
        others[own] = False
        assert torch.equal(got[j, others], targets.keypoints_2d[j, others])
    stats = searcher.stats
    assert stats.samples == 5 and 0 < stats.moved <= stats.keypoints


def test_targets_do_not_depend_on_the_batch_or_rank():
    _, pred, depth, _, direction = _scene()
    rows = np.array([3, 0, 4, 5, 6, 1, 7])

    def apply(part, step=0):
        targets, kp2, kp3 = _batch(part, pred, depth, direction)
        return _searcher().apply(targets, part, kp2, kp3, epoch=0, step=step)

    whole = apply(rows)
    for rank in range(2):  # the two ranks' slices of a world of 2
        got = apply(rows[rank::2])
        assert torch.equal(got.keypoints_2d, whole.keypoints_2d[rank::2])
    later = apply(rows, step=1)
    assert not torch.equal(later.keypoints_2d, whole.keypoints_2d)  # fresh noise each step


def test_non_finite_predictions_and_labeled_batches_keep_their_targets():
    _, pred, depth, _, direction = _scene()
    rows = np.array([3, 4])
    targets, kp2, kp3 = _batch(rows, pred, depth, direction)
    kp2[0, HULLS.keypoint_slice("car").start] = float("nan")
    got = _searcher().apply(targets, rows, kp2, kp3, 0, 0).keypoints_2d
    assert torch.equal(got[0], targets.keypoints_2d[0])
    assert not torch.equal(got[1], targets.keypoints_2d[1])
    labeled = np.array([0, 1])
    targets, kp2, kp3 = _batch(labeled, pred, depth, direction)
    assert _searcher().apply(targets, labeled, kp2, kp3, 0, 0) is targets


def test_the_train_stage_reads_the_online_settings():
    from pph.config import ConfigError, load_config
    from stages.train import online_args

    params = committed_params()
    assert online_args(load_config(params), "r1") is None  # off by default
    on = load_config(params, ["search.online=true", "search.online_every=4",
                              "search.online_start_epoch=3"])
    assert online_args(on, "r0") is None  # recursion 0 has no pseudo-labels
    args = online_args(on, "r2")
    assert (args.every, args.start_epoch, args.n_candidates, args.sigma, args.seed,
            args.threads) == (4, 3, on.search.n_candidates, on.search.sigma, on.search.seed,
                              on.train.num_threads)
    off = load_config(params, ["search.online=true", "search.enabled=false"])
    with pytest.raises(ConfigError, match=r"search\.online: true needs search\.enabled: true"):
        online_args(off, "r1")
    with pytest.raises(ConfigError, match=r"^mine\.yaml: field search\.online"):
        online_args(off, "r1", "mine.yaml")  # the stage passes the file its --params named


def test_due_and_settings_checks():
    searcher = _searcher(OnlineSearchArgs(every=3, start_epoch=2, n_candidates=4, sigma=0.01,
                                          seed=0))
    assert [s for s in range(8) if searcher.due(2, s)] == [0, 3, 6]
    assert not any(searcher.due(1, s) for s in range(8))  # before start_epoch
    categories, _, _, labels, direction = _scene()
    with pytest.raises(ValueError, match="invalid settings"):
        OnlineSearch(HULLS, N_LAB, categories, labels, direction,
                     OnlineSearchArgs(every=0, start_epoch=0, n_candidates=4, sigma=0.01, seed=0))
    with pytest.raises(ValueError, match="uint8"):
        OnlineSearch(HULLS, N_LAB, categories, labels.astype(np.int64), direction, ARGS)
    with pytest.raises(ValueError, match="direction"):
        OnlineSearch(HULLS, N_LAB, categories, labels, direction[:2], ARGS)
    with pytest.raises(ValueError, match="not in the hull set"):
        OnlineSearch(HULLS, N_LAB, ["car", "plane", "car", "car", "car"], labels, direction,
                     ARGS)


# ---------------------------------------------------------------------------------------------
# in a recursion's training run


def _train(tmp_path, name, online):
    lines: list[str] = []
    (tmp_path / "prepared.parquet").write_bytes(b"prepared")
    unlabeled = DATA.subset(~DATA.is_labeled)
    setup = None
    if online:
        setup = OnlineSetup(OnlineSearchArgs(every=1, start_epoch=1, n_candidates=4, sigma=0.02,
                                             seed=0),
                            unlabeled.segmentation.copy(), np.ones(len(unlabeled), np.int8))
    train_recursion(
        DATA, TRAIN_HULLS, None if online == "no-pseudo" else pseudo_inputs(DATA), MODEL_ARGS,
        TRAIN_ARGS, recursion="r1", config={"online": bool(online)},
        input_paths=[tmp_path / "prepared.parquet"], init=None,
        resume_dir=tmp_path / ".resume", model_path=tmp_path / name / "model.pt",
        curve_path=tmp_path / name / "curve.csv", progress=False, log=lines.append,
        online=setup,
    )
    return torch.load(tmp_path / name / "model.pt", weights_only=True)["model"], lines


def test_training_with_online_search_is_deterministic_and_differs_from_offline(tmp_path):
    torch.set_num_threads(1)
    first, lines = _train(tmp_path, "a", True)
    again, _ = _train(tmp_path, "b", True)
    offline, _ = _train(tmp_path, "c", False)
    assert all(torch.equal(first[k], again[k]) for k in first)
    assert not all(torch.equal(first[k], offline[k]) for k in first)
    assert any(line.startswith("online search: ") for line in lines)
    with pytest.raises(DataError, match="online search needs pseudo-labels"):
        _train(tmp_path, "d", "no-pseudo")
