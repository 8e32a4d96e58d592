"""The CPU-numerics pin (``pipeline.runtime.numerics``): every stage process runs AVX2 kernels.

In-process: the switches and the mode variable. In subprocesses started as the stages are
(``pph.cli`` imported first): torch's dispatch, oneDNN's JIT and numpy's SIMD dispatch
really run at AVX2 even when the shell asks for AVX-512, and ``PPH_NUMERICS=native`` lifts it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.runtime.numerics import (
    AVX2_ENV,
    MODE_VAR,
    cpu_flags,
    numerics_mode,
    opencv_disable,
    pin_cpu_numerics,
)

ROOT = Path(__file__).resolve().parents[1]


CPU_FLAGS = cpu_flags() or frozenset()
needs_avx2 = pytest.mark.skipif("avx2" not in CPU_FLAGS, reason="CPU without AVX2")

PROBE = """
import json, os, sys
sys.argv = ["pph", "hulls"]
import pph.cli  # noqa: F401  (pins, as `python -m pph` does)
import numpy, torch
from numpy._core._multiarray_umath import __cpu_features__ as npf
x = torch.randn(2, 3, 9, 9, requires_grad=True)
torch.nn.functional.conv2d(x, torch.randn(4, 3, 3, 3)).sum().backward()
print(json.dumps({"torch": torch.backends.cpu.get_cpu_capability(),
                  "numpy_x86_v4": bool(npf.get("X86_V4")),
                  "env": {k: os.environ.get(k) for k in %r}}))
"""


def _probe(env_extra: dict[str, str]) -> tuple[dict, str]:
    env = {k: v for k, v in os.environ.items() if k not in AVX2_ENV and k != MODE_VAR}
    env.update({"PYTHONPATH": str(ROOT), "ONEDNN_VERBOSE": "1", **env_extra})
    res = subprocess.run(
        [sys.executable, "-c", PROBE % (list(AVX2_ENV),)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    lines = res.stdout.strip().splitlines()
    return json.loads(lines[-1]), res.stdout


def test_pin_sets_every_switch_and_overrides_the_shell():
    env = {"ATEN_CPU_CAPABILITY": "avx512", "HOME": "/x"}
    applied = pin_cpu_numerics(env)
    assert applied == AVX2_ENV
    assert env["ATEN_CPU_CAPABILITY"] == "avx2" and env["HOME"] == "/x"
    assert all(env[k] == v for k, v in AVX2_ENV.items())


def test_native_lifts_the_pin_and_bad_modes_are_refused():
    env = {MODE_VAR: "native", "ATEN_CPU_CAPABILITY": "avx512"}
    assert pin_cpu_numerics(env) == {}
    assert env["ATEN_CPU_CAPABILITY"] == "avx512"
    assert numerics_mode({}) == "avx2" and numerics_mode({MODE_VAR: " AVX2 "}) == "avx2"
    with pytest.raises(ValueError, match="PPH_NUMERICS='fast': expected one of avx2, native"):
        numerics_mode({MODE_VAR: "fast"})


@needs_avx2
def test_stage_processes_run_avx2_kernels_whatever_the_shell_asks():
    shell = {"ATEN_CPU_CAPABILITY": "avx512", "ONEDNN_MAX_CPU_ISA": "ALL", "MKL_CBWR": "AUTO"}
    info, out = _probe(shell)
    assert info["torch"] == "AVX2"
    assert info["numpy_x86_v4"] is False
    assert info["env"] == AVX2_ENV
    isa = [line for line in out.splitlines() if "onednn_verbose" in line and "isa:" in line]
    assert isa and all("AVX2" in line and "512" not in line for line in isa), isa
    convs = [line for line in out.splitlines() if ",convolution," in line and "exec" in line]
    assert convs and all("avx512" not in line for line in convs)


@needs_avx2
def test_native_mode_keeps_the_machines_own_kernels():
    native, _ = _probe({MODE_VAR: "native"})
    assert native["env"]["ATEN_CPU_CAPABILITY"] is None
    if "avx512f" in CPU_FLAGS and "avx512bw" in CPU_FLAGS:
        assert native["torch"] == "AVX512"


def test_pinning_after_torch_loaded_warns_only_when_it_changes_something(monkeypatch, recwarn):
    import torch  # noqa: F401  (loaded: its kernels are chosen)

    pin_cpu_numerics()  # conftest pinned this process already: nothing changes
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "avx512")
    with pytest.warns(RuntimeWarning, match="already imported"):
        pin_cpu_numerics()
    assert os.environ["ATEN_CPU_CAPABILITY"] == "avx2"


def test_opencv_is_told_to_disable_only_the_groups_the_cpu_may_have(tmp_path):
    zen4 = {"avx2", "avx512f", "avx512bw", "avx512_vnni"}  # AVX-512 VNNI, no AVX_VNNI
    assert opencv_disable(zen4) == "AVX512-SKX,AVX512-CLX"
    assert opencv_disable(zen4 | {"avx_vnni"}) == "AVX512-SKX,AVX512-CLX,AVX_VNNI"
    assert opencv_disable({"avx2", "fma", "avx_vnni"}) == "AVX_VNNI"  # e.g. Alder Lake
    assert opencv_disable({"avx2", "fma"}) == ""
    assert opencv_disable(None) == "AVX512-SKX,AVX512-CLX,AVX_VNNI"  # flags unknown: all
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f\n\nprocessor\t: 1\n")
    assert cpu_flags(info) == {"fpu", "avx2", "avx512f"}
    info.write_text("processor\t: 0\n")
    assert cpu_flags(info) is None and cpu_flags(tmp_path / "missing") is None


@needs_avx2
def test_stage_processes_run_opencv_at_avx2_without_warnings():
    """OpenCV's dispatch stops at AVX2 (every group above it unavailable, marked ``?``) and it
    prints no warning about the groups it was told to disable."""
    code = (
        "import sys; sys.argv = ['pph', 'hulls']; import pph.cli; import cv2; "
        "print(cv2.getCPUFeaturesLine())"
    )
    env = {k: v for k, v in os.environ.items() if k not in AVX2_ENV and k != MODE_VAR}
    res = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env={**env, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert "OPENCV" not in res.stderr, res.stderr
    dispatched = res.stdout.split()
    above = dispatched[dispatched.index("*AVX2") + 1 :]
    assert all(group.endswith("?") for group in above), res.stdout


@pytest.mark.parametrize(
    ("native", "forced"),
    [
        ("AVX512", ("default", "avx2", "avx512")),
        ("AVX2", ("default", "avx2")),  # an AMD EPYC of family 25 model 1 (no AVX-512)
        ("DEFAULT", ("default",)),
        ("ZVECTOR", ()),  # a capability the benchmark does not know: force none
    ],
)
def test_the_numerics_benchmark_forces_only_capabilities_the_cpu_has(native, forced):
    """Forced above the CPU's own (``ATEN_CPU_CAPABILITY=avx512`` on an AVX2-only CPU), torch
    takes it and the stage dies of an illegal instruction (exit -4, seen on such a CPU)."""
    from benchmarks.bench_numerics import runnable_capabilities

    assert runnable_capabilities(native) == forced
