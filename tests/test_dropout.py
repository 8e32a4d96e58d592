"""Dropout from 16 random bits (pipeline.nets.dropout) and MC inference against per-pass passes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from pipeline.nets import build_model
from pipeline.nets import dropout as dropout_module
from pipeline.nets.dropout import LEVELS, dropout, keep_threshold, random_bits
from pipeline.pseudo.mc import mc_certainty
from tests.test_nets import make_batch, tiny_args


def reference_dropout(x: torch.Tensor, bits: torch.Tensor, p: float) -> torch.Tensor:
    """Slow reference: element by element, keep when the 16-bit pattern is below the count."""
    keep = keep_threshold(p)
    scale = np.float32(LEVELS / keep)  # float32 arithmetic, as the tensor's
    flat_x, flat_bits = x.flatten().numpy(), bits.flatten().tolist()
    out = [
        v * scale if b + LEVELS // 2 < keep else 0.0 for v, b in zip(flat_x, flat_bits, strict=True)
    ]
    return torch.tensor(np.array(out, np.float32)).view(bits.shape)


def test_matches_the_element_wise_reference_for_the_same_draws():
    x = torch.randn(3, 4, 5, 6)
    for p, copies in ((0.2, 1), (0.5, 3), (0.05, 2)):
        torch.manual_seed(7)
        out = dropout(x, p, copies=copies)
        torch.manual_seed(7)
        bits = random_bits((copies, *x.shape), x.device)
        expected = reference_dropout(x.expand(copies, *x.shape).contiguous(), bits, p)
        torch.testing.assert_close(out, expected.view(copies * 3, 4, 5, 6), rtol=0, atol=0)


def test_keep_rate_scale_and_independence():
    torch.manual_seed(0)
    x = torch.ones(2, 500_000)
    out = dropout(x, 0.2, copies=2)  # (4, 500000): two copies of two rows
    kept = out != 0
    assert abs(kept.float().mean().item() - 0.8) < 2e-3
    assert torch.allclose(out[kept], torch.tensor(LEVELS / keep_threshold(0.2)))
    assert abs(out.mean().item() - 1.0) < 5e-3  # expectation preserved
    # the copies' masks and the rows' masks are independent: agreement as for independent coins
    for a, b in ((0, 2), (0, 1)):
        agree = (kept[a] == kept[b]).float().mean().item()
        assert abs(agree - (0.8**2 + 0.2**2)) < 3e-3
    assert keep_threshold(0.2) / LEVELS == pytest.approx(0.8, abs=2**-17)


def test_channels_last_input_gets_its_masks_in_its_own_memory_order():
    x = torch.randn(2, 3, 4, 5)
    torch.manual_seed(2)
    plain = dropout(x, 0.4, copies=2)
    torch.manual_seed(2)
    last = dropout(x.contiguous(memory_format=torch.channels_last), 0.4, copies=2)
    assert last.is_contiguous(memory_format=torch.channels_last)
    # the same draws, laid out in each input's memory order: the k-th kept element in memory
    assert torch.equal((last != 0).permute(0, 2, 3, 1).flatten(), (plain != 0).flatten())


@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize("copies", [1, 5])
def test_the_no_grad_kernel_gives_torch_s_bytes_and_layout(monkeypatch, channels_last, copies):
    x = torch.randn(3, 6, 5, 7)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    torch.manual_seed(4)
    fused = dropout(x, 0.25, copies=copies)  # no gradient needed: the one-pass kernel
    monkeypatch.setattr(dropout_module, "_without_grad", lambda t: False)
    torch.manual_seed(4)
    ops = dropout(x, 0.25, copies=copies)  # torch's compare, multiply and select
    assert fused.stride() == ops.stride() and fused.shape == ops.shape
    assert torch.equal(fused.view(torch.int32), ops.view(torch.int32))


# 32768 keeps every pattern (keep_threshold of a tiny p), -32767 only the lowest one
@pytest.mark.parametrize("threshold", [1000, 32768, -32767])
def test_the_kernel_s_result_does_not_depend_on_its_threads(threshold):
    from pipeline.nets.dropout_kernel import MIN_PER_THREAD, masked_scale

    rng = np.random.default_rng(0)
    n, copies = MIN_PER_THREAD + 17, 3
    x = rng.standard_normal(n).astype(np.float32)
    x[:5] = [np.nan, np.inf, -np.inf, -0.0, -1.0]  # dropped ones give +0, as torch.where
    bits = rng.integers(-(2**15), 2**15, copies * n).astype(np.int16)
    bits[:3] = [-(2**15), 2**15 - 1, threshold if threshold < 2**15 else 0]
    outs = []
    for threads in (1, 2, 3):
        out = np.full(copies * n, np.nan, np.float32)
        masked_scale(bits, x, out, threshold, np.float32(1.25), threads)
        outs.append(out)
    # the slow reference: numpy's compare and select over the copies
    expected = np.where(bits < threshold, np.tile(x, copies) * np.float32(1.25), np.float32(0))
    for out in outs:
        assert np.array_equal(out.view(np.int32), expected.view(np.int32))


def test_the_kernel_is_used_only_without_a_gradient():
    x = torch.randn(2, 3, 4, 4, requires_grad=True)
    assert dropout(x, 0.2).grad_fn is not None  # training: differentiable torch ops
    with torch.no_grad():
        assert dropout(x, 0.2, copies=3).grad_fn is None
    assert dropout_module._without_grad(x.detach())
    assert not dropout_module._without_grad(x)
    assert not dropout_module._without_grad(x.detach().double())


def test_bits_are_uniform_over_all_16_bit_patterns():
    torch.manual_seed(1)
    bits = random_bits((1 << 20,), torch.device("cpu")).numpy().astype(np.int64) + 32768
    counts = np.bincount(bits >> 12, minlength=16)  # the top 4 bits of each pattern
    assert counts.min() > 0.97 * len(bits) / 16 and counts.max() < 1.03 * len(bits) / 16
    assert abs(((bits & 1).mean()) - 0.5) < 3e-3  # the lowest bit too


def test_inactive_zero_and_gradient():
    x = torch.randn(4, 3, requires_grad=True)
    assert dropout(x, 0.3, active=False) is x
    assert dropout(x, 0.0) is x
    torch.testing.assert_close(dropout(x, 0.3, active=False, copies=2), x.repeat(2, 1))
    torch.manual_seed(3)
    out = dropout(x, 0.3)
    out.sum().backward()
    torch.testing.assert_close(x.grad, (out != 0).float() * (LEVELS / keep_threshold(0.3)))
    with pytest.raises(ValueError, match="dropout probability"):
        dropout(x, 1.0)
    with pytest.raises(ValueError, match="copies"):
        dropout(x, 0.1, copies=0)


def _per_pass_reference(decoder, features, draws, n_passes):
    """T_S run pass by pass with the masks segment_mc drew (NCHW, one image batch per pass)."""
    f4, f8, f16 = features
    p = decoder.dropout
    keep = keep_threshold(p)
    b = f16.shape[0]

    def drop(x, bits):
        return torch.where(bits < keep - LEVELS // 2, x * (LEVELS / keep), 0.0)

    passes = []
    for i in range(n_passes):
        rows = slice(i * b, (i + 1) * b)
        x = drop(decoder.input_block(f16), draws[0][i])
        for level, (block, f) in enumerate(zip(decoder.skip_blocks, (f8, f4), strict=True)):
            x = F.interpolate(x, size=f.shape[-2:], mode="bilinear", align_corners=False)
            x = x + drop(block(f), draws[1 + 2 * level][i])
            x = drop(decoder.merge_blocks[level](x), draws[2 + 2 * level][0, rows])
        passes.append(decoder.classifier(x))
    return torch.stack(passes)


def test_mc_passes_equal_separate_passes_with_the_same_masks(monkeypatch):
    torch.manual_seed(0)
    model = build_model(tiny_args(seg_dropout=0.3)).eval()
    images, _, _ = make_batch()
    draws = []

    def recording(shape, device, strides=None):
        bits = random_bits(shape, device, strides)
        draws.append(bits)
        return bits

    monkeypatch.setattr(dropout_module, "random_bits", recording)
    n = 12
    with torch.no_grad():
        features = model.forward_features(images)
        model.set_mc_dropout(True)
        torch.manual_seed(5)
        fast = model.segment_mc(features, n, full_resolution=False)
        assert len(draws) == 5
        reference = _per_pass_reference(model.segmentation, features, draws, n)
    torch.testing.assert_close(fast, reference, rtol=1e-5, atol=1e-5)
    ours = mc_certainty(fast.transpose(0, 1), 0.05)
    ref = mc_certainty(reference.transpose(0, 1), 0.05)
    assert 0.05 < ours.certain.mean() < 0.95  # a test with both kinds of pixel
    np.testing.assert_array_equal(ours.certain, ref.certain)
    np.testing.assert_array_equal(ours.labels, ref.labels)
