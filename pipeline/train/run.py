"""One recursion's training run, resumable: what ``pph train -r rK`` does, from a notebook too.

:func:`train_recursion` checks the labels, builds the training set and the model (from an
``init`` checkpoint when given), trains (:func:`pipeline.train.engine.train`) and writes the
model checkpoint and the training curve (:func:`write_curve`). After every epoch it saves a
resume checkpoint ``<resume_dir>/<recursion>.pt`` keyed by a fingerprint of the resolved config,
the recursion, the world size and the input files; a run started again under the same key
continues after its last epoch and ends with the weights of an uninterrupted run
(docs/reliability.md, Resume). The resume file goes once the model is written. It is written
on a thread (:class:`BackgroundWriter`) from a copy taken at the epoch's end, so the next epoch
trains meanwhile (about 80 ms of serialising and syncing per epoch); the write is atomic, so a
run killed during it resumes from the epoch before.

Under torchrun every rank calls it (:mod:`pipeline.runtime.distributed`, docs/scaling.md): rank
0 alone writes files and logs; barriers keep the other ranks from running ahead of those writes
or returning before the model exists. The caller shuts the process group down.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import io
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.data.prepared import PreparedData
from pipeline.errors import DataError
from pipeline.hulls import HullSet
from pipeline.nets import ModelArgs, build_model
from pipeline.nets.checkpoint import load_checkpoint, save_checkpoint
from pipeline.runtime import distributed
from pipeline.runtime.atomic import write_text
from pipeline.runtime.fingerprint import fingerprint
from pipeline.train.engine import TrainArgs, make_optimizer, train
from pipeline.train.online import OnlineSearch, OnlineSetup
from pipeline.train.trainset import recursion_trainset

CurveRows = list[dict[str, float]]  # one row per epoch: "epoch", "lr" and the mean loss terms


def write_curve(path: str | Path, rows: CurveRows) -> None:
    """Atomically write the training curve CSV: ``epoch`` first, then the other columns
    sorted; floats with 6 significant digits."""
    buf = io.StringIO()
    columns = sorted({k for row in rows for k in row}, key=lambda k: (k != "epoch", k))
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    write_text(path, buf.getvalue())


class BackgroundWriter:
    """Saves checkpoints on a thread, one at a time, from copies taken when they are handed in.

    :meth:`save` waits for the previous write first; :meth:`wait` joins the last one and raises
    its error, if any (call it before reading, replacing or removing what was written).
    """

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def save(self, path: Path, payload: dict[str, Any]) -> None:
        self.wait()
        snapshot = copy.deepcopy(payload)  # tensors cloned, dicts and lists rebuilt

        def write() -> None:
            try:
                save_checkpoint(path, snapshot)
            except BaseException as exc:  # re-raised by wait(), in the training thread
                self._error = exc

        self._thread = threading.Thread(target=write, name=f"save {path.name}")
        self._thread.start()

    def wait(self) -> None:
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._error is not None:
            error, self._error = self._error, None
            raise error


def _resume_state(path: Path, key: str, model_args: ModelArgs) -> dict[str, Any] | None:
    """The resume checkpoint at ``path`` if it is readable and was written under ``key``."""
    if not path.is_file():
        return None
    try:
        state = load_checkpoint(path, model_args)
    except DataError:
        return None
    return state if state.get("fingerprint") == key else None


def train_recursion(
    prepared: PreparedData,
    hulls: HullSet,
    pseudo: tuple[np.ndarray, np.ndarray] | None,
    model_args: ModelArgs,
    train_args: TrainArgs,
    *,
    recursion: str,
    config: dict[str, Any],
    input_paths: Sequence[Path],
    init: Path | None,
    resume_dir: Path,
    model_path: Path,
    curve_path: Path,
    env: distributed.DistEnv = distributed.DistEnv(0, 1, 0),
    progress: bool = True,
    log: Callable[[str], None] = print,
    online: OnlineSetup | None = None,
) -> CurveRows:
    """Train recursion ``recursion``'s model; write ``model_path`` and ``curve_path`` (rank 0)
    and return the curve rows.

    ``pseudo``: the unlabeled samples' ``(targets_px, pseudo_labels)`` as
    :func:`pipeline.pseudo.io.read_pseudo_for_training` returns them, or None (labeled samples
    only). ``input_paths``: the files ``prepared`` (first; named in errors) and ``pseudo`` were
    read from. ``init``: the checkpoint to start from, None for fresh weights. ``config`` (the
    resolved configuration) and ``recursion`` are stored in the model checkpoint; with the input
    files, ``init`` and the world size they key the resume checkpoint. ``online``: search the
    pseudo-labeled samples' 2D targets inside the training steps (:mod:`pipeline.train.online`;
    needs ``pseudo``).

    Raises :class:`DataError` when no sample is labeled, a category of ``hulls`` has no labeled
    sample, or (under torchrun) ``train_args.batch_size`` does not split over the ranks.
    """
    trainset = recursion_trainset(prepared, hulls, pseudo, input_paths[0])
    searcher = None
    if online is not None:
        if pseudo is None:
            raise DataError(f"train {recursion}: online search needs pseudo-labels (r > 0)")
        unlabeled = prepared.subset(~prepared.is_labeled)
        searcher = OnlineSearch(
            hulls,
            int(prepared.is_labeled.sum()),
            list(unlabeled.categories),
            online.search_labels,
            online.direction,
            online.args,
        )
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
    torch.manual_seed(train_args.seed)
    model = build_model(model_args)
    keyed_paths = list(input_paths)
    if init is not None:
        model.load_state_dict(load_checkpoint(init, model_args)["model"])
        keyed_paths.append(init)
    model.to(train_args.device)
    optimizer = make_optimizer(model, train_args)

    key = fingerprint(
        {"config": config, "recursion": recursion, "world_size": env.world_size}, keyed_paths
    )
    resume_path = resume_dir / f"{recursion}.pt"
    start, rows = 0, []
    state = _resume_state(resume_path, key, model_args)
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        start, rows = int(state["epoch"]), list(state["logs"])
        if main:
            log(f"resuming {recursion} after epoch {start}")
    distributed.barrier()  # every rank has read the resume state before rank 0 rewrites it

    writer = BackgroundWriter()

    def on_epoch_end(epoch: int, row: dict[str, float]) -> None:
        rows.append(row)
        if main:
            writer.save(
                resume_path,
                {
                    "fingerprint": key,
                    "model_args": model_args.model_dump(),
                    "epoch": epoch + 1,
                    "logs": rows,
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                },
            )
            write_curve(curve_path, rows)
        distributed.barrier()

    n_labeled = int(trainset.is_labeled.sum())
    if main:
        ranks = f" x {env.world_size} ranks" if env.distributed else ""
        log(
            f"train {recursion}: {n_labeled} labeled + {len(trainset) - n_labeled} unlabeled "
            f"samples, {train_args.epochs} epochs on {train_args.device}{ranks}"
        )
    try:
        train(
            model,
            trainset,
            train_args,
            optimizer,
            start_epoch=start,
            on_epoch_end=on_epoch_end,
            progress=progress,
            online=searcher,
        )
    finally:
        writer.wait()  # the last resume checkpoint is on disk (or its error raised)
    if main:
        write_curve(curve_path, rows)
        save_checkpoint(
            model_path,
            {
                "model_args": model_args.model_dump(),
                "config": config,
                "recursion": recursion,
                "epochs": train_args.epochs,
                "model": {k: v.cpu() for k, v in model.state_dict().items()},
            },
        )
        resume_path.unlink(missing_ok=True)
    distributed.barrier()  # no rank returns before the model is written
    if main and searcher is not None:
        stats = searcher.stats
        log(
            f"online search: {stats.samples} sample-steps searched, "
            f"{stats.moved / max(stats.keypoints, 1):.1%} of their keypoint targets moved"
        )
    if main:
        last = rows[-1] if rows else {}
        log(f"wrote {model_path} (final loss_total {last.get('loss_total', float('nan')):.4f})")
    return rows


__all__ = ["BackgroundWriter", "CurveRows", "train_recursion", "write_curve"]
