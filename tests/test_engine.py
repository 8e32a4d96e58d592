"""Training/inference loops: mixed batches, determinism under a seed, MC inference."""

from __future__ import annotations

import numpy as np
import torch

from pipeline.nets import ModelArgs, build_model
from pipeline.train.engine import (
    TrainArgs,
    TrainSet,
    epoch_batches,
    make_optimizer,
    mc_predict,
    train,
)

K, S = 12, 5


def small_model(seed: int = 0, dropout: float = 0.2):
    torch.manual_seed(seed)
    return build_model(ModelArgs(num_keypoints=K, num_seg_classes=S, image_size=32, d_model=32,
                                 n_heads=2, n_encoder_layers=1, n_decoder_layers=1,
                                 dim_feedforward=32, seg_channels=8, seg_dropout=dropout,
                                 lifter_width=32, lifter_layers=1, context_dim=8))


def small_set(n: int = 12) -> TrainSet:
    rng = np.random.default_rng(0)
    cm = np.zeros((n, K), bool)
    cm[:, :6] = True
    return TrainSet(rng.integers(0, 256, (n, 32, 32, 3), dtype=np.uint8), cm,
                    rng.random((n, K, 2), dtype=np.float32), cm.copy(), np.arange(n) % 3 == 0,
                    rng.integers(0, S, (n, 32, 32)).astype(np.uint8))


def test_every_batch_mixes_both_kinds_and_is_seeded():
    labeled = np.arange(100) < 10
    batches = epoch_batches(labeled, 8, 0.5, seed=3, epoch=2)
    assert len(batches) == 13
    for b in batches:
        assert len(b) == 8 and labeled[b].sum() == 4
    again = epoch_batches(labeled, 8, 0.5, seed=3, epoch=2)
    assert all(np.array_equal(a, b) for a, b in zip(batches, again, strict=True))
    other = epoch_batches(labeled, 8, 0.5, seed=3, epoch=3)
    assert not all(np.array_equal(a, b) for a, b in zip(batches, other, strict=True))
    # an epoch has one pass's worth of batches; within it no unlabeled sample repeats before
    # the pool is exhausted, and the labeled pool cycles (reshuffled) as often as needed
    seen = np.concatenate(batches)
    unl = seen[~labeled[seen]]
    assert len(unl) == 52 and len(set(unl.tolist())) == 52
    assert set(seen[labeled[seen]].tolist()) == set(range(10))
    assert len(epoch_batches(labeled, 8, 0.5, 0, 0, steps=5)) == 5


def test_training_is_deterministic_for_a_seed():
    data = small_set()
    args = TrainArgs(epochs=2, batch_size=4, unlabeled_fraction=0.5, lr=1e-3, weight_decay=0.0)
    states = []
    for _ in range(2):
        torch.set_num_threads(1)
        model = small_model()
        logs = train(model, data, args, make_optimizer(model, args), progress=False)
        states.append(model.state_dict())
        assert np.isfinite(logs[-1]["loss_total"])
    for k in states[0]:
        assert torch.equal(states[0][k], states[1][k]), k


def test_mc_predict_shapes_and_zero_dropout():
    images = small_set(4).images
    cm = np.zeros((4, K), bool)
    cm[:, :6] = True
    torch.manual_seed(0)
    out = mc_predict(small_model(), images, cm, n_dropout=6, alpha=0.05, batch_size=3,
                     progress=False)
    assert out.labels.shape == (4, 32, 32) and out.certain.dtype == bool
    assert out.keypoints_2d.shape == (4, K, 2) and np.isfinite(out.p_value).all()
    # without dropout all passes agree: p = 0 wherever the two best classes' logits differ;
    # certainty is further limited to pixels whose label matches the native-resolution label
    det = mc_predict(small_model(dropout=0.0), images, cm, 6, 0.05, 3, progress=False)
    assert (det.p_value < 1e-9).mean() > 0.99
    assert not (det.certain & (det.p_value >= 0.05)).any()
    assert det.certain.mean() > 0.8
