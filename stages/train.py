"""``pph train -r rK``: train recursion K's model.

r0 trains on labeled samples only; rK (K > 0) starts from the previous recursion's model and
trains on labeled samples plus the unlabeled ones with recursion K's pseudo-labels
(``--labels``) and 2D pseudo-targets (``--targets``). Every epoch writes a resume checkpoint
under ``.pph-resume/`` (outside DVC's outputs, keyed by config and input digests), so a killed
run continues where it stopped and ends with the same weights as an uninterrupted one.

Under ``torchrun --nproc_per_node N -m pph train ...`` (one or several nodes) the same command
trains data-parallel (:mod:`pipeline.runtime.distributed`): every rank reads the inputs, rank 0
alone writes the resume checkpoint, the curve and the model, and barriers keep the other ranks from
running ahead of those writes or exiting before the model exists.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
from pathlib import Path
from typing import Annotated

import numpy as np
import torch
import typer

from pipeline.data.prepared import load_prepared
from pipeline.errors import DataError
from pipeline.nets import build_model
from pipeline.runtime import distributed
from pipeline.runtime.atomic import write_text
from pipeline.train.checkpoint import load_checkpoint, save_checkpoint
from pipeline.train.engine import make_optimizer, train
from pipeline.train.trainset import concat, labeled_trainset, unlabeled_trainset
from pph.build import build_model_args, build_train_args, set_threads
from pph.config import as_dict
from pph.data import build_hulls
from pph.options import ParamsOpt, RecursionOpt, SetOpt, config_from, user_errors

RESUME_DIR = Path(".pph-resume")


def _digest(paths: list[Path]) -> str:
    h = hashlib.sha256()
    for p in paths:
        files = sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else [p]
        for f in files:
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def write_curve(path: Path, logs: list[dict]) -> None:
    buf = io.StringIO()
    keys = sorted({k for row in logs for k in row}, key=lambda k: (k != "epoch", k))
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    for row in logs:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    write_text(path, buf.getvalue())


@user_errors
def command(
    recursion: RecursionOpt = "r0",
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    data: Annotated[Path, typer.Option(help="prepared train Parquet")] = ...,
    init: Annotated[Path | None, typer.Option(help="previous recursion's model (r > 0)")] = None,
    labels: Annotated[Path | None, typer.Option(help="filtered pseudo-labels dir (r > 0)")] = None,
    targets: Annotated[Path | None, typer.Option(help="searched 2D targets dir (r > 0)")] = None,
    out: Annotated[Path, typer.Option(help="model checkpoint")] = ...,
    curve: Annotated[Path, typer.Option(help="training curve CSV")] = ...,
    progress: Annotated[bool, typer.Option(help="progress bars")] = True,
) -> None:
    """Train one recursion's model and write its checkpoint and training curve."""
    env = distributed.from_env()
    try:
        _train(env, recursion, params, set_, data, init, labels, targets, out, curve, progress)
    finally:
        distributed.shutdown()


def _train(env: distributed.DistEnv, recursion: str, params: Path, set_: list[str] | None,
           data: Path, init: Path | None, labels: Path | None, targets: Path | None, out: Path,
           curve: Path, progress: bool) -> None:
    cfg = config_from(params, set_)
    set_threads(cfg)
    hulls = build_hulls(cfg.data)
    prepared = load_prepared(data, hulls)
    trainset = labeled_trainset(prepared, hulls)
    if len(trainset) == 0:
        raise DataError(f"{data}: no labeled sample (data.labeled_fraction too small?)")
    n_labeled = np.bincount(
        prepared.category_index[prepared.is_labeled], minlength=len(hulls.category_names)
    )
    if not n_labeled.all():  # its keypoints and segmentation classes would never be taught
        cat = hulls.category_names[int(np.argmin(n_labeled))]
        raise DataError(
            f"{data}: field is_labeled: category {cat} has no labeled sample; "
            "expected at least one per category of the hull set"
        )
    inputs = [data]
    if recursion != "r0":
        if labels is None or targets is None:
            raise DataError(f"train -r {recursion}: --labels and --targets are required for r > 0")
        from pipeline.pseudo.io import read_pseudo_for_training

        unl = prepared.subset(~prepared.is_labeled)
        targets_px, pseudo = read_pseudo_for_training(labels, targets, unl, hulls)
        trainset = concat(trainset, unlabeled_trainset(prepared, hulls, targets_px, pseudo))
        inputs += [labels, targets]
    model_args = build_model_args(cfg, hulls)
    train_args = build_train_args(cfg, recursion)
    if env.distributed:
        train_args = dataclasses.replace(
            train_args, device=distributed.device_for(train_args.device, env)
        )
        if train_args.batch_size % env.world_size:
            raise DataError(
                f"train.batch_size {train_args.batch_size} is the global batch; it must be a "
                f"multiple of WORLD_SIZE={env.world_size}"
            )
        distributed.init(env, train_args.device)
    main = env.is_main
    torch.manual_seed(cfg.train.seed)
    model = build_model(model_args)
    if init is not None and not cfg.train.fresh_start_each_recursion:
        ckpt = load_checkpoint(init, model_args)
        model.load_state_dict(ckpt["model"])
        inputs.append(init)
    model.to(train_args.device)
    optimizer = make_optimizer(model, train_args)

    config = as_dict(cfg)
    fingerprint = hashlib.sha256(
        json.dumps(
            {"config": config, "recursion": recursion, "inputs": _digest(inputs),
             "world_size": env.world_size},
            sort_keys=True,
        ).encode()
    ).hexdigest()
    resume_path = RESUME_DIR / f"{recursion}.pt"
    start, logs = 0, []
    if resume_path.is_file():
        try:
            state = load_checkpoint(resume_path, model_args)
        except DataError:
            state = None
        if state is not None and state.get("fingerprint") == fingerprint:
            model.load_state_dict(state["model"])
            optimizer.load_state_dict(state["optimizer"])
            start, logs = int(state["epoch"]), list(state["logs"])
            if main:
                typer.echo(f"resuming {recursion} after epoch {start}")
    distributed.barrier()  # every rank has read the resume state before rank 0 rewrites it

    def on_epoch_end(epoch: int, log: dict) -> None:
        logs.append(log)
        if main:
            save_checkpoint(
                resume_path,
                {
                    "fingerprint": fingerprint,
                    "model_args": as_dict(model_args),
                    "epoch": epoch + 1,
                    "logs": logs,
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                },
            )
            write_curve(curve, logs)
        distributed.barrier()

    n_lab = int(trainset.is_labeled.sum())
    if main:
        ranks = f" x {env.world_size} ranks" if env.distributed else ""
        typer.echo(
            f"train {recursion}: {n_lab} labeled + {len(trainset) - n_lab} unlabeled samples, "
            f"{train_args.epochs} epochs on {train_args.device}{ranks}"
        )
    train(
        model,
        trainset,
        train_args,
        optimizer,
        start_epoch=start,
        on_epoch_end=on_epoch_end,
        progress=progress,
    )
    if main:
        write_curve(curve, logs)
        save_checkpoint(
            out,
            {
                "model_args": as_dict(model_args),
                "config": config,
                "recursion": recursion,
                "epochs": train_args.epochs,
                "model": {k: v.cpu() for k, v in model.state_dict().items()},
            },
        )
        resume_path.unlink(missing_ok=True)
    distributed.barrier()  # no rank exits before the model is written
    if main:
        last = logs[-1] if logs else {}
        typer.echo(f"wrote {out} (final loss_total {last.get('loss_total', float('nan')):.4f})")
