"""Pinned CPU numerics (``pipeline.runtime.numerics``): what the pin costs, and that it holds.

Runs the real ``train`` stage (``python -m pph train -r r0``) on a small prepared set
with the committed ``params.yaml``'s model and batch (``HEAD:params.yaml``, not the
workspace's; image size, steps and sample counts are this benchmark's own), in subprocesses:

* **cost**: seconds per training step, pinned (``PPH_NUMERICS=avx2``, the default) and lifted
  (``PPH_NUMERICS=native``), interleaved repeats; a step's time is the difference between a
  run of ``LONG`` and of ``SHORT`` steps over their difference, so start-up does not count.
* **bytes**: the SHA-256 of the trained checkpoint when the stage runs pinned, lifted, lifted
  with each of torch's capabilities this CPU offers, and pinned with a shell that asks for
  other kernels (the pin must win), and of an MC-dropout ``infer`` run of the pinned model (a
  capability above the CPU's is listed as not run: forced, it dies of an illegal instruction);
  with ``--emulate CPU[,CPU...]`` (``qemu-x86_64 -cpu CPU``, e.g. ``Haswell-v4`` (Intel) or
  ``EPYC-Rome`` (AMD): CPUs without AVX-512) both also pinned on each emulated CPU.

Run as ``python -m benchmarks.bench_numerics [--quick] [--repeats N] [--emulate CPU]``;
writes ``reports/bench/numerics.json``.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.settings import ROOT, bench_main, committed_params, cpu_name, timed_run
from pipeline.runtime.numerics import AVX2_ENV

DATA_SETS = (
    "data.n_train_per_category=16",
    "data.n_test_per_category=2",
    "data.labeled_fraction=0.5",
)
SHORT, LONG = 2, 12  # training steps of the two timed runs
SETTINGS = Path("settings") / "params.yaml"  # the committed params, under the run's temp dir
DIGEST_SIZE = 32  # image size of the digest runs (small: they also run under an emulator)
CAPABILITIES = ("default", "avx2", "avx512")  # ATEN_CPU_CAPABILITY values torch knows


def _cli(*args: str, params: Path, sets: tuple[str, ...]) -> list[str]:
    argv = [sys.executable, "-m", "pph", *args, "--params", str(params)]
    for s in sets:
        argv += ["--set", s]
    return argv


def stage_env(mode: str, extra: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a stage subprocess in numerics ``mode`` (plus ``extra``)."""
    # without the pin this (pinned) process put in its own environment: the child decides
    env = {k: v for k, v in os.environ.items() if k != "PPH_NUMERICS" and k not in AVX2_ENV}
    env.update({"PPH_NUMERICS": mode, "PYTHONPATH": str(ROOT), **(extra or {})})
    return env


def prepare(tmp: Path, params: Path, image_size: int) -> Path:
    sets = (*DATA_SETS, f"data.image_size={image_size}")
    tmp.mkdir(parents=True, exist_ok=True)
    subprocess.run(
        _cli("prepare", "--out", str(tmp / "prepared"), params=params, sets=sets),
        cwd=tmp,
        env=stage_env("avx2"),
        check=True,
        capture_output=True,
    )
    return tmp / "prepared" / "train.parquet"


def train(
    tmp: Path,
    data: Path,
    tag: str,
    steps: int,
    image_size: int,
    batch: int | None,
    env: dict[str, str],
    wrapper: tuple[str, ...] = (),
    params: Path | None = None,
) -> tuple[float, str]:
    """Seconds and checkpoint SHA-256 of one ``train -r r0`` run of ``steps`` steps, on
    ``params`` (default: the committed params.yaml)."""
    sets = (
        *DATA_SETS,
        f"data.image_size={image_size}",
        "train.epochs=1",
        f"train.steps_per_epoch={steps}",
    )
    if batch is not None:
        sets += (f"train.batch_size={batch}",)
    out = tmp / tag / "model.pt"
    shutil.rmtree(tmp / ".pph-resume", ignore_errors=True)
    args = ("--data", str(data), "--out", str(out), "--curve", str(tmp / tag / "log.csv"))
    seconds = _stage(tmp, tag, ("train", "-r", "r0", *args), sets, env, wrapper, params)
    return seconds, hashlib.sha256(out.read_bytes()).hexdigest()


def _stage(
    tmp: Path,
    tag: str,
    args: tuple[str, ...],
    sets: tuple[str, ...],
    env: dict[str, str],
    wrapper: tuple[str, ...],
    params: Path | None = None,
) -> float:
    """Run ``pph <args> --no-progress`` on ``params`` (default: the committed params) with
    ``sets``; its seconds."""
    params = tmp / SETTINGS if params is None else params
    cmd = [*wrapper, *_cli(*args, "--no-progress", params=params, sets=sets)]
    return timed_run(cmd, tmp, env, f"bench_numerics: {tag}")


def infer(
    tmp: Path, data: Path, model: Path, tag: str, env: dict[str, str], wrapper: tuple[str, ...] = ()
) -> str:
    """SHA-256 over the files of one ``infer -r r1`` run (8 dropout passes) of ``model``, on
    the images ``data`` holds (their size: :data:`DIGEST_SIZE`)."""
    out = tmp / tag / "mc"
    sets = (*DATA_SETS, f"data.image_size={DIGEST_SIZE}", "infer.n_dropout=8")
    args = ("infer", "-r", "r1", "--model", str(model), "--data", str(data), "--out", str(out))
    _stage(tmp, tag, args, sets, env, wrapper)
    digest = hashlib.sha256()
    for f in sorted(p for p in out.rglob("*") if p.is_file()):
        digest.update(f.relative_to(out).as_posix().encode() + f.read_bytes())
    return digest.hexdigest()


def step_seconds(
    tmp: Path,
    data: Path,
    envs: dict[str, dict[str, str]],
    repeats: int,
    params: dict[str, Path] | None = None,
) -> dict[str, list[float]]:
    """Seconds per training step (64 px, the committed batch) of the train stage run in each of
    ``envs``, interleaved ``repeats`` times: ``(t(LONG) - t(SHORT)) / (LONG - SHORT)``, so the
    stage's start-up does not count. ``params`` names another params file for some of them (a
    reference commit's code reads its own)."""
    per_step: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(repeats):
        for name, env in envs.items():
            own = (params or {}).get(name)
            short, _ = train(tmp, data, f"t-{name}", SHORT, 64, None, env, params=own)
            long_, _ = train(tmp, data, f"t-{name}", LONG, 64, None, env, params=own)
            per_step[name].append((long_ - short) / (LONG - SHORT))
    return per_step


def cost(tmp: Path, data: Path, repeats: int) -> dict:
    envs = {mode: stage_env(mode) for mode in ("avx2", "native")}
    per_step = step_seconds(tmp, data, envs, repeats)
    med = {m: statistics.median(v) for m, v in per_step.items()}
    return {
        "seconds_per_step": per_step,
        "median_seconds_per_step": med,
        "slowdown": med["avx2"] / med["native"],
    }


def native_capability() -> str:
    """The ATen capability torch picks for this CPU when nothing caps it (``AVX2``, ...)."""
    return subprocess.run(
        [sys.executable, "-c", "import torch; print(torch.backends.cpu.get_cpu_capability())"],
        env=stage_env("native"),
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()


def runnable_capabilities(native: str) -> tuple[str, ...]:
    """The :data:`CAPABILITIES` up to ``native``: torch runs a forced capability the CPU lacks
    (``ATEN_CPU_CAPABILITY=avx512`` on an AVX2-only CPU) and dies of an illegal instruction."""
    names = [c.lower() for c in CAPABILITIES]
    if native.lower() not in names:  # a name this list does not know: force none
        return ()
    return CAPABILITIES[: names.index(native.lower()) + 1]


def digests(tmp: Path, data: Path, emulate: str | None, native: str) -> dict[str, str | None]:
    """Checkpoint hash of a 2-step run (small images, batch 4) in each setting; None for a
    forced capability above the CPU's ``native`` one (not run)."""

    def run(tag: str, mode: str, extra: dict[str, str] | None = None, wrapper=()) -> str:
        return train(tmp, data, tag, 2, DIGEST_SIZE, 4, stage_env(mode, extra), wrapper)[1]

    out = {"pinned": run("pinned", "avx2")}
    model = tmp / "pinned" / "model.pt"
    out["infer, pinned"] = infer(tmp, data, model, "infer-pinned", stage_env("avx2"))
    out["native"] = run("native", "native")
    runnable = runnable_capabilities(native)
    for cap in CAPABILITIES:
        out[f"native, ATEN_CPU_CAPABILITY={cap}"] = (
            run(f"cap-{cap}", "native", {"ATEN_CPU_CAPABILITY": cap}) if cap in runnable else None
        )
    shell = {"ATEN_CPU_CAPABILITY": "avx512", "MKL_CBWR": "AUTO", "ONEDNN_MAX_CPU_ISA": "ALL"}
    out["pinned, shell asks for AVX-512"] = run("pinned-shell", "avx2", shell)
    qemu = shutil.which("qemu-x86_64")
    if emulate and qemu is None:
        raise SystemExit("bench_numerics: --emulate needs qemu-x86_64 (apt-get install qemu-user)")
    for cpu in filter(None, (emulate or "").split(",")):
        out[f"pinned, emulated {cpu}"] = run(f"emulated-{cpu}", "avx2", wrapper=(qemu, "-cpu", cpu))
        out[f"infer, pinned, emulated {cpu}"] = infer(
            tmp, data, model, f"infer-emulated-{cpu}", stage_env("avx2"), (qemu, "-cpu", cpu)
        )
        out[f"native, emulated {cpu}"] = run(
            f"emulated-native-{cpu}", "native", wrapper=(qemu, "-cpu", cpu)
        )
    return out


def run(quick: bool = False, repeats: int = 3, emulate: str | None = None) -> dict:
    """Checkpoint digests in every setting, then the per-step cost (1 repeat when ``quick``)."""
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        params, source = committed_params((tmp / SETTINGS).parent)
        small = prepare(tmp / "s32", params, DIGEST_SIZE)
        native = native_capability()
        hashes = digests(tmp, small, emulate, native)
        data = prepare(tmp / "s64", params, 64)
        timing = cost(tmp, data, 1 if quick else repeats)
    return {
        "benchmark": "numerics",
        "settings": {"params": source, "steps": [SHORT, LONG], "data": list(DATA_SETS)},
        "cpu": cpu_name(),
        "torch_native_capability": native,
        "digests": hashes,
        "pinned_matches": sorted(k for k, v in hashes.items() if v == hashes["pinned"]),
        "infer_pinned_matches": sorted(
            k for k, v in hashes.items() if v == hashes["infer, pinned"]
        ),
        **timing,
    }


def show(result: dict) -> None:
    """Print the digests beside the pinned one and the per-step times."""
    hashes = result["digests"]
    print(f"  CPU: {result['cpu']} (torch native capability {result['torch_native_capability']})")
    for key, value in hashes.items():
        if value is None:
            print(f"  {key:42s} not run: the CPU lacks it")
            continue
        same = "= pinned" if value in (hashes["pinned"], hashes["infer, pinned"]) else ""
        print(f"  {key:42s} {value[:16]} {same}")
    med = result["median_seconds_per_step"]
    print(
        f"  train step: pinned {med['avx2'] * 1e3:.1f} ms, native {med['native'] * 1e3:.1f} ms"
        f" ({result['slowdown']:.2f}x)"
    )


def _options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--emulate", metavar="CPU", help="also run under qemu -cpu CPU (comma-separated list)"
    )


def main(argv: list[str] | None = None) -> None:
    bench_main(argv, __doc__, run, show, "numerics", "one timing repeat", _options)


if __name__ == "__main__":
    main()
