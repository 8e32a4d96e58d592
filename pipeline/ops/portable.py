"""Float kernels whose bits do not depend on the CPU's vendor.

torch computes an element-wise ``sqrt`` (``Tensor.sqrt``, ``pow(0.5)``, AdamW's denominator)
with MKL's vector math library, and MKL picks that code path by the CPU's vendor and model even
under ``MKL_CBWR``: the same input gives other bits on an AMD and an Intel CPU
(``docs/numerics.md``). :func:`sqrt` is computed with torch's own kernels, a correctly rounded
``1 / sqrt`` followed by a division (within 2 ulp of the exact root, exactly 0 at 0), which
give the same bits on every x86-64 CPU with AVX2.
"""

from __future__ import annotations

import torch
from torch import Tensor


class _Sqrt(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        out = x.rsqrt().reciprocal_()
        ctx.save_for_backward(out)
        return out

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        (out,) = ctx.saved_tensors
        return grad / (2.0 * out)  # d sqrt(x) / dx = 1 / (2 sqrt(x)), as torch's sqrt


def sqrt(x: Tensor) -> Tensor:
    """Element-wise square root without MKL's vendor-dependent code (differentiable)."""
    return _Sqrt.apply(x)


def sqrt_foreach(tensors: list[Tensor]) -> list[Tensor]:
    """:func:`sqrt` of each tensor (no autograd), as one ``torch._foreach`` call each step."""
    out = torch._foreach_rsqrt(tensors)
    torch._foreach_reciprocal_(out)
    return out
