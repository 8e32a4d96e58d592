"""Typed configuration: every ``params.yaml`` section maps onto a frozen dataclass.

This is the only module that reads ``params.yaml``. Unknown keys and wrong types stop with one
line naming the file and the dotted key. Stage commands take ``--params FILE`` and repeatable
``--set section.key=value`` overrides (values parsed as YAML scalars/lists, so
``--set train.epochs=3`` is an int and ``--set data.categories=[car,chair]`` a list).

Profiles: ``params.yaml`` is the ``default`` profile. ``profiles/<name>.yaml`` holds an overlay
(a nested mapping of the keys that differ); :func:`profile_overrides` turns it into dotted
``key=value`` pairs, which ``make repro PROFILE=<name>`` hands to ``dvc exp run -S``.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from pipeline.errors import UserError

PROFILES_DIR = Path("profiles")


class ConfigError(UserError):
    """A params file or override that does not match the schema (one line, names the key)."""


# ---------------------------------------------------------------------------------------------
# Sections
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SynthSection:
    """Knobs of the procedural dataset, one-to-one with ``pipeline.synth.SynthConfig``
    (angles in degrees, sizes as fractions of the image side, ranges as [low, high])."""

    elevation_range: list[float] = field(default_factory=lambda: [0.0, 40.0])
    max_tilt: float = 10.0
    fill_range: list[float] = field(default_factory=lambda: [0.55, 0.85])
    translation_jitter: float = 0.08
    truncation_prob: float = 0.1
    truncation_range: list[float] = field(default_factory=lambda: [0.15, 0.4])
    shape_scale: float = 1.0
    colour_jitter: float = 0.1
    light_jitter: float = 0.35
    noise_std_range: list[float] = field(default_factory=lambda: [1.0, 5.0])
    blur_sigma_range: list[float] = field(default_factory=lambda: [0.35, 0.8])
    visibility_tol: float = 1.0


@dataclass(frozen=True)
class Pascal3DSection:
    """C3DPO's pre-processed PASCAL3D+ (used when ``data.source == pascal3d``)."""

    train_json: str = "data/pascal3d/pascal3d_train.json"
    val_json: str = "data/pascal3d/pascal3d_val.json"
    image_root: str = "data/pascal3d/images"
    bbox_enlarge: float = 1.1
    missing_images: Literal["stop", "skip"] = "stop"


@dataclass(frozen=True)
class DataSection:
    source: Literal["synthetic", "pascal3d"] = "synthetic"
    hulls: str = "synthetic"
    categories: list[str] = field(default_factory=list)  # empty: every category of the hulls
    image_size: int = 64
    n_train_per_category: int = 300
    n_test_per_category: int = 60
    labeled_fraction: float = 0.1
    seed: int = 0
    synth: SynthSection = field(default_factory=SynthSection)
    pascal3d: Pascal3DSection = field(default_factory=Pascal3DSection)


@dataclass(frozen=True)
class ModelSection:
    backbone: Literal["compact", "resnet18", "resnet50"] = "compact"
    backbone_weights: str | None = None
    freeze_backbone: bool = False
    d_model: int = 96
    n_heads: int = 4
    n_encoder_layers: int = 1
    n_decoder_layers: int = 2
    dim_feedforward: int = 192
    transformer_dropout: float = 0.0
    seg_channels: int = 48
    seg_dropout: float = 0.2
    coordconv: bool = True
    lifter_width: int = 256
    lifter_layers: int = 3
    shape_basis: int = 10
    context_dim: int = 32
    lifter_input_scale: float = 1.0
    n_canonical_rotations: int = 4
    inplane_augment_angle: float = 0.3927
    detach_lifter_input: bool = False


@dataclass(frozen=True)
class TrainSection:
    epochs: int = 30  # recursion 0
    recursion_epochs: int = 3  # recursions r > 0 (from scratch or fine-tuning the previous model)
    steps_per_epoch: int = 0  # 0: one pass over the samples used
    batch_size: int = 32
    unlabeled_fraction: float = 0.5  # share of each batch drawn from the unlabeled pool (r > 0)
    lr: float = 1e-3  # recursion 0 (and a fresh start)
    recursion_lr: float = 1e-4  # fine-tuning in recursions r > 0 (the paper leaves it open)
    weight_decay: float = 1e-4
    lr_decay_epochs: list[int] = field(default_factory=list)
    w_2d: float = 1.0
    w_seg: float = 1.0
    w_reproj: float = 1.0
    w_canon: float = 1.0
    w_unlabeled: float = 1.0
    seed: int = 0
    num_threads: int = 2
    device: Literal["auto", "cpu", "cuda"] = "cpu"
    amp: bool = False  # mixed precision (CUDA only; ignored on CPU)
    sync_batchnorm: bool = False  # torchrun on CUDA: BatchNorm statistics over the global batch
    augment_flip: bool = False
    full_labels_no_segmentation: bool = True  # the 100 %-label model has no T_S (paper)
    fresh_start_each_recursion: bool = False


@dataclass(frozen=True)
class InferSection:
    n_dropout: int = 50
    alpha: float = 0.05
    batch_size: int = 8
    seed: int = 0


@dataclass(frozen=True)
class FilterSection:
    use_mc: bool = True
    use_visibility: bool = True
    use_agreement: bool = True
    occlusion_threshold: float = 0.5


@dataclass(frozen=True)
class SearchSection:
    enabled: bool = True
    n_candidates: int = 32
    sigma: float = 0.01  # normalised image coordinates
    n_rounds: int = 1  # 1: the paper's single step; > 1 iterates from the previous targets
    seed: int = 0


@dataclass(frozen=True)
class EvaluateSection:
    batch_size: int = 64


@dataclass(frozen=True)
class ReportSection:
    gallery_samples: int = 16


@dataclass(frozen=True)
class RecursionSection:
    prev: str


@dataclass(frozen=True)
class Config:
    data: DataSection = field(default_factory=DataSection)
    model: ModelSection = field(default_factory=ModelSection)
    train: TrainSection = field(default_factory=TrainSection)
    infer: InferSection = field(default_factory=InferSection)
    filter: FilterSection = field(default_factory=FilterSection)
    search: SearchSection = field(default_factory=SearchSection)
    evaluate: EvaluateSection = field(default_factory=EvaluateSection)
    report: ReportSection = field(default_factory=ReportSection)
    recursions: dict[str, RecursionSection] = field(default_factory=dict)
    # How dvc.yaml starts the stages that can run distributed (train, infer, filter, search):
    # ``python`` (one process) or e.g. ``torchrun --nproc_per_node 8`` (docs/scaling.md).
    launcher: str = "python"

    def recursion_names(self) -> list[str]:
        """``r0`` then the configured recursions in chain order (each one's ``prev`` first)."""
        order, seen = ["r0"], {"r0"}
        pending = dict(self.recursions)
        while pending:
            ready = [k for k, v in pending.items() if v.prev in seen]
            if not ready:
                raise ConfigError(f"recursions: broken prev chain at {', '.join(pending)}")
            for k in sorted(ready):
                order.append(k)
                seen.add(k)
                del pending[k]
        return order


# ---------------------------------------------------------------------------------------------
# Parsing
# ---------------------------------------------------------------------------------------------
def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is list:
        return f"list of {_type_name(typing.get_args(tp)[0])}"
    if origin is dict:
        return "mapping"
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, key: str, source: str) -> Any:
    def fail() -> typing.NoReturn:
        raise ConfigError(f"{source}: {key}: expected {_type_name(tp)}, got {value!r}")

    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            fail()
        return _build(tp, value, key, source)
    if origin is Literal:
        if value not in typing.get_args(tp):
            fail()
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key, source)
            except ConfigError:
                pass
        fail()
    if origin is list:
        if not isinstance(value, list):
            fail()
        (item,) = typing.get_args(tp)
        return [_coerce(v, item, f"{key}[{i}]", source) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            fail()
        _, item = typing.get_args(tp)
        return {str(k): _coerce(v, item, f"{key}.{k}", source) for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            fail()
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            fail()
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            fail()
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            fail()
        return value
    raise TypeError(f"unsupported config type {tp!r} for {key}")  # pragma: no cover


def _build(cls: type, values: dict, prefix: str, source: str) -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in values:
        if key not in names:
            dotted = f"{prefix}.{key}" if prefix else str(key)
            raise ConfigError(
                f"{source}: unknown key {dotted} (known: {', '.join(sorted(names))})"
            )
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in values:
            dotted = f"{prefix}.{f.name}" if prefix else f.name
            kwargs[f.name] = _coerce(values[f.name], hints[f.name], dotted, source)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            dotted = f"{prefix}.{f.name}" if prefix else f.name
            raise ConfigError(f"{source}: missing key {dotted}")
    return cls(**kwargs)


def _set_dotted(tree: dict, dotted: str, value: Any, source: str) -> None:
    parts = dotted.split(".")
    if not all(parts):
        raise ConfigError(f"{source}: malformed key {dotted!r}")
    node = tree
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{source}: {dotted}: {part} is not a section")
        node = child
    node[parts[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """``section.key=value`` -> (dotted key, YAML-parsed value)."""
    if "=" not in text:
        raise ConfigError(f"--set {text}: expected section.key=value")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def read_yaml(path: Path) -> dict:
    """Safe-load a YAML mapping; errors name the file and line."""
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except yaml.constructor.ConstructorError as exc:  # e.g. !!python/object: never built
        mark = exc.problem_mark
        line = f" line {mark.line + 1}" if mark is not None else ""
        tag = (exc.problem or "of an object").split()[-1]
        raise ConfigError(f"{path}:{line} is not valid YAML for params: tag {tag} is not "
                          "allowed (expected plain mappings, lists and scalars)") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}:{line} is not valid YAML") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections at the top level")
    return data


def load_config(
    params: str | Path = "params.yaml",
    overrides: list[str] | tuple[str, ...] = (),
    profile: str | None = None,
) -> Config:
    """Read ``params``, apply a profile overlay (optional) and ``--set`` overrides, validate."""
    path = Path(params)
    tree = read_yaml(path)
    if profile and profile != "default":
        for key, value in profile_overrides(profile, path.parent / PROFILES_DIR):
            _set_dotted(tree, key, value, str(path))
    for text in overrides:
        key, value = parse_override(text)
        _set_dotted(tree, key, value, f"--set {text}")
    return _build(Config, tree, "", str(path))


def _flatten(tree: dict, prefix: str = "") -> list[tuple[str, Any]]:
    out = []
    for key, value in tree.items():
        dotted = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, dict) and value:
            out.extend(_flatten(value, dotted))
        else:
            out.append((dotted, value))
    return out


def profile_overrides(name: str, directory: Path = PROFILES_DIR) -> list[tuple[str, Any]]:
    """The dotted ``(key, value)`` pairs of ``profiles/<name>.yaml`` (empty for ``default``)."""
    if name == "default":
        return []
    path = directory / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in directory.glob("*.yaml"))
        raise ConfigError(f"{path}: no such profile (known: default, {', '.join(known)})")
    return _flatten(read_yaml(path))


def as_dict(config: Any) -> dict:
    """The resolved configuration as plain data (for checkpoints and reports)."""
    return dataclasses.asdict(config)
