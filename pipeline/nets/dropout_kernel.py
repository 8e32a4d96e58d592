"""The no-grad dropout kernel: mask and scale in one pass (numba, releases the GIL).

:func:`pipeline.nets.dropout.dropout` draws ``int16`` bit patterns and, for each element, keeps
``x * scale`` where the pattern lies below a threshold and writes 0 elsewhere. torch does that
in three passes (compare, multiply, select) over ``copies`` times the input; this does it in
one, with the same float32 products, so the output bytes are the same. It only runs where no
gradient is needed (MC-dropout inference); training keeps torch's differentiable ops.
:func:`masked_scale` splits the elements over torch's intra-op thread count, so the cores
that torch's own passes used stay busy.
"""

from __future__ import annotations

import functools
import itertools
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

MIN_PER_THREAD = 1 << 15  # output elements below which one thread does it all


@numba.njit(cache=True, nogil=True)
def _kernel(
    bits: np.ndarray, x: np.ndarray, out: np.ndarray, threshold: int, scale: np.float32,
    lo: int, hi: int,
) -> None:
    n = x.size
    zero = np.float32(0.0)
    xs = x[lo:hi]
    for c in range(bits.size // n):
        # slices indexed from 0 by a range: numba drops its negative-index wrap-around and
        # LLVM vectorises the loop (about 10x faster than indexing the flat arrays directly)
        b = bits[c * n + lo : c * n + hi]
        o = out[c * n + lo : c * n + hi]
        for i in range(hi - lo):
            o[i] = xs[i] * scale if b[i] < threshold else zero


@functools.cache
def _pool(threads: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(threads, thread_name_prefix="pph-dropout")


def masked_scale(
    bits: np.ndarray, x: np.ndarray, out: np.ndarray, threshold: int, scale: np.float32,
    threads: int = 1,
) -> None:
    """``out[c * n + i] = x[i] * scale if bits[c * n + i] < threshold else 0`` for every copy
    ``c`` of ``x (n,)``; ``bits`` and ``out`` hold ``copies * n`` elements (flat, memory
    order). Each of ``threads`` threads takes a slice of ``x``'s elements in every copy (the
    result does not depend on the split)."""
    n = x.size
    parts = max(1, min(threads, out.size // MIN_PER_THREAD, n))
    if parts == 1:
        _kernel(bits, x, out, threshold, scale, 0, n)
        return
    edges = np.linspace(0, n, parts + 1).astype(np.int64)
    jobs = [_pool(parts).submit(_kernel, bits, x, out, threshold, scale, int(a), int(b))
            for a, b in itertools.pairwise(edges)]
    for job in jobs:
        job.result()
