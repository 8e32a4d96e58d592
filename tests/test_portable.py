"""The vendor-independent square root and the AdamW built on it (pipeline.ops.portable)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.ops import portable
from pipeline.train.optim import PortableAdamW

ROOT = Path(__file__).resolve().parents[1]


def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance in float32 units in the last place (positive finite values)."""
    return np.abs(a.view(np.int32).astype(np.int64) - b.view(np.int32).astype(np.int64))


def test_sqrt_matches_reference_within_two_ulps():
    g = torch.Generator().manual_seed(0)
    scale = 10.0 ** torch.randint(-30, 30, (20000,), generator=g)
    x = torch.rand(20000, generator=g) * scale
    x = x[x > 0]
    ours = portable.sqrt(x).numpy()
    reference = np.array([math.sqrt(v) for v in x.double().tolist()], dtype=np.float32)
    assert _ulps(ours, reference).max() <= 2
    assert (ours == reference).mean() > 0.5  # mostly exact, not merely close


def test_sqrt_special_values():
    x = torch.tensor([0.0, 1.0, 4.0, math.inf, -1.0, math.nan])
    out = portable.sqrt(x)
    assert out[:4].tolist() == [0.0, 1.0, 2.0, math.inf]
    assert out[4:].isnan().all()
    assert portable.sqrt_foreach([x[:4]])[0].tolist() == [0.0, 1.0, 2.0, math.inf]


def test_sqrt_gradient_is_that_of_sqrt():
    x = torch.linspace(0.1, 9.0, 50, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(portable.sqrt, (x,))
    y = x.detach().clone().requires_grad_(True)
    portable.sqrt(y).sum().backward()
    torch.testing.assert_close(y.grad, 0.5 / y.detach().sqrt())


def _net() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(6, 16), torch.nn.ReLU(), torch.nn.Linear(16, 2))


def _train(make_opt, steps: int = 20, skip_grad_of: int | None = None) -> tuple:
    net = _net()
    opt = make_opt(net.parameters())
    g = torch.Generator().manual_seed(1)
    for step in range(steps):
        loss = net(torch.randn(8, 6, generator=g)).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        if skip_grad_of is not None and step % 3 == 0:
            list(net.parameters())[skip_grad_of].grad = None  # a step without its gradient
        opt.step()
    return net, opt


def test_adamw_follows_torch_adamw():
    for skip in (None, 1):
        ours, _ = _train(lambda p: PortableAdamW(p, lr=1e-2, weight_decay=0.1), skip_grad_of=skip)
        ref, _ = _train(
            lambda p: torch.optim.AdamW(p, lr=1e-2, weight_decay=0.1), skip_grad_of=skip
        )
        for a, b in zip(ours.parameters(), ref.parameters(), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_adamw_state_loads_from_torch_and_resumes_identically():
    _, ref_opt = _train(lambda p: torch.optim.AdamW(p, lr=1e-2), steps=3)
    net = _net()
    opt = PortableAdamW(net.parameters(), lr=1e-2)
    opt.load_state_dict(ref_opt.state_dict())
    assert set(opt.state[next(net.parameters())]) == {"step", "exp_avg", "exp_avg_sq"}
    # and continues as torch's would (its tensor step read as a number)
    ref_net, ref_opt = _train(lambda p: torch.optim.AdamW(p, lr=1e-2), steps=3)
    net.load_state_dict(ref_net.state_dict())
    g = torch.Generator().manual_seed(9)
    x = torch.randn(8, 6, generator=g)
    for model, optimizer in ((net, opt), (ref_net, ref_opt)):
        optimizer.zero_grad()
        model(x).pow(2).mean().backward()
        optimizer.step()
    assert opt.state[next(net.parameters())]["step"] == 4
    for a, b in zip(net.parameters(), ref_net.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    # a run resumed from our own state continues exactly as an uninterrupted one
    full, _ = _train(lambda p: PortableAdamW(p, lr=1e-2), steps=6)
    half, half_opt = _train(lambda p: PortableAdamW(p, lr=1e-2), steps=3)
    resumed = PortableAdamW(half.parameters(), lr=1e-2)
    resumed.load_state_dict(half_opt.state_dict())
    g = torch.Generator().manual_seed(1)
    for _ in range(3):
        torch.randn(8, 6, generator=g)  # the first three batches, already seen
    for _ in range(3):
        loss = half(torch.randn(8, 6, generator=g)).pow(2).mean()
        resumed.zero_grad()
        loss.backward()
        resumed.step()
    for a, b in zip(full.parameters(), half.parameters(), strict=True):
        assert torch.equal(a, b)


def test_adamw_state_loads_into_torch_and_refuses_other_shapes():
    ours_net, ours = _train(lambda p: PortableAdamW(p, lr=1e-2, weight_decay=0.1), steps=3)
    ref = torch.optim.AdamW(ours_net.parameters(), lr=0.5)
    ref.load_state_dict(ours.state_dict())
    assert ref.param_groups[0]["lr"] == 1e-2 and ref.param_groups[0]["weight_decay"] == 0.1
    first = next(ours_net.parameters())
    assert torch.equal(ref.state[first]["exp_avg"], ours.state[first]["exp_avg"])
    small = PortableAdamW(torch.nn.Linear(2, 2).parameters())
    with pytest.raises(ValueError, match="expected 1 group of 2 parameters"):
        small.load_state_dict(ours.state_dict())
    amsgrad = torch.optim.AdamW(_net().parameters(), amsgrad=True)
    with pytest.raises(ValueError, match="amsgrad"):
        PortableAdamW(_net().parameters()).load_state_dict(amsgrad.state_dict())
    with pytest.raises(ValueError, match="twice"):
        PortableAdamW([first, first])


def test_adamw_zero_grad_and_start_up_without_dynamo():
    net, opt = _train(lambda p: PortableAdamW(p, lr=1e-2), steps=1)
    opt.zero_grad(set_to_none=False)
    assert all(p.grad is not None and not p.grad.any() for p in net.parameters())
    opt.zero_grad()
    assert all(p.grad is None for p in net.parameters())
    # torch's Optimizer base class imports torch._dynamo (~1.4 s); this optimizer does not
    code = (
        "import sys, torch\n"
        "from pipeline.train.optim import PortableAdamW\n"
        "net = torch.nn.Linear(3, 2)\n"
        "opt = PortableAdamW(net.parameters())\n"
        "net(torch.ones(4, 3)).sum().backward(); opt.step(); opt.zero_grad(); opt.state_dict()\n"
        "assert 'torch._dynamo' not in sys.modules, 'torch._dynamo imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
