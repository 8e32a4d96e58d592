"""Self-describing checkpoints: model arguments, resolved config and code version inside.

Loading always uses ``torch.load(..., weights_only=True)`` (no arbitrary unpickling) and checks
the stored model arguments against the expected ones, naming the first mismatch.
:func:`net_from_checkpoint` is the one way from a checkpoint to its network:
``PPHNet(ModelArgs(**checkpoint["model_args"]))`` with the stored weights.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

import torch

import pipeline
from pipeline.errors import DataError
from pipeline.nets.model import ModelArgs, PPHNet, build_model
from pipeline.runtime.atomic import atomic_path

FORMAT = "pph-checkpoint"
FORMAT_VERSION = 1


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> None:
    """Atomically save ``payload`` (tensors and plain Python data only) with format fields."""
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "code_version": pipeline.__version__,
        **payload,
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())


def load_checkpoint(path: str | Path, expect_model_args: Any | None = None) -> dict[str, Any]:
    """Load a checkpoint safely; refuse other formats and, if given, other model arguments."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: checkpoint not found (run the train stage first)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, foreign pickle, ...
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        blocked = [line for line in lines if "GLOBAL" in line]
        if isinstance(exc, pickle.UnpicklingError) and blocked:  # refused by weights_only
            raise DataError(
                f"{path}: refused: holds pickled objects other than tensors and "
                f"plain data ({blocked[0][:120]}); expected a pph checkpoint"
            ) from None
        if isinstance(exc, pickle.UnpicklingError):
            first = "corrupted, or not a torch checkpoint"
        else:
            first = lines[0][:160] if lines else type(exc).__name__
        raise DataError(f"{path}: not a loadable checkpoint ({first})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise DataError(f"{path}: field format: expected {FORMAT!r}")
    version = ckpt.get("format_version")
    if version != FORMAT_VERSION:
        raise DataError(f"{path}: field format_version: expected {FORMAT_VERSION}, got {version}")
    if expect_model_args is not None:
        want = expect_model_args.model_dump()
        have = ckpt.get("model_args", {})
        for key in sorted(set(want) | set(have)):
            if want.get(key) != have.get(key):
                raise DataError(
                    f"{path}: field model_args.{key}: checkpoint has {have.get(key)!r}, "
                    f"the configuration expects {want.get(key)!r}"
                )
    return ckpt


def net_from_checkpoint(
    checkpoint: dict[str, Any], where: str | Path, device: str = "cpu"
) -> PPHNet:
    """The network of a :func:`load_checkpoint` result, built from its stored model arguments
    with its weights, in eval mode on ``device``. Every weight is in the checkpoint, so the
    ImageNet file it was trained from is never read (it need not exist on this machine).
    Raises :class:`DataError` naming ``where`` and the field for arguments or weights that do
    not make a model."""
    try:
        args = ModelArgs(**dict(checkpoint.get("model_args") or {}))
    except ValueError as exc:  # pydantic's ValidationError
        first = str(exc).splitlines()
        raise DataError(f"{where}: field model_args: {' '.join(first[1:3]) or exc}") from None
    net = build_model(args.model_copy(update={"backbone_weights": None}))
    try:
        net.load_state_dict(checkpoint["model"])
    except (KeyError, RuntimeError) as exc:
        first = str(exc).splitlines()[0][:160]
        raise DataError(f"{where}: field model: not loadable ({first})") from None
    return net.to(torch.device(device)).eval()
