"""What a benchmark measures: the committed settings, and the machine it ran on.

A benchmark must measure the setting it names whatever the workspace holds (``dvc exp run``
rewrites the workspace's ``params.yaml`` with its own values), so the settings come from
``params.yaml`` as committed at ``HEAD``; each benchmark records them and the machine in its
JSON.
"""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class SkipBenchmark(SystemExit):
    """A benchmark that cannot run here yet; its message says in one line what to run first."""


def committed_params(dest_dir: Path) -> tuple[Path, str]:
    """Write ``params.yaml`` as committed at ``HEAD`` into ``dest_dir``; return it and its source.

    Outside a git checkout (an unpacked release) the workspace's file is used, and the source
    says so.
    """
    res = subprocess.run(
        ["git", "show", "HEAD:params.yaml"], cwd=ROOT, capture_output=True, text=True
    )
    rev = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    )
    dest_dir.mkdir(parents=True, exist_ok=True)
    path = dest_dir / "params.yaml"
    if res.returncode == 0 and rev.returncode == 0:
        path.write_text(res.stdout)
        return path, f"git {rev.stdout.strip()}:params.yaml"
    path.write_text((ROOT / "params.yaml").read_text())
    return path, "workspace params.yaml (no git checkout)"


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def environment() -> dict:
    """Library versions, the CPU and the numerics mode of this process, for a benchmark's JSON."""
    import cv2
    import numba
    import numpy as np
    import scipy
    import torch

    return {
        "versions": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "numba": numba.__version__,
            "opencv": cv2.__version__,
            "torch": torch.__version__,
        },
        "machine": cpu_name(),
        "numerics": os.environ.get("PPH_NUMERICS", "avx2"),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
    }
