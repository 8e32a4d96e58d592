"""Loss terms against naive loops; empty subsets; ignore index; weighting; finiteness check."""

import math

import pytest
import torch

from pipeline.nets import PPHOutputs
from pipeline.train.losses import (
    Criterion,
    LossWeights,
    Targets,
    check_finite,
    pseudo_huber,
    weighted_total,
)

torch.set_num_threads(1)

B, K, S, H, W, NC = 4, 5, 3, 4, 6, 2


def make_case(seed: int = 0, is_labeled=(True, True, False, False)):
    g = torch.Generator().manual_seed(seed)

    def rand(*shape):
        return torch.randn(*shape, generator=g, dtype=torch.float64, requires_grad=True)

    class_mask = torch.tensor([[1, 1, 1, 0, 0], [0, 0, 1, 1, 1]] * 2, dtype=torch.bool)
    target_mask = class_mask.clone()
    target_mask[0, 0] = target_mask[3, 4] = False
    keypoints_2d = torch.rand(B, K, 2, generator=g, dtype=torch.float64)
    keypoints_2d[~target_mask] = float("nan")  # undefined targets must not leak
    segmentation = torch.randint(0, S, (B, H, W), generator=g)
    segmentation[0, 0] = 255
    segmentation[2, :, :3] = 255
    outputs = PPHOutputs(
        segmentation_logits=rand(B, S, H, W),
        keypoints_2d=rand(B, K, 2),
        keypoints_3d=rand(B, K, 3),
        canonical_shape=rand(B, K, 3),
        rotation=torch.eye(3, dtype=torch.float64).expand(B, 3, 3),
        shape_coefficients=rand(B, 2),
        reprojected_2d=rand(B, K, 2),
        canonical_reconstructed=rand(NC, B, K, 3),
    )
    targets = Targets(keypoints_2d, target_mask, torch.tensor(is_labeled), segmentation, class_mask)
    return outputs, targets


def naive_huber(d2: float, s: float) -> float:
    return (math.sqrt(1 + d2 / s**2 + 1e-4) - 1) * s


def naive_pixel_ce(outputs: PPHOutputs, targets: Targets, labeled: bool):
    """(label, cross-entropy) of every non-ignored pixel of the labeled / unlabeled samples."""
    seg = outputs.segmentation_logits.detach()
    for b in range(B):
        if bool(targets.is_labeled[b]) != labeled:
            continue
        for y in range(H):
            for x in range(W):
                label = int(targets.segmentation[b, y, x])
                if label == 255:
                    continue
                logits = [float(seg[b, c, y, x]) for c in range(S)]
                yield label, math.log(sum(math.exp(v) for v in logits)) - logits[label]


def naive_terms(outputs: PPHOutputs, targets: Targets, s: float) -> dict[str, float]:
    outputs = PPHOutputs(*(None if v is None else v.detach() for v in outputs))
    terms = {}
    for name, want in (("labeled", True), ("unlabeled", False)):
        total, count = 0.0, 0
        for b in range(B):
            for k in range(K):
                if bool(targets.is_labeled[b]) == want and targets.target_mask[b, k]:
                    for c in range(2):
                        total += abs(
                            float(outputs.keypoints_2d[b, k, c] - targets.keypoints_2d[b, k, c])
                        )
                    count += 1
        terms[f"loss_2d_{name}"] = total / max(count, 1)
        pixels = [ce for label, ce in naive_pixel_ce(outputs, targets, want)]
        terms[f"loss_seg_{name}"] = sum(pixels) / max(len(pixels), 1)
    total, count = 0.0, 0
    for b in range(B):
        for k in range(K):
            if targets.class_mask[b, k]:
                d2 = sum(
                    float(outputs.keypoints_2d[b, k, c] - outputs.reprojected_2d[b, k, c]) ** 2
                    for c in range(2)
                )
                total += naive_huber(d2, s)
                count += 1
    terms["loss_reproj"] = total / count
    per_sample = []
    for n in range(NC):
        for b in range(B):
            vals = []
            for k in range(K):
                if targets.class_mask[b, k]:
                    d2 = sum(
                        float(
                            outputs.canonical_reconstructed[n, b, k, c]
                            - outputs.canonical_shape[b, k, c]
                        )
                        ** 2
                        for c in range(3)
                    )
                    vals.append(naive_huber(d2, s))
            per_sample.append(sum(vals) / max(len(vals), 1))
    terms["loss_canon"] = sum(per_sample) / len(per_sample)
    return terms


@pytest.mark.parametrize("scale", [0.01, 0.5])
def test_terms_match_naive_loops(scale):
    outputs, targets = make_case()
    terms = Criterion(huber_scale=scale)(outputs, targets)
    expected = naive_terms(outputs, targets, scale)
    assert set(terms) == set(expected)
    for name, value in expected.items():
        assert terms[name].item() == pytest.approx(value, rel=1e-10, abs=1e-12), name


def naive_balanced_seg(outputs: PPHOutputs, targets: Targets) -> float:
    """The unlabeled samples' cross-entropy: the mean of its background mean and plane mean."""
    sums, counts = [0.0, 0.0], [0, 0]
    for label, ce in naive_pixel_ce(outputs, targets, labeled=False):
        group = 0 if label == 0 else 1
        sums[group] += ce
        counts[group] += 1
    means = [t / n for t, n in zip(sums, counts, strict=True) if n]
    return sum(means) / len(means) if means else 0.0


def test_balanced_unlabeled_seg_matches_naive_loop():
    outputs, targets = make_case()
    plain = Criterion()(outputs, targets)
    terms = Criterion(balance_unlabeled_seg=True)(outputs, targets)
    expected = naive_balanced_seg(outputs, targets)
    assert terms["loss_seg_unlabeled"].item() == pytest.approx(expected, rel=1e-10)
    assert terms["loss_seg_unlabeled"].item() != pytest.approx(plain["loss_seg_unlabeled"].item())
    for name in set(terms) - {"loss_seg_unlabeled"}:  # the labeled term stays the plain mean
        assert terms[name].item() == plain[name].item(), name


@pytest.mark.parametrize("fill", [0, 2, 255])
def test_balanced_unlabeled_seg_with_one_group_or_none(fill):
    outputs, targets = make_case()
    seg = targets.segmentation.clone()
    seg[~targets.is_labeled] = fill  # only background, only one plane, or nothing certain
    targets = targets._replace(segmentation=seg)
    plain = Criterion()(outputs, targets)["loss_seg_unlabeled"]
    term = Criterion(balance_unlabeled_seg=True)(outputs, targets)["loss_seg_unlabeled"]
    assert term.item() == pytest.approx(plain.item(), rel=1e-12)  # one group: its own mean
    assert term.item() == pytest.approx(naive_balanced_seg(outputs, targets), rel=1e-10)
    assert term.grad_fn is not None
    term.backward()
    assert torch.isfinite(outputs.segmentation_logits.grad).all()


def test_gradients_finite_with_nan_targets():
    outputs, targets = make_case()
    terms = Criterion()(outputs, targets)
    weighted_total(terms, LossWeights()).backward()
    for name in (
        "keypoints_2d",
        "segmentation_logits",
        "reprojected_2d",
        "canonical_shape",
        "canonical_reconstructed",
    ):
        grad = getattr(outputs, name).grad
        assert grad is not None and torch.isfinite(grad).all(), name


def test_empty_subsets_are_exact_zero_and_keep_graph():
    outputs, targets = make_case(is_labeled=(True, True, True, True))
    terms = Criterion()(outputs, targets)
    for name in ("loss_2d_unlabeled", "loss_seg_unlabeled"):
        assert terms[name].item() == 0.0
        assert terms[name].grad_fn is not None, name
    outputs, targets = make_case(is_labeled=(False, False, False, False))
    targets = targets._replace(segmentation=torch.full((B, H, W), 255))  # no certain pixel
    terms = Criterion()(outputs, targets)
    for name in ("loss_2d_labeled", "loss_seg_labeled", "loss_seg_unlabeled"):
        assert terms[name].item() == 0.0 and not math.isnan(terms[name].item())
        assert terms[name].grad_fn is not None, name
    weighted_total(terms, LossWeights()).backward()
    assert torch.isfinite(outputs.segmentation_logits.grad).all()
    assert (outputs.segmentation_logits.grad == 0).all()


def test_ignore_index_respected():
    outputs, targets = make_case()
    base = Criterion()(outputs, targets)
    logits = outputs.segmentation_logits.detach().clone()
    ignored = (targets.segmentation == 255)[:, None].expand_as(logits)
    logits[ignored] += 100.0
    changed = Criterion()(outputs._replace(segmentation_logits=logits), targets)
    for name in ("loss_seg_labeled", "loss_seg_unlabeled"):
        assert changed[name].item() == pytest.approx(base[name].item(), rel=1e-12)


def test_missing_segmentation_and_canonical_give_zero():
    outputs, targets = make_case()
    terms = Criterion()(
        outputs._replace(segmentation_logits=None, canonical_reconstructed=None), targets
    )
    assert terms["loss_seg_labeled"].item() == terms["loss_seg_unlabeled"].item() == 0.0
    assert terms["loss_canon"].item() == 0.0
    terms = Criterion()(outputs, targets._replace(segmentation=None))
    assert terms["loss_seg_labeled"].item() == 0.0


def test_bad_targets_are_rejected():
    outputs, targets = make_case()
    bad = targets.segmentation.clone()
    bad[0, 1, 1] = S  # out of range and not 255
    with pytest.raises(ValueError, match="segmentation"):
        Criterion()(outputs, targets._replace(segmentation=bad))
    with pytest.raises(ValueError, match="target_mask"):
        Criterion()(outputs, targets._replace(target_mask=targets.target_mask[:, :3]))


def test_pseudo_huber_limits():
    d = torch.tensor([0.0, 1e-4, 10.0], dtype=torch.float64)
    loss = pseudo_huber(d**2, 0.01)
    assert loss[0].item() == pytest.approx((math.sqrt(1.0001) - 1) * 0.01)
    assert loss[2].item() == pytest.approx(10.0, rel=1e-3)


def test_weighted_total_and_check_finite():
    outputs, targets = make_case()
    terms = Criterion()(outputs, targets)
    w = LossWeights(w_2d=2.0, w_seg=0.5, w_reproj=3.0, w_canon=0.25)
    expected = (
        2.0 * (terms["loss_2d_labeled"] + terms["loss_2d_unlabeled"])
        + 0.5 * (terms["loss_seg_labeled"] + terms["loss_seg_unlabeled"])
        + 3.0 * terms["loss_reproj"]
        + 0.25 * terms["loss_canon"]
    )
    torch.testing.assert_close(weighted_total(terms, w), expected)
    with pytest.raises(KeyError, match="loss_typo"):
        weighted_total({**terms, "loss_typo": terms["loss_canon"]}, w)
    check_finite(terms)
    with pytest.raises(FloatingPointError, match="loss_reproj"):
        check_finite({**terms, "loss_reproj": torch.tensor(float("nan"))})
