"""``make gpu-check``: the PASCAL3D+ profile's stages on the first CUDA machine, in minutes.

On a generated C3DPO-format fixture of all 12 classes at 224 px (:mod:`benchmarks.rehearsal`,
a few hundred entries) it runs, each stage in its own process as ``dvc.yaml`` spells it:
``prepare``; ``train -r r0`` for a few hundred steps with ``train.amp`` on, then off (the model
the rest uses); ``evaluate -r r0``; recursion r1's ``infer`` (MC dropout at the profile's N_D),
``filter``, ``search``, ``train`` and ``evaluate``; and ``train -r r0`` under ``torchrun
--nproc_per_node 1``. For each it reports items per second and the peak device memory torch
allocated (``torch.cuda.max_memory_allocated``). Then, in this process, the trained r0 model on
one fixed batch on the CPU and on the device: the forward outputs in fp32 (with the TF32 the run
uses, and with TF32 off) against a stated tolerance, the share of pixels whose MC certainty
decision and label agree (the dropout masks come from each device's own generator, so the
agreement is statistical), and an NCCL all-reduce in a one-rank group (``torchrun`` with one
process forms no group, :func:`pipeline.runtime.distributed.init`). With ``reports/bench/
cost.json`` present, each stage's measured rate is printed beside the cost model's projection.

It writes ``reports/bench/gpu.json`` and prints the table. Without CUDA it exits 2 with one line;
``--device cpu`` runs the same logic here (``make test`` does, at a tiny size).

The GPU machine may lack the venv: run ``python3 -m benchmarks.gpu_check`` with whatever Python
holds torch there. Pure-Python packages it lacks (``ijson``, ``PyYAML``) are installed from
``.gpu-wheels/`` (git-ignored; ``make gpu-wheels`` downloads them for that Python) into a
temporary folder, never into that Python.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Any

from benchmarks.settings import REPORTS, ROOT

WHEELS = ROOT / ".gpu-wheels"
NEEDED = {"ijson": "ijson", "yaml": "PyYAML"}  # import name -> distribution
# CUDA against CPU on one batch: max |cuda - cpu| over max |cpu|, per output.
TOLERANCE_FP32 = 1e-4  # TF32 off: the same arithmetic up to summation order
TOLERANCE_TF32 = 2e-2  # torch's default (TF32 convolutions): 10-bit mantissas through ResNet-50
AGREEMENT_GOAL = 0.95  # certainty decisions that agree, CPU against CUDA masks


def full_settings(steps: int) -> dict[str, Any]:
    """The check's keys at the real size: the profile's everything, ``steps`` steps a run."""
    return {"steps": steps, "entries": (288, 72), "extra": {}}


def quick_settings() -> dict[str, Any]:
    """A tiny version for ``make test`` on the CPU: the same stages and code paths."""
    return {"steps": 2, "entries": (24, 6), "extra": {
        "data.image_size": 64, "model.backbone": "compact", "model.lifter_width": 64,
        "model.lifter_layers": 1, "infer.n_dropout": 4, "infer.batch_size": 4,
        "search.n_candidates": 2, "search.n_rounds": 1, "train.batch_size": 4,
        "evaluate.batch_size": 8}}


def _importable(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ImportError:
        return False


def missing_packages() -> list[str]:
    """Distributions of :data:`NEEDED` this Python cannot import."""
    return [dist for name, dist in NEEDED.items() if not _importable(name)]


def install_wheels(target: Path, wheels: Path = WHEELS) -> Path | None:
    """Unpack the missing :data:`NEEDED` packages' wheels from ``wheels`` into ``target`` (None:
    none missing); the folder is then put on ``sys.path`` and the stages' ``PYTHONPATH``. A wheel
    is a zip of the installed files, so no pip is needed; a compiled wheel for another Python
    leaves both packages on their pure-Python code, which they fall back to."""
    missing = missing_packages()
    if not missing:
        return None
    found = {}
    for dist in missing:
        stem = dist.lower().replace("-", "_")
        matches = sorted(w for w in wheels.glob("*.whl") if w.name.lower().startswith(f"{stem}-"))
        if matches:
            found[dist] = matches[-1]
    if len(found) < len(missing):
        absent = ", ".join(d for d in missing if d not in found)
        raise SystemExit(f"gpu-check: this Python lacks {absent} and {wheels} holds no wheel of "
                         "it: run `make gpu-wheels` on a machine with the network first")
    target.mkdir(parents=True, exist_ok=True)
    for wheel in found.values():
        with zipfile.ZipFile(wheel) as archive:
            archive.extractall(target)
    sys.path.insert(0, str(target))
    return target


def _replace_arg(args: list[str], option: str, value: str) -> list[str]:
    out = list(args)
    out[out.index(option) + 1] = value
    return out


def _relative(a: Any, b: Any) -> float:
    """max |a - b| / max |a| of two tensors (0 for two zero tensors)."""
    scale = float(a.abs().max())
    diff = float((a - b).abs().max())
    return diff / scale if scale > 0 else diff


def parity(cfg: Any, work: Path, device: str, batch: int = 4) -> dict[str, Any]:
    """The r0 model on one fixed batch on the CPU and on ``device``: forward outputs (TF32 as
    torch defaults, then off) and the MC certainty and labels of :func:`mc_predict`."""
    import torch

    from pipeline.data.prepared import class_masks, load_prepared
    from pipeline.nets import build_model
    from pipeline.nets.checkpoint import load_checkpoint
    from pipeline.nets.inference import image_tensor
    from pipeline.pseudo.inference import mc_predict
    from pph.build import build_model_args
    from pph.data import build_hulls

    hulls = build_hulls(cfg.data)
    data = load_prepared(work / "data/prepared/train.parquet", hulls)
    model_args = build_model_args(cfg, hulls)
    state = load_checkpoint(work / "models/r0/model.pt", model_args)["model"]
    nets = {}
    for where in ("cpu", device):
        net = build_model(model_args)
        net.load_state_dict(state)
        nets[where] = net.to(where).eval()
    all_masks = class_masks(data, hulls)
    images, masks = data.images[:batch], all_masks[:batch]
    out: dict[str, Any] = {"batch": len(images)}
    flags = (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32)
    try:
        for label, tf32 in (("default", None), ("fp32", False)):
            if tf32 is not None:
                torch.backends.cuda.matmul.allow_tf32 = tf32
                torch.backends.cudnn.allow_tf32 = tf32
            with torch.no_grad():
                res = {where: nets[where](image_tensor(images, torch.device(where)),
                                          torch.from_numpy(masks).to(where))
                       for where in ("cpu", device)}
            out[label] = {
                name: _relative(getattr(res["cpu"], name).float(),
                                getattr(res[device], name).float().cpu())
                for name in ("keypoints_2d", "keypoints_3d", "segmentation_logits")}
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = flags
    out["tolerance_default"], out["tolerance_fp32"] = TOLERANCE_TF32, TOLERANCE_FP32
    out["default_within"] = bool(max(out["default"].values()) <= TOLERANCE_TF32)
    out["fp32_within"] = bool(max(out["fp32"].values()) <= TOLERANCE_FP32)
    mc_images, mc_masks = data.images[:cfg.infer.batch_size], all_masks[:cfg.infer.batch_size]
    mc = {where: mc_predict(nets[where], mc_images, mc_masks, cfg.infer.n_dropout,
                            cfg.infer.alpha, cfg.infer.batch_size, where, False, 0)
          for where in ("cpu", device)}
    out["certainty_agreement"] = float((mc["cpu"].certain == mc[device].certain).mean())
    out["label_agreement"] = float((mc["cpu"].labels == mc[device].labels).mean())
    out["certain_share"] = {w: float(mc[w].certain.mean()) for w in ("cpu", device)}
    out["agreement_goal"] = AGREEMENT_GOAL
    out["agreement_met"] = bool(out["certainty_agreement"] >= AGREEMENT_GOAL)
    return out


def nccl_probe() -> dict[str, Any]:
    """An all-reduce in a one-rank NCCL group on the current device (skipped without NCCL)."""
    import torch
    import torch.distributed as dist

    if not (dist.is_available() and dist.is_nccl_available()):
        return {"ran": False, "why": "torch.distributed has no NCCL"}
    os.environ.setdefault("MASTER_ADDR", "127.0.0.1")
    os.environ.setdefault("MASTER_PORT", "29517")
    start = time.perf_counter()
    dist.init_process_group("nccl", rank=0, world_size=1)
    try:
        value = torch.ones(1 << 20, device="cuda")
        dist.all_reduce(value)
        torch.cuda.synchronize()
        ok = bool(value.eq(1).all())
    finally:
        dist.destroy_process_group()
    return {"ran": True, "ok": ok, "seconds": time.perf_counter() - start,
            "nccl_version": ".".join(map(str, torch.cuda.nccl.version()))}


def run(device: str, quick: bool, steps: int, work: Path, wheels: Path = WHEELS,
        log=print) -> dict[str, Any]:
    """Every stage on ``device`` in ``work``; returns the record of :func:`main`'s JSON."""
    settings = quick_settings() if quick else full_settings(steps)
    extra_path = install_wheels(work / "site", wheels)  # before anything imports yaml or ijson
    import torch

    from benchmarks import rehearsal
    from benchmarks.cost import stage_items
    from pph.config import load_config

    env = rehearsal.with_path(os.environ, *([extra_path] if extra_path else []))
    n_train, n_val = settings["entries"]
    fixture = rehearsal.write_fixture(work / "fixture", n_train, n_val)
    commands = rehearsal.stage_commands()
    keys = rehearsal.rehearsal_overrides(fixture, settings["steps"], device, settings["extra"])
    params = rehearsal.write_params(work / "params", "pascal3d", keys)
    params_amp = rehearsal.write_params(work / "params-amp", "pascal3d",
                                        keys | {"train.amp": True})
    cfg = load_config(params)
    plan = [("prepare", "prepare", commands["prepare"], params),
            ("train_r0 amp", "train_r0", commands["train_r0"], params_amp),
            ("train_r0", "train_r0", commands["train_r0"], params),
            *((s, s, commands[s], params) for s in ("evaluate_r0", *rehearsal.RECURSION))]
    rows, counts = [], None
    for label, stage, args, stage_params in plan:
        shutil.rmtree(work / ".pph-resume", ignore_errors=True)  # each run from its start
        run_ = rehearsal.run_stage(stage, args, stage_params, work, env=env)
        if stage == "prepare":
            counts = rehearsal.count_samples(work / "data/prepared")
        views = settings["steps"] * cfg.train.batch_size
        items, _ = stage_items(stage, counts, views, views)
        rows.append({"stage": label, "items": items, "seconds": run_.run_s,
                     "items_per_s": items / run_.run_s if run_.run_s > 0 else None,
                     "peak_device_bytes": run_.peak_cuda_bytes,
                     "peak_rss_bytes": run_.peak_rss_bytes})
        log(f"  {label}: {items} items in {run_.run_s:.1f} s")
    ddp_args = _replace_arg(_replace_arg(commands["train_r0"], "--out", "models/ddp/model.pt"),
                            "--curve", "reports/ddp/train_log.csv")
    start = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone",
                          "--nproc_per_node", "1", "-m", "pph", *ddp_args, "--params",
                          str(params)], cwd=work, env=rehearsal.with_path(env, ROOT),
                         capture_output=True, text=True)
    torchrun = {"returncode": res.returncode, "seconds": time.perf_counter() - start,
                "model_written": (work / "models/ddp/model.pt").is_file(),
                "log_tail": (res.stdout + res.stderr).strip().splitlines()[-3:]}
    log(f"  torchrun --nproc_per_node 1 train: exit {res.returncode}")
    record: dict[str, Any] = {
        "device": device, "quick": quick, "steps": settings["steps"], "counts": counts,
        "stages": rows, "torchrun": torchrun, "parity": parity(cfg, work, device),
        "nccl": nccl_probe() if device.startswith("cuda") else {"ran": False, "why": "CPU"},
        "gpu_name": torch.cuda.get_device_name() if device.startswith("cuda") else None,
        "torch": torch.__version__, "python": sys.version.split()[0],
    }
    return record


def with_projection(record: dict[str, Any], cost_json: Path) -> dict[str, Any]:
    """Each stage's projected items per second from the cost model, where it has the stage."""
    if not cost_json.is_file():
        return record
    stages = json.loads(cost_json.read_text()).get("stages", {})
    for row in record["stages"]:
        name = row["stage"].split()[0]
        cost = stages.get(name)
        if cost and cost["projected_seconds"] > cost["fixed_seconds"]:
            row["projected_items_per_s"] = cost["items"] / (
                cost["projected_seconds"] - max(0.0, cost["fixed_seconds"]))
    return record


def show(record: dict[str, Any]) -> None:
    """Print the per-stage table, then the parity and NCCL lines."""
    print(f"gpu-check on {record['gpu_name'] or record['device']} (torch {record['torch']}, "
          f"{record['steps']} steps a training run)")
    print(f"{'stage':<14}{'items':>7}{'seconds':>9}{'items/s':>10}{'projected':>11}"
          f"{'peak device':>13}")
    for r in record["stages"]:
        peak = r["peak_device_bytes"]
        device = "-" if peak is None else f"{peak / 2**20:.0f} MiB"
        projected = r.get("projected_items_per_s")
        print(f"{r['stage']:<14}{r['items']:>7}{r['seconds']:>9.1f}{r['items_per_s'] or 0:>10.1f}"
              f"{'-' if projected is None else f'{projected:.1f}':>11}{device:>13}")
    t = record["torchrun"]
    print(f"torchrun --nproc_per_node 1 train: exit {t['returncode']}, {t['seconds']:.0f} s, "
          f"model written: {t['model_written']}")
    p = record["parity"]
    print("CPU against device, max |diff| / max |cpu|: default " + ", ".join(
        f"{k} {v:.1e}" for k, v in p["default"].items()) + f" (tolerance {p['tolerance_default']:g}"
        f": {p['default_within']}); TF32 off " + ", ".join(
        f"{k} {v:.1e}" for k, v in p["fp32"].items()) + f" (tolerance {p['tolerance_fp32']:g}: "
        f"{p['fp32_within']})")
    print(f"MC certainty decisions that agree: {p['certainty_agreement']:.1%} (goal >= "
          f"{p['agreement_goal']:.0%}: {p['agreement_met']}), labels {p['label_agreement']:.1%}")
    n = record["nccl"]
    print("NCCL all-reduce: " + (f"ok {n['ok']}, NCCL {n['nccl_version']}" if n["ran"]
                                 else f"not run ({n['why']})"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda", help="cuda (default) or cpu")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (make test)")
    parser.add_argument("--steps", type=int, default=300, help="steps per training run")
    parser.add_argument("--out", type=Path, default=REPORTS / "gpu.json")
    parser.add_argument("--wheels", type=Path, default=WHEELS,
                        help="wheels of the pure-Python packages this Python may lack")
    args = parser.parse_args(argv)
    import torch

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"gpu-check: no CUDA device here (torch {torch.__version__}: "
              "torch.cuda.is_available() is False); run it on a GPU machine "
              "(--device cpu runs its logic on the CPU)", file=sys.stderr)
        return 2
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="pph-gpu-check-") as tmp:
        record = run(args.device, args.quick, args.steps, Path(tmp), args.wheels)
    record["wall_s"] = time.perf_counter() - start
    record = with_projection(record, REPORTS / "cost.json")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    show(record)
    print(f"wrote {args.out} ({record['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
