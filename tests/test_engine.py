"""Training/inference loops: mixed batches, determinism under a seed, MC inference; one
recursion's run (:mod:`pipeline.train.run`): label checks, the checkpoint and curve it writes,
resume after a stopped run."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

import pipeline.train.run as run_module
from pipeline.data.prepared import PreparedData
from pipeline.errors import DataError
from pipeline.hulls import load_hulls
from pipeline.nets import ModelArgs, build_model
from pipeline.nets.checkpoint import load_checkpoint
from pipeline.pseudo.inference import mc_predict
from pipeline.train.engine import (
    TrainArgs,
    TrainSet,
    epoch_batches,
    make_optimizer,
    train,
)
from pipeline.train.losses import LossWeights
from pipeline.train.run import BackgroundWriter, train_recursion, write_curve
from pipeline.train.trainset import recursion_trainset

K, S = 12, 5


def small_args(num_keypoints: int = K, num_seg_classes: int = S,
               dropout: float = 0.2) -> ModelArgs:
    return ModelArgs(num_keypoints=num_keypoints, num_seg_classes=num_seg_classes,
                     image_size=32, backbone="compact", backbone_weights=None,
                     freeze_backbone=False, d_model=32, n_heads=2, n_encoder_layers=1,
                     n_decoder_layers=1, dim_feedforward=32, transformer_dropout=0.1,
                     seg_channels=8, seg_dropout=dropout, coordconv=True,
                     with_segmentation=True, lifter_width=32, lifter_layers=1, shape_basis=10,
                     context_dim=8, lifter_input_scale=1.0, n_canonical_rotations=4,
                     inplane_augment_angle=math.pi / 8, detach_lifter_input=False)


def small_model(seed: int = 0, dropout: float = 0.2):
    torch.manual_seed(seed)
    return build_model(small_args(dropout=dropout))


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


def train_args(**changes) -> TrainArgs:
    """Small CPU settings (every field: TrainArgs has no defaults)."""
    base = dict(epochs=2, batch_size=4, unlabeled_fraction=0.5, lr=1e-3, weight_decay=0.0,
                lr_decay_epochs=(), lr_schedule="constant", steps_per_epoch=0,
                weights=LossWeights(), w_unlabeled=1.0, balance_unlabeled_seg=False, seed=0,
                device="cpu", amp=False, sync_batchnorm=False)
    return TrainArgs(**(base | changes))


def test_sync_batchnorm_acts_only_across_processes():
    """docs/scaling.md: a single process trains with plain BatchNorm, the same run as without
    the key; a multi-process CPU run (DDP's wrap) refuses it in one line."""
    from pipeline.errors import UserError
    from pipeline.runtime.distributed import wrap_ddp

    data = small_set()
    states = []
    for sync in (False, True):
        torch.set_num_threads(1)
        model = small_model()
        args = train_args(epochs=1, steps_per_epoch=2, sync_batchnorm=sync)
        train(model, data, args, make_optimizer(model, args), progress=False)
        assert not any(isinstance(m, torch.nn.SyncBatchNorm) for m in model.modules())
        states.append(model.state_dict())
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])
    with pytest.raises(UserError, match="SyncBatchNorm needs CUDA devices") as refused:
        wrap_ddp(small_model(), "cpu", sync_batchnorm=True)
    assert "\n" not in str(refused.value)


def test_training_is_deterministic_for_a_seed():
    data = small_set()
    args = train_args(epochs=2, steps_per_epoch=0)
    states = []
    for _ in range(2):
        torch.set_num_threads(1)
        model = small_model()
        logs = train(model, data, args, make_optimizer(model, args), progress=False)
        states.append(model.state_dict())
        assert np.isfinite(logs[-1]["loss_total"])
    for k in states[0]:
        assert torch.equal(states[0][k], states[1][k]), k


def test_balanced_unlabeled_seg_reaches_the_criterion(monkeypatch):
    """train.balance_unlabeled_seg changes the training (the unlabeled samples carry
    segmentation labels here) and only through losses.Criterion."""
    import pipeline.train.engine as engine

    made = []
    real = engine.Criterion

    def spy(**kwargs):
        made.append(kwargs)
        return real(**kwargs)

    monkeypatch.setattr(engine, "Criterion", spy)
    data = small_set()
    states = []
    for balance in (False, True):
        torch.set_num_threads(1)
        model = small_model()
        args = train_args(epochs=1, balance_unlabeled_seg=balance)
        train(model, data, args, make_optimizer(model, args), progress=False)
        states.append(model.state_dict())
    assert made == [{"balance_unlabeled_seg": False}, {"balance_unlabeled_seg": True}]
    assert not all(torch.equal(states[0][k], states[1][k]) for k in states[0])


def test_mc_predict_shapes_and_zero_dropout():
    images = small_set(4).images
    cm = np.zeros((4, K), bool)
    cm[:, :6] = True
    torch.manual_seed(0)
    out = mc_predict(small_model(), images, cm, n_dropout=6, alpha=0.05, batch_size=3,
                     progress=False)
    assert out.labels.shape == (4, 32, 32) and out.certain.dtype == bool
    assert out.keypoints_2d.shape == (4, K, 2) and np.isfinite(out.p_value).all()
    # without dropout all passes agree: p = 0 wherever the two best classes' logits differ,
    # and nearly every pixel is certain
    det = mc_predict(small_model(dropout=0.0), images, cm, 6, 0.05, 3, progress=False)
    assert (det.p_value < 1e-9).mean() > 0.99 and det.certain.mean() > 0.8
    # dropout makes the passes disagree: fewer certain pixels, and a stricter test level keeps
    # a subset of them (the same passes: same model, same seed)
    noisy = small_model(dropout=0.5)
    loose, strict = (mc_predict(noisy, images, cm, 6, alpha, 3, progress=False)
                     for alpha in (0.05, 1e-4))
    assert loose.certain.mean() < det.certain.mean()
    assert not (strict.certain & ~loose.certain).any()
    assert strict.certain.sum() < loose.certain.sum()


# ---------------------------------------------------------------------------------------------
# one recursion's run

HULLS = load_hulls("synthetic", ["car", "chair"])
SIZE = 32
MODEL_ARGS = small_args(HULLS.num_keypoints, HULLS.num_classes)
TRAIN_ARGS = train_args(epochs=3, steps_per_epoch=2, seed=5)


def prepared(is_labeled: np.ndarray, categories: list[int]) -> PreparedData:
    rng = np.random.default_rng(0)
    n, k = len(is_labeled), HULLS.num_keypoints
    index = np.asarray(categories, np.int64)
    defined = HULLS.keypoint_category()[None, :] == index[:, None]
    return PreparedData(
        sample_ids=[f"s{i:02d}" for i in range(n)],
        categories=[HULLS.category_names[c] for c in index],
        category_index=index,
        split=["train"] * n,
        is_labeled=np.asarray(is_labeled, bool),
        images=rng.integers(0, 256, (n, SIZE, SIZE, 3), dtype=np.uint8),
        keypoints_2d=(rng.random((n, k, 2)) * SIZE).astype(np.float32) * defined[..., None],
        visibility=defined.copy(),
        defined=defined,
        keypoints_3d=rng.random((n, k, 3)).astype(np.float32),
        segmentation=rng.integers(0, HULLS.num_classes, (n, SIZE, SIZE)).astype(np.uint8),
        pixel_scale=np.ones(n, np.float32),
    )


DATA = prepared(np.arange(8) % 2 == 0, [0, 0, 1, 1] * 2)


def pseudo_inputs(data: PreparedData) -> tuple[np.ndarray, np.ndarray]:
    unlabeled = data.subset(~data.is_labeled)
    return unlabeled.keypoints_2d.copy(), unlabeled.segmentation.copy()


def run(tmp_path: Path, name: str, lines: list[str], config: dict | None = None,
        prepared_bytes: bytes = b"prepared") -> list[dict]:
    (tmp_path / "prepared.parquet").write_bytes(prepared_bytes)  # keys the resume fingerprint
    return train_recursion(
        DATA, HULLS, pseudo_inputs(DATA), MODEL_ARGS, TRAIN_ARGS, recursion="r1",
        config=config or {"train": {"seed": 5}}, input_paths=[tmp_path / "prepared.parquet"],
        init=None, resume_dir=tmp_path / ".resume", model_path=tmp_path / name / "model.pt",
        curve_path=tmp_path / name / "curve.csv", progress=False, log=lines.append,
    )


def test_write_curve_puts_epoch_first_and_rounds_floats(tmp_path):
    path = tmp_path / "curve.csv"
    write_curve(path, [{"loss_b": 0.123456789, "epoch": 1, "lr": 0.001},
                       {"epoch": 2, "lr": 0.0001, "loss_b": 2.0, "loss_a": 1.0 / 3}])
    assert path.read_text() == ("epoch,loss_a,loss_b,lr\n1,,0.123457,0.001\n"
                                "2,0.333333,2,0.0001\n")


def test_recursion_trainset_checks_labels_and_appends_pseudo_labels():
    with pytest.raises(DataError, match=r"^in\.parquet: no labeled sample"):
        recursion_trainset(prepared(np.zeros(4, bool), [0, 1, 0, 1]), HULLS, None, "in.parquet")
    with pytest.raises(DataError, match=r"in\.parquet: field is_labeled: category chair has no "
                                        "labeled sample; expected at least one per category"):
        recursion_trainset(prepared(np.array([1, 0, 1, 0], bool), [0, 1, 0, 1]), HULLS, None,
                           "in.parquet")
    labeled_only = recursion_trainset(DATA, HULLS, None, "in.parquet")
    assert len(labeled_only) == 4 and labeled_only.is_labeled.all()
    both = recursion_trainset(DATA, HULLS, pseudo_inputs(DATA), "in.parquet")
    assert both.is_labeled.tolist() == [True] * 4 + [False] * 4
    assert np.array_equal(both.segmentation[4:], DATA.segmentation[~DATA.is_labeled])


def test_train_recursion_writes_model_and_curve_and_removes_the_resume_file(tmp_path):
    lines: list[str] = []
    rows = run(tmp_path, "full", lines)
    assert [row["epoch"] for row in rows] == [1, 2, 3]
    ckpt = load_checkpoint(tmp_path / "full/model.pt", MODEL_ARGS)
    assert list(ckpt) == ["format", "format_version", "code_version", "model_args", "config",
                          "recursion", "epochs", "model"]
    assert (ckpt["recursion"], ckpt["epochs"], ckpt["config"]) == ("r1", 3, {"train": {"seed": 5}})
    write_curve(tmp_path / "expected.csv", rows)
    assert (tmp_path / "full/curve.csv").read_bytes() == (tmp_path / "expected.csv").read_bytes()
    assert list((tmp_path / ".resume").iterdir()) == []
    assert lines[0] == "train r1: 4 labeled + 4 unlabeled samples, 3 epochs on cpu"
    assert lines[-1].startswith(f"wrote {tmp_path / 'full/model.pt'} (final loss_total ")


def test_background_writer_saves_a_copy_and_raises_its_error(tmp_path):
    weights = torch.arange(6.0)
    state = {"model": {"w": weights}, "logs": [{"epoch": 1}], "epoch": 1}
    writer = BackgroundWriter()
    writer.save(tmp_path / "a.pt", state)
    weights.add_(100.0)  # training goes on while the thread writes
    state["logs"].append({"epoch": 2})
    writer.wait()
    saved = load_checkpoint(tmp_path / "a.pt")
    assert torch.equal(saved["model"]["w"], torch.arange(6.0))
    assert saved["logs"] == [{"epoch": 1}] and saved["epoch"] == 1
    writer.save(tmp_path / "a.pt" / "b.pt", state)  # under a file: cannot be written
    with pytest.raises(OSError):
        writer.wait()
    writer.wait()  # the error is raised once
    writer.save(tmp_path / "a.pt", {"epoch": 2})
    writer.save(tmp_path / "a.pt", {"epoch": 3})  # waits for the first write
    writer.wait()
    assert load_checkpoint(tmp_path / "a.pt")["epoch"] == 3


def stop_after_epoch_2(monkeypatch, tmp_path: Path) -> None:
    """Run until epoch 2's resume checkpoint is written, then stop as a kill would."""
    real_write_curve = run_module.write_curve

    def write_then_stop(path, rows):
        real_write_curve(path, rows)
        if len(rows) == 2:
            raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(run_module, "write_curve", write_then_stop)
        with pytest.raises(KeyboardInterrupt):
            run(tmp_path, "resumed", [])
    assert load_checkpoint(tmp_path / ".resume/r1.pt")["epoch"] == 2


def test_a_stopped_run_resumes_to_identical_weights_and_curve(tmp_path, monkeypatch):
    run(tmp_path, "full", [])
    stop_after_epoch_2(monkeypatch, tmp_path)
    lines: list[str] = []
    run(tmp_path, "resumed", lines)
    assert lines[0] == "resuming r1 after epoch 2"
    want = load_checkpoint(tmp_path / "full/model.pt")["model"]
    got = load_checkpoint(tmp_path / "resumed/model.pt")["model"]
    assert got.keys() == want.keys()
    for key, value in want.items():
        assert torch.equal(got[key], value), key
    assert ((tmp_path / "resumed/curve.csv").read_bytes()
            == (tmp_path / "full/curve.csv").read_bytes())


def test_a_resume_file_of_another_config_or_input_is_not_used(tmp_path, monkeypatch):
    stop_after_epoch_2(monkeypatch, tmp_path)
    lines: list[str] = []
    run(tmp_path, "other", lines, config={"train": {"seed": 6}})
    assert not any(line.startswith("resuming") for line in lines)
    assert list((tmp_path / ".resume").iterdir()) == []  # replaced, then removed at the end

    stop_after_epoch_2(monkeypatch, tmp_path)
    lines = []
    run(tmp_path, "other", lines, prepared_bytes=b"other prepared data")
    assert not any(line.startswith("resuming") for line in lines)
