"""Pinned CPU numerics: the same params give the same bytes on any x86-64 machine with AVX2.

torch, MKL, oneDNN, numpy, OpenBLAS, OpenCV and numba each pick their float kernels for the CPU
they find (AVX-512 here, AVX2 there), and kernels of different vector widths sum in different
orders, so a run's weights and metrics differ in the last bits between machines and those bits
grow through training. :func:`pin_cpu_numerics` caps every one of them at AVX2 through the
switch each library documents, before any of them is loaded, and puts MKL on its code paths
that do not depend on the CPU vendor (``MKL_CBWR=COMPATIBLE``; its square root still does, so
the model takes roots from :mod:`pipeline.ops.portable`); the thread count of torch's pool is
the stage's ``train.num_threads`` (its reductions split work by thread count).

Every ``python -m pph`` command calls it first. ``PPH_NUMERICS=native`` lifts the pin
(each library's fastest kernels for this machine; results are then only reproducible on this
machine). Measured cost and the check that each switch takes effect: ``docs/numerics.md``.
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import Collection, MutableMapping
from pathlib import Path

MODE_VAR = "PPH_NUMERICS"
MODES = ("avx2", "native")

# OpenCV's dispatch groups above AVX2, each with the Linux CPU flag without which a CPU cannot
# have it. OpenCV prints a warning at start-up for each group it is told to disable that the CPU
# lacks (every stage's log, on e.g. an AMD EPYC without AVX_VNNI), so only those the CPU may
# have are listed; a group the CPU lacks runs nowhere, listed or not.
OPENCV_ABOVE_AVX2 = (
    ("AVX512-SKX", "avx512f"),
    ("AVX512-CLX", "avx512_vnni"),
    ("AVX_VNNI", "avx_vnni"),
)


def cpu_flags(cpuinfo: str | Path = "/proc/cpuinfo") -> frozenset[str] | None:
    """The CPU's feature flags as Linux's ``/proc/cpuinfo`` lists them (the first processor's);
    None where it cannot be read or lists none (another OS).

    Reads up to the first ``flags`` line only: every stage process calls this at start-up, and
    the kernel builds the file per processor as it is read (on a many-core machine the whole
    file costs far more than its first block)."""
    try:
        with open(cpuinfo, encoding="utf-8", errors="replace") as lines:
            for line in lines:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split()) or None
    except OSError:
        return None
    return None


def opencv_disable(flags: Collection[str] | None) -> str:
    """``OPENCV_CPU_DISABLE``: OpenCV's groups above AVX2 that a CPU with ``flags`` may have
    (all of them when the flags are unknown)."""
    return ",".join(name for name, flag in OPENCV_ABOVE_AVX2 if flags is None or flag in flags)


# Each switch, with the library it steers (the value is what an AVX2-only machine picks itself).
AVX2_ENV: dict[str, str] = {
    "ATEN_CPU_CAPABILITY": "avx2",  # torch's own vectorised kernels (ATen dispatch)
    "MKL_CBWR": "COMPATIBLE",  # MKL (BLAS, LAPACK, VML): code paths independent of the CPU vendor
    "MKL_ENABLE_INSTRUCTIONS": "AVX2",  # MKL's instruction-set cap (CBWR implies it)
    "ONEDNN_MAX_CPU_ISA": "AVX2",  # oneDNN (torch's convolutions): JIT code up to AVX2
    "NPY_DISABLE_CPU_FEATURES": "X86_V4,AVX512_ICL,AVX512_SPR",  # numpy's SIMD dispatch
    "OPENBLAS_CORETYPE": "Haswell",  # numpy's BLAS: the AVX2 kernels of OpenBLAS
    "OPENCV_CPU_DISABLE": opencv_disable(cpu_flags()),  # OpenCV's dispatched kernels
    "NUMBA_CPU_NAME": "haswell",  # numba compiles for AVX2 + FMA, not for the host CPU
    "OPENBLAS_NUM_THREADS": "1",  # numpy's small products: one thread, one summation order
    "NUMBA_NUM_THREADS": "1",  # the numba kernels are single-threaded by design
}

# Libraries that read their switch once, when loaded: pinning after that is too late.
_READ_AT_LOAD = ("torch", "numpy", "cv2", "numba")


def numerics_mode(environ: MutableMapping[str, str] | None = None) -> str:
    """The mode ``PPH_NUMERICS`` asks for: ``"avx2"`` (default) or ``"native"``."""
    env = os.environ if environ is None else environ
    mode = env.get(MODE_VAR, "avx2").strip().lower() or "avx2"
    if mode not in MODES:
        raise ValueError(f"{MODE_VAR}={env[MODE_VAR]!r}: expected one of {', '.join(MODES)}")
    return mode


def pin_cpu_numerics(environ: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """Set the AVX2 switches in ``environ`` (default ``os.environ``) unless the mode is native.

    Values already in the environment are overridden (the pin belongs to the stage, not to the
    shell). Returns the variables set (empty when lifted). Call it before torch, numpy, OpenCV
    or numba is imported; when it changes ``os.environ`` after one of them was, it warns, since
    that library keeps the kernels it chose (pinning again what is pinned is silent).
    """
    env = os.environ if environ is None else environ
    if numerics_mode(env) == "native":
        return {}
    changed = any(env.get(key) != value for key, value in AVX2_ENV.items())
    env.update(AVX2_ENV)
    if environ is None and changed:
        loaded = [name for name in _READ_AT_LOAD if name in sys.modules]
        if loaded:
            warnings.warn(
                f"pin_cpu_numerics: {', '.join(loaded)} already imported; their kernels are "
                "not pinned in this process",
                RuntimeWarning,
                stacklevel=2,
            )
    return dict(AVX2_ENV)

