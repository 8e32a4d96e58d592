"""Element-wise dropout from 16 random bits per element, with the N_D Monte Carlo copies fused.

torch's CPU dropout draws its masks with ``bernoulli_``, about 10 ns per element on 2 cores:
over half of the MC-dropout inference time (N_D = 50 passes of the segmentation decoder) went
into drawing masks. Here a mask element is 16 bits of one 64-bit draw of torch's generator (4
elements per draw), kept when the bits lie below ``round((1 - p) * 2**16)``: the keep
probability is that count over ``2**16`` (``p`` itself to within ``2**-17``), and the kept
values are scaled by its inverse, so the expectation is the input's, as in torch's dropout.
The draws come from torch's default generator (``torch.manual_seed`` seeds them).

``copies`` > 1 applies independent masks to ``copies`` virtual repeats of the input along the
batch dimension without first materialising the repeat (the Monte Carlo passes share the
blocks in front of the first dropout).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

BITS = 16
LEVELS = 1 << BITS


def keep_threshold(p: float) -> int:
    """The number of the ``2**16`` bit patterns kept by dropout with probability ``p``."""
    if not 0.0 <= p < 1.0:
        raise ValueError(f"dropout probability must be in [0, 1), got {p}")
    return max(1, round((1.0 - p) * LEVELS))


def random_bits(
    shape: tuple[int, ...], device: torch.device, strides: tuple[int, ...] | None = None
) -> Tensor:
    """``int16`` tensor of ``shape`` with uniform random bit patterns (torch's generator).

    ``strides``: the layout (of a dense tensor of ``shape``, e.g. channels-last) in which the
    patterns are laid out in draw order; default row-major.
    """
    n = math.prod(shape)
    words = torch.randint(-(2**63), 2**63 - 1, ((n + 3) // 4,), dtype=torch.int64, device=device)
    flat = words.view(torch.int16)[:n]
    return flat.view(shape) if strides is None else flat.as_strided(shape, strides)


def dropout(x: Tensor, p: float, active: bool = True, copies: int = 1) -> Tensor:
    """Dropout of ``x (B, ...)``; with ``copies`` > 1 of ``x`` repeated ``copies`` times along
    dim 0 (``(copies * B, ...)``, copy ``i`` at rows ``i * B:(i + 1) * B``, each with its masks).

    Inactive (or ``p == 0``) returns ``x`` (repeated when ``copies`` > 1).
    """
    if copies < 1:
        raise ValueError(f"copies must be >= 1, got {copies}")
    if not active or p == 0.0:
        return x if copies == 1 else x.repeat(copies, *([1] * (x.dim() - 1)))
    keep = keep_threshold(p)
    channels_last = x.dim() == 4 and x.is_contiguous(memory_format=torch.channels_last)
    if not (channels_last or x.is_contiguous()):
        x = x.contiguous()
    # the patterns in x's own memory order (channels-last stays so: no strided passes)
    bits = random_bits((copies, *x.shape), x.device, (x.numel(), *x.stride()))
    if _without_grad(x):
        return _fused(x, bits, keep, copies)
    kept = bits < keep - LEVELS // 2
    if copies == 1:
        return torch.where(kept[0], x, x.new_zeros(())).mul_(LEVELS / keep)
    # the copies share x: scale it once, before it is broadcast over them
    out = torch.where(kept, x * (LEVELS / keep), x.new_zeros(()))
    return out.view(copies * x.shape[0], *x.shape[1:])


def _without_grad(x: Tensor) -> bool:
    """Whether the one-pass kernel applies: float32 on the CPU and no gradient to record."""
    grad = torch.is_grad_enabled() and x.requires_grad
    return not grad and x.device.type == "cpu" and x.dtype == torch.float32


def _fused(x: Tensor, bits: Tensor, keep: int, copies: int) -> Tensor:
    """:func:`dropout`'s output from the one-pass kernel, laid out as torch's ops lay it out
    (each copy in ``x``'s memory order)."""
    from pipeline.nets.dropout_kernel import masked_scale

    n = x.numel()
    out = torch.empty_strided((copies, *x.shape), (n, *x.stride()), dtype=x.dtype)
    flat = (t.as_strided((t.numel(),), (1,)).numpy() for t in (bits, x, out))
    masked_scale(*flat, keep - LEVELS // 2, np.float32(LEVELS / keep), torch.get_num_threads())
    return out[0] if copies == 1 else out.view(copies * x.shape[0], *x.shape[1:])
