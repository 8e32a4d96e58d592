"""``pph train -r rK``: train recursion K's model.

r0 trains on labeled samples only; rK (K > 0) starts from the previous recursion's model
(``--init``) and trains on labeled samples plus the unlabeled ones with recursion K's
pseudo-labels (``--labels``) and 2D pseudo-targets (``--targets``); with ``search.online`` it
also searches the pseudo-labeled samples' targets in its steps around the model's current
predictions (:mod:`pipeline.train.online`), from the filtered search labels. The run
(:func:`pipeline.train.run.train_recursion`) resumes from ``.pph-resume/<rK>.pt`` after a kill,
and trains data-parallel under ``torchrun --nproc_per_node N -m pph train ...``, rank 0 alone
writing the model and the curve.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.data.prepared import load_prepared
from pipeline.errors import DataError
from pipeline.pseudo.io import read_filtered, read_pseudo_for_training
from pipeline.runtime import distributed
from pipeline.train.online import OnlineSearchArgs, OnlineSetup
from pipeline.train.run import train_recursion
from pph import options as opt
from pph.build import build_model_args, build_train_args, set_threads
from pph.config import Config, ConfigError, as_dict
from pph.data import build_hulls

RESUME_DIR = Path(".pph-resume")


def online_args(
    cfg: Config, recursion: str, params: str = "params.yaml"
) -> OnlineSearchArgs | None:
    """The online search's settings for ``recursion`` (None: r0, or ``search.online`` off);
    ``params`` names the file read, for the message."""
    search = cfg.search
    if recursion == "r0" or not search.online:
        return None
    if not search.enabled:
        raise ConfigError(
            f"{params}: field search.online: true needs search.enabled: true (plain "
            "self-training has no search to run online)"
        )
    return OnlineSearchArgs(
        every=search.online_every,
        start_epoch=search.online_start_epoch,
        n_candidates=search.n_candidates,
        sigma=search.sigma,
        seed=search.seed,
        threads=cfg.train.num_threads,
    )


@opt.user_errors
def command(
    recursion: opt.RecursionOpt = "r0",
    params: opt.ParamsOpt = opt.PARAMS,
    set_: opt.SetOpt = None,
    data: opt.DataOpt = ...,
    init: Annotated[Path | None, typer.Option(help="previous recursion's model (r > 0)")] = None,
    labels: Annotated[Path | None, typer.Option(help="filtered pseudo-labels dir (r > 0)")] = None,
    targets: Annotated[Path | None, typer.Option(help="searched 2D targets dir (r > 0)")] = None,
    out: Annotated[Path, typer.Option(help="model checkpoint")] = ...,
    curve: Annotated[Path, typer.Option(help="training curve CSV")] = ...,
    progress: opt.ProgressOpt = True,
) -> None:
    """Train one recursion's model and write its checkpoint and training curve."""
    env = distributed.from_env()
    try:
        _train(env, opt.config_from(params, set_), recursion, params, progress,
               data, init, labels, targets, out, curve)
    finally:
        distributed.shutdown()


def _train(
    env: distributed.DistEnv,
    cfg: Config,
    recursion: str,
    params: Path,
    progress: bool,
    data: Path,
    init: Path | None,
    labels: Path | None,
    targets: Path | None,
    out: Path,
    curve: Path,
) -> None:
    set_threads(cfg)
    hulls = build_hulls(cfg.data)
    prepared = load_prepared(data, hulls)
    inputs, pseudo, online = [data], None, None
    if recursion != "r0":
        if labels is None or targets is None:
            raise DataError(f"train -r {recursion}: --labels and --targets are required for r > 0")
        unlabeled = prepared.subset(~prepared.is_labeled)
        args = online_args(cfg, recursion, str(params))
        maps = ("pseudo_labels",) if args is None else ("pseudo_labels", "search_labels")
        filtered = read_filtered(labels, unlabeled, maps=maps)  # read once
        pseudo = read_pseudo_for_training(labels, targets, unlabeled, hulls, filtered)
        inputs += [labels, targets]
        if args is not None:
            online = OnlineSetup(args, filtered.search_labels, filtered.direction)
    train_recursion(
        prepared,
        hulls,
        pseudo,
        build_model_args(cfg, hulls),
        build_train_args(cfg, recursion),
        recursion=recursion,
        config=as_dict(cfg),
        input_paths=inputs,
        init=None if cfg.train.fresh_start_each_recursion else init,
        resume_dir=RESUME_DIR,
        model_path=out,
        curve_path=curve,
        env=env,
        progress=progress,
        log=typer.echo,
        online=online,
    )
