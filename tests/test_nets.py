"""Smoke tests for every head (timm style) and reference tests for the C3DPO lifter."""

import math

import pytest
import torch

from pipeline.errors import UserError
from pipeline.nets import ModelArgs, build_backbone, build_model
from pipeline.nets.coordconv import CoordConv2d, coordinate_channels
from pipeline.nets.lifter import C3DPOLifter
from pipeline.nets.transformer import sine_position_encoding
from pipeline.ops.geometry import rotate_points, so3_exp_map
from pipeline.train.losses import Criterion, LossWeights, Targets, weighted_total

torch.set_num_threads(1)

K, S, SIZE, B = 10, 5, 32, 6
# Two categories: keypoints 0..5 and 6..9.
CATEGORY_SLICES = (slice(0, 6), slice(6, 10))


def tiny_args(**overrides) -> ModelArgs:
    base = dict(
        num_keypoints=K,
        num_seg_classes=S,
        image_size=SIZE,
        backbone="compact",
        backbone_weights=None,
        freeze_backbone=False,
        d_model=32,
        n_heads=2,
        n_encoder_layers=1,
        n_decoder_layers=2,
        dim_feedforward=32,
        transformer_dropout=0.1,
        seg_channels=16,
        seg_dropout=0.1,
        coordconv=True,
        with_segmentation=True,
        lifter_width=32,
        lifter_layers=1,
        shape_basis=4,
        context_dim=8,
        lifter_input_scale=1.0,
        n_canonical_rotations=2,
        inplane_augment_angle=math.pi / 8,
        detach_lifter_input=False,
    )
    base.update(overrides)
    return ModelArgs(**base)


def make_batch(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(B, 3, SIZE, SIZE, generator=g)
    class_mask = torch.zeros(B, K, dtype=torch.bool)
    for i in range(B):
        class_mask[i, CATEGORY_SLICES[i % 2]] = True
    target_mask = class_mask.clone()
    target_mask[0, 1] = False  # an invisible keypoint
    segmentation = torch.randint(0, S, (B, SIZE, SIZE), generator=g)
    segmentation[1, :4] = 255
    targets = Targets(
        keypoints_2d=torch.rand(B, K, 2, generator=g),
        target_mask=target_mask,
        is_labeled=torch.tensor([True, True, True, False, False, False]),
        segmentation=segmentation,
        class_mask=class_mask,
    )
    return images, class_mask, targets


def total_loss(model, images, class_mask, targets):
    outputs = model(images, class_mask)
    return weighted_total(Criterion()(outputs, targets), LossWeights()), outputs


@pytest.mark.parametrize("with_segmentation", [True, False])
def test_outputs_shapes_and_finite(with_segmentation):
    torch.manual_seed(0)
    model = build_model(tiny_args(with_segmentation=with_segmentation))
    images, class_mask, _ = make_batch()
    for train in (True, False):
        model.train(train)
        out = model(images, class_mask)
        if with_segmentation:
            assert out.segmentation_logits.shape == (B, S, SIZE, SIZE)
        else:
            assert out.segmentation_logits is None
        assert out.keypoints_2d.shape == (B, K, 2)
        assert out.keypoints_3d.shape == (B, K, 3)
        assert out.canonical_shape.shape == (B, K, 3)
        assert out.rotation.shape == (B, 3, 3)
        assert out.shape_coefficients.shape == (B, 4)
        assert out.reprojected_2d.shape == (B, K, 2)
        if train:
            assert out.canonical_reconstructed.shape == (2, B, K, 3)
        else:
            assert out.canonical_reconstructed is None
        for name, value in out._asdict().items():
            if value is not None:
                assert torch.isfinite(value).all(), name
        assert ((out.keypoints_2d >= 0) & (out.keypoints_2d <= 1)).all()
        assert (out.keypoints_3d[~class_mask] == 0).all()
        torch.testing.assert_close(out.reprojected_2d, out.keypoints_3d[..., :2])
        eye = torch.eye(3).expand(B, 3, 3)
        torch.testing.assert_close(
            out.rotation @ out.rotation.transpose(1, 2), eye, atol=1e-5, rtol=0
        )


@pytest.mark.parametrize("with_segmentation", [True, False])
def test_every_parameter_receives_a_gradient(with_segmentation):
    torch.manual_seed(0)
    model = build_model(tiny_args(with_segmentation=with_segmentation)).train()
    images, class_mask, targets = make_batch()
    loss, _ = total_loss(model, images, class_mask, targets)
    loss.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, f"{name} got no gradient"
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, f"{name} got an all-zero gradient"


def test_deterministic_under_seed():
    images, class_mask, _ = make_batch()
    outs = []
    for _ in range(2):
        torch.manual_seed(123)
        model = build_model(tiny_args())
        torch.manual_seed(7)
        outs.append(
            (
                model.state_dict(),
                model.train()(images, class_mask),
                model.eval()(images, class_mask),
            )
        )
    (sd_a, train_a, eval_a), (sd_b, train_b, eval_b) = outs
    for key in sd_a:
        torch.testing.assert_close(sd_a[key], sd_b[key], rtol=0, atol=0)
    for a, b in ((train_a, train_b), (eval_a, eval_b)):
        for name, va in a._asdict().items():
            vb = getattr(b, name)
            assert (va is None) == (vb is None)
            if va is not None:
                torch.testing.assert_close(va, vb, rtol=0, atol=0, msg=name)


def test_frozen_backbone_gets_no_gradient_and_keeps_bn_stats():
    torch.manual_seed(0)
    model = build_model(tiny_args(freeze_backbone=True)).train()
    bn = next(m for m in model.backbone.modules() if isinstance(m, torch.nn.BatchNorm2d))
    stats = bn.running_mean.clone()
    assert not bn.training
    images, class_mask, targets = make_batch()
    loss, _ = total_loss(model, images, class_mask, targets)
    loss.backward()
    assert all(p.grad is None and not p.requires_grad for p in model.backbone.parameters())
    assert model.transformer.query_embed.weight.grad is not None
    torch.testing.assert_close(bn.running_mean, stats, rtol=0, atol=0)


def test_mc_dropout_switch():
    torch.manual_seed(0)
    model = build_model(tiny_args(seg_dropout=0.3)).eval()
    images, class_mask, _ = make_batch()
    with torch.no_grad():
        features = model.forward_features(images)
        a, b = model.segment(features), model.segment(features)
        torch.testing.assert_close(a, b, rtol=0, atol=0)
        kp_before = model.forward_heads(features, class_mask, with_segmentation=False)
        model.set_mc_dropout(True)
        c, d = model.segment(features), model.segment(features)
        assert not torch.equal(c, d)
        kp_after = model.forward_heads(features, class_mask, with_segmentation=False)
        torch.testing.assert_close(kp_before.keypoints_3d, kp_after.keypoints_3d, rtol=0, atol=0)
        assert not model.training and not model.segmentation.training
        model.set_mc_dropout(False)
        torch.testing.assert_close(model.segment(features), a, rtol=0, atol=0)


def test_segment_mc_batched_call():
    torch.manual_seed(0)
    model = build_model(tiny_args(seg_dropout=0.3)).eval()
    images, _, _ = make_batch()
    n = 4
    with torch.no_grad():
        features = model.forward_features(images)
        single = model.segment(features)
        stacked = model.segment_mc(features, n)  # dropout off: every pass equals one call
        assert stacked.shape == (n, B, S, SIZE, SIZE)
        for i in range(n):
            torch.testing.assert_close(stacked[i], single, rtol=1e-5, atol=1e-6)
        model.set_mc_dropout(True)
        mc = model.segment_mc(features, n)
        separate = torch.stack([model.segment(features) for _ in range(n)])
        assert mc.shape == separate.shape == (n, B, S, SIZE, SIZE)
        # independent masks per repeat, and per batch element
        assert not torch.equal(mc[0], mc[1])
        # same distribution: the per-pixel spread over passes has the same scale
        ratio = mc.std(0).mean() / separate.std(0).mean()
        assert 0.7 < ratio < 1.4


def test_detach_lifter_input_stops_gradient_to_2d_head():
    torch.manual_seed(0)
    images, class_mask, _ = make_batch()
    for detach in (False, True):
        model = build_model(tiny_args(detach_lifter_input=detach)).train()
        out = model(images, class_mask)
        out.keypoints_3d.sum().backward()
        head_grad = model.transformer.keypoint_head.layers[0].weight.grad
        assert (head_grad is None) == detach


def test_compact_backbone_pyramid():
    backbone = build_backbone("compact")
    feats = backbone(torch.rand(2, 3, 64, 64))
    assert [tuple(f.shape[1:]) for f in feats] == [(32, 16, 16), (64, 8, 8), (128, 4, 4)]
    assert backbone.channels == [32, 64, 128] and backbone.strides == [4, 8, 16]


def test_resnet_backbone_errors(tmp_path):
    with pytest.raises(UserError, match="does not exist"):  # tests/test_resnet.py: the rest
        build_backbone("resnet18", tmp_path / "missing.pth")
    with pytest.raises(ValueError, match="unknown backbone"):
        build_backbone("vgg")


def test_model_args_and_input_validation():
    with pytest.raises(ValueError, match=r"ModelArgs\s+backbone"):  # a type: pydantic's words
        tiny_args(backbone="vgg")
    with pytest.raises(ValueError, match=r"ModelArgs\.image_size"):
        tiny_args(image_size=30)
    with pytest.raises(ValueError, match=r"ModelArgs\.seg_dropout"):
        tiny_args(seg_dropout=1.0)
    assert tiny_args().model_copy(update={"coordconv": False}).coordconv is False
    model = build_model(tiny_args())
    images, class_mask, _ = make_batch()
    with pytest.raises(ValueError, match="images"):
        model(images[:, :, :16], class_mask)
    with pytest.raises(ValueError, match="class_mask"):
        model(images, class_mask.float())


def test_plain_conv_ablation_and_coordinates():
    x = torch.zeros(2, 4, 3, 5)
    coords = coordinate_channels(x)
    assert coords.shape == (2, 2, 3, 5)
    torch.testing.assert_close(coords[0, 0, 0], torch.linspace(-1, 1, 5))
    torch.testing.assert_close(coords[0, 1, :, 0], torch.linspace(-1, 1, 3))
    assert CoordConv2d(4, 6).conv.in_channels == 6
    assert CoordConv2d(4, 6, with_coords=False).conv.in_channels == 4
    model = build_model(tiny_args(coordconv=False))
    images, class_mask, _ = make_batch()
    assert model(images, class_mask).segmentation_logits.shape == (B, S, SIZE, SIZE)


def test_coordconv_equals_a_convolution_of_the_concatenated_coordinates():
    """Slow reference: Conv2d over [x, coordinates], as the module's docstring defines it."""
    torch.manual_seed(0)
    layer = CoordConv2d(5, 7).double()
    x = torch.randn(3, 5, 6, 9, dtype=torch.float64, requires_grad=True)
    reference = layer.conv(torch.cat((x, coordinate_channels(x)), dim=1))
    out = layer(x)
    torch.testing.assert_close(out, reference)
    g = torch.randn_like(out)
    grads = torch.autograd.grad(out, (x, layer.conv.weight, layer.conv.bias), g)
    ref_grads = torch.autograd.grad(reference, (x, layer.conv.weight, layer.conv.bias), g)
    for a, b in zip(grads, ref_grads, strict=True):
        torch.testing.assert_close(a, b)


def test_sine_position_encoding_shape_and_range():
    pos = sine_position_encoding(3, 4, 16, dtype=torch.float32, device=torch.device("cpu"))
    assert pos.shape == (12, 16)
    assert pos.abs().max() <= 1
    assert not torch.equal(pos[0], pos[1]) and not torch.equal(pos[0], pos[4])


# --- lifter ------------------------------------------------------------------------------------


def constant_lifter(shape: torch.Tensor, log_rot: torch.Tensor, **kwargs) -> C3DPOLifter:
    """A lifter whose heads ignore the input: canonical shape ``shape``, rotation ``log_rot``."""
    lifter = C3DPOLifter(
        shape.shape[0], context_dim=3, width=16, n_layers=1, shape_basis=2, **kwargs
    ).double()
    with torch.no_grad():
        lifter.shape_layer.weight.zero_()
        lifter.shape_layer.bias.copy_(shape.reshape(-1))
        lifter.rot_layer.weight.zero_()
        lifter.rot_layer.bias.copy_(log_rot)
    return lifter


def test_lifter_closed_form_translation_makes_reprojection_exact():
    g = torch.Generator().manual_seed(0)
    k, b = 7, 3
    for scale in (1.0, 0.25):
        shape = torch.randn(k, 3, dtype=torch.float64, generator=g)
        log_rot = torch.tensor([0.3, -1.1, 0.5], dtype=torch.float64)
        lifter = constant_lifter(shape, log_rot, input_scale=scale).eval()
        r = so3_exp_map(log_rot[None])[0]
        camera = rotate_points(shape / scale, r)  # (K, 3)
        t = torch.tensor([[0.4, 0.6], [0.1, 0.2], [0.5, 0.5]], dtype=torch.float64)
        keypoints_2d = camera[None, :, :2] + t[:, None]  # (B, K, 2)
        mask = torch.ones(b, k, dtype=torch.bool)
        mask[1, :3] = False
        keypoints_2d[1, :3] = 5.0  # masked out: must not influence the translation
        out = lifter(keypoints_2d, mask, torch.randn(b, 3, dtype=torch.float64, generator=g))
        torch.testing.assert_close(out.reprojected_2d[mask], keypoints_2d[mask], atol=1e-12, rtol=0)
        torch.testing.assert_close(out.translation, t, atol=1e-12, rtol=0)
        torch.testing.assert_close(out.rotation, r.expand(b, 3, 3), atol=1e-12, rtol=0)
        torch.testing.assert_close(out.canonical_shape[mask], (shape / scale).expand(b, k, 3)[mask])
        torch.testing.assert_close(
            out.keypoints_3d[..., 2][mask], camera[:, 2].expand(b, k)[mask], atol=1e-12, rtol=0
        )
        assert (out.keypoints_3d[~mask] == 0).all()


def test_lifter_inplane_augmentation_is_undone():
    shape = torch.randn(6, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    log_rot = torch.tensor([0.2, 0.4, -0.3], dtype=torch.float64)
    angle = math.pi / 8
    lifter = constant_lifter(shape, log_rot, inplane_augment_angle=angle).train()
    keypoints_2d = torch.rand(8, 6, 2, dtype=torch.float64)
    out = lifter(keypoints_2d, torch.ones(8, 6, dtype=torch.bool), torch.zeros(8, 3).double())
    r0 = so3_exp_map(log_rot[None])[0]
    # The constant net predicts r0 in the augmented frame; undone, R = Rz(-theta) @ r0.
    rz = out.rotation @ r0.T  # (B, 3, 3)
    torch.testing.assert_close(
        rz[:, 2], torch.tensor([0, 0, 1.0]).double().expand(8, 3), atol=1e-12, rtol=0
    )
    theta = torch.atan2(rz[:, 1, 0], rz[:, 0, 0])
    assert theta.abs().max() <= angle + 1e-9 and theta.abs().max() > 0
    # X_cam is consistent with the undone rotation.
    torch.testing.assert_close(
        out.keypoints_3d - torch.nn.functional.pad(out.translation, (0, 1))[:, None],
        rotate_points(shape.expand(8, 6, 3), out.rotation),
        atol=1e-12,
        rtol=0,
    )


def test_lifter_canonicalization_uses_shared_basis():
    torch.manual_seed(0)
    lifter = C3DPOLifter(5, width=16, n_layers=1, shape_basis=3, n_canonical_rotations=3).train()
    out = lifter(torch.rand(4, 5, 2), torch.ones(4, 5, dtype=torch.bool))
    assert out.canonical_reconstructed.shape == (3, 4, 5, 3)
    # psi's output lies in the span of the shared basis: mean shape + W @ alpha.
    basis, mean = lifter.shape_layer.weight, lifter.shape_layer.bias  # (3K, D), (3K,)
    residual = out.canonical_reconstructed.reshape(12, 15) - mean
    alpha = torch.linalg.lstsq(basis, residual.T).solution
    torch.testing.assert_close(basis @ alpha, residual.T, atol=1e-5, rtol=0)
    assert C3DPOLifter(5, width=16, n_layers=1, n_canonical_rotations=0).psi is None
