"""Typed configuration: every ``params.yaml`` section maps onto a frozen dataclass.

This is the only module that reads ``params.yaml``, the only source of default values: the
section dataclasses carry types, no defaults, so the file must hold every key. Unknown, missing
and wrongly typed keys, and values outside a key's range (:data:`BOUNDS`), stop with one line
naming the file and the dotted key. Stage commands take ``--params FILE`` and repeatable
``--set section.key=value`` overrides (values parsed as YAML scalars/lists, so
``--set train.epochs=3`` is an int and ``--set data.categories=[car,chair]`` a list).

Profiles: ``params.yaml`` is the ``default`` profile. ``profiles/<name>.yaml`` holds an overlay
(a nested mapping of the keys that differ); :func:`profile_overrides` turns it into dotted
``key=value`` pairs, which ``make repro PROFILE=<name>`` hands to ``dvc exp run -S``.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass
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

    elevation_range: list[float]
    max_tilt: float
    fill_range: list[float]
    translation_jitter: float
    truncation_prob: float
    truncation_range: list[float]
    shape_scale: float
    colour_jitter: float
    light_jitter: float
    noise_std_range: list[float]
    blur_sigma_range: list[float]
    visibility_tol: float


@dataclass(frozen=True)
class Pascal3DSection:
    """C3DPO's pre-processed PASCAL3D+ (used when ``data.source == pascal3d``)."""

    train_json: str
    val_json: str
    image_root: str
    bbox_enlarge: float
    missing_images: Literal["stop", "skip"]


@dataclass(frozen=True)
class DataSection:
    source: Literal["synthetic", "pascal3d"]
    hulls: str
    categories: list[str]  # empty: every category of the hulls
    image_size: int
    n_train_per_category: int
    n_test_per_category: int
    labeled_fraction: float
    seed: int
    synth: SynthSection
    pascal3d: Pascal3DSection


@dataclass(frozen=True)
class ModelSection:
    """:class:`pipeline.nets.ModelArgs` less the fields the data fixes (keypoint and class
    counts, image size, ``with_segmentation``: :func:`pph.build.build_model_args`) and its two
    C3DPO settings that keep their library defaults."""

    backbone: Literal["compact", "resnet18", "resnet50"]
    backbone_weights: str | None
    freeze_backbone: bool
    d_model: int
    n_heads: int
    n_encoder_layers: int
    n_decoder_layers: int
    dim_feedforward: int
    transformer_dropout: float
    seg_channels: int
    seg_dropout: float
    coordconv: bool
    lifter_width: int
    lifter_layers: int
    shape_basis: int
    context_dim: int
    lifter_input_scale: float
    n_canonical_rotations: int
    inplane_augment_angle: float
    detach_lifter_input: bool


@dataclass(frozen=True)
class TrainSection:
    epochs: int  # recursion 0
    recursion_epochs: int  # recursions r > 0 (from scratch or fine-tuning the previous model)
    steps_per_epoch: int  # 0: one pass over the samples used
    batch_size: int
    unlabeled_fraction: float  # share of each batch drawn from the unlabeled pool (r > 0)
    lr: float  # recursion 0 (and a fresh start)
    recursion_lr: float  # fine-tuning in recursions r > 0 (the paper leaves it open)
    weight_decay: float
    lr_decay_epochs: list[int]
    lr_schedule: Literal["constant", "cosine"]  # pipeline.train.engine.lr_at
    w_2d: float  # w_2d .. w_canon: pipeline.train.losses.LossWeights
    w_seg: float
    w_reproj: float
    w_canon: float
    w_unlabeled: float
    balance_unlabeled_seg: bool  # pipeline.train.losses.Criterion.loss_seg_balanced
    seed: int
    num_threads: int
    device: Literal["auto", "cpu", "cuda"]
    amp: bool  # mixed precision (CUDA only; ignored on CPU)
    sync_batchnorm: bool  # torchrun on CUDA: BatchNorm statistics over the global batch
    full_labels_no_segmentation: bool  # the 100 %-label model has no T_S (paper)
    fresh_start_each_recursion: bool


@dataclass(frozen=True)
class InferSection:
    n_dropout: int
    alpha: float  # Welch level of the first recursion
    alpha_decay: float  # recursion K uses alpha * alpha_decay ** (K - 1) (1: a fixed level)
    batch_size: int
    seed: int


@dataclass(frozen=True)
class FilterSection:
    use_mc: bool
    use_visibility: bool
    use_agreement: bool
    occlusion_threshold: float
    # diagnostic, not the method: the ground-truth segmentation replaces the search's labels
    # ("search") or both label maps ("all"; pipeline.pseudo.labelling.with_oracle_labels)
    oracle_labels: Literal["none", "search", "all"]


@dataclass(frozen=True)
class SearchSection:
    enabled: bool
    n_candidates: int
    sigma: float  # normalised image coordinates
    n_rounds: int  # 1: the paper's single step; > 1 iterates from the previous targets
    seed: int
    online: bool  # also search inside train@rK's steps (pipeline.train.online)
    online_every: int  # with online: every k-th step of an epoch searches (1: every step)
    online_start_epoch: int  # with online: the first epoch (0-based) that searches


@dataclass(frozen=True)
class EvaluateSection:
    batch_size: int


@dataclass(frozen=True)
class ReportSection:
    gallery_samples: int


@dataclass(frozen=True)
class RecursionSection:
    prev: str


@dataclass(frozen=True)
class Config:
    data: DataSection
    model: ModelSection
    train: TrainSection
    infer: InferSection
    filter: FilterSection
    search: SearchSection
    evaluate: EvaluateSection
    report: ReportSection
    recursions: dict[str, RecursionSection]  # {} : recursion 0 only
    # How dvc.yaml starts the stages that can run distributed (train, infer, filter, search):
    # ``python`` (one process) or e.g. ``torchrun --nproc_per_node 8`` (docs/scaling.md).
    launcher: str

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
# Value ranges
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Bound:
    """The values a numeric key may take: at least ``low`` and at most ``high`` (None: no upper
    limit), each limit excluded when ``open_low`` / ``open_high``, and a multiple of ``step``;
    ``noun`` names the kind of value in the error ("a level"), ``why`` says where it comes from.
    """

    low: float
    high: float | None = None
    open_low: bool = False
    open_high: bool = False
    step: int | None = None
    noun: str = ""
    why: str = ""

    def admits(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        if value <= self.low if self.open_low else value < self.low:
            return False
        if self.high is not None and (value >= self.high if self.open_high else value > self.high):
            return False
        return self.step is None or value % self.step == 0

    def describe(self, integer: bool) -> str:
        """E.g. "an integer >= 1", "a level in (0, 1)", "a multiple of 16 in [16, 4096]"."""
        noun = self.noun or (
            f"a multiple of {self.step}" if self.step else "an integer" if integer else "a number"
        )
        low = _number(self.low)
        if self.high is None:
            text = f"{noun} {'>' if self.open_low else '>='} {low}"
        else:
            opening, closing = "(["[not self.open_low], ")]"[not self.open_high]
            text = f"{noun} in {opening}{low}, {_number(self.high)}{closing}"
        return f"{text} ({self.why})" if self.why else text


def _number(x: float) -> str:
    """A limit as written: whole numbers in full (4294967295, not 4.29497e+09)."""
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


_AT_LEAST_1 = Bound(1)
_AT_LEAST_0 = Bound(0)
_SEED = Bound(0, 2**32 - 1, why="numpy refuses negative seeds")

# Keys whose type admits values that no stage can run with: refused when the file is read, so a
# bad value stops before any stage starts (and before DVC runs the stages in front of its use).
# The model section is checked where the stages build it (pph.build.build_model_args), by
# pipeline.nets.ModelArgs; data.synth by pipeline.synth.SynthConfig (pph.data.synth_config).
BOUNDS: dict[str, Bound] = {
    "data.seed": _SEED,
    "data.image_size": Bound(16, 4096, step=16, why="the backbone's stride, 16"),
    "data.labeled_fraction": Bound(0, 1, open_low=True, noun="a value"),
    "data.pascal3d.bbox_enlarge": Bound(0, open_low=True, noun="a factor"),
    "train.epochs": _AT_LEAST_1,
    "train.recursion_epochs": _AT_LEAST_1,
    "train.steps_per_epoch": Bound(0, why="0: one pass over the samples"),
    "train.batch_size": _AT_LEAST_1,
    "train.unlabeled_fraction": Bound(0, 1, noun="a fraction"),
    "train.lr": _AT_LEAST_0,
    "train.recursion_lr": _AT_LEAST_0,
    "train.weight_decay": _AT_LEAST_0,
    "train.lr_decay_epochs": _AT_LEAST_0,
    **{f"train.{w}": _AT_LEAST_0 for w in ("w_2d", "w_seg", "w_reproj", "w_canon", "w_unlabeled")},
    "train.seed": _SEED,
    "train.num_threads": _AT_LEAST_1,
    "infer.n_dropout": Bound(2, why="the Welch test needs two passes or more"),
    "infer.alpha": Bound(0, 1, open_low=True, open_high=True, noun="a level"),
    "infer.alpha_decay": Bound(0, 1, open_low=True, noun="a factor"),
    "infer.batch_size": _AT_LEAST_1,
    "infer.seed": _SEED,
    "filter.occlusion_threshold": Bound(0, 1, noun="a fraction"),
    "search.n_candidates": _AT_LEAST_1,
    "search.sigma": _AT_LEAST_0,
    "search.n_rounds": _AT_LEAST_1,
    "search.seed": _SEED,
    "search.online_every": _AT_LEAST_1,
    "search.online_start_epoch": _AT_LEAST_0,
    "evaluate.batch_size": _AT_LEAST_1,
    "report.gallery_samples": _AT_LEAST_0,
}


# List keys whose items must differ, with the noun of an item.
DISTINCT = {"data.categories": "category"}


def _check_distinct(dotted: str, value: Any, source: _Origins) -> None:
    noun = DISTINCT.get(dotted)
    if noun is None:
        return
    seen = set()
    for item in value:
        if item in seen:
            raise ConfigError(
                f"{source(dotted)}: {dotted}: {noun} {item!r} is listed twice; expected each once"
            )
        seen.add(item)


def _check_bound(dotted: str, value: Any, tp: Any, source: _Origins) -> None:
    bound = BOUNDS.get(dotted)
    if bound is None:
        return
    items = list(enumerate(value)) if isinstance(value, list) else [(None, value)]
    for index, item in items:
        if not bound.admits(item):
            key = dotted if index is None else f"{dotted}[{index}]"
            integer = int in (tp, *typing.get_args(tp))
            raise ConfigError(
                f"{source(key)}: {key}: expected {bound.describe(integer)}, got {item!r}"
            )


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


class _Origins:
    """Where each value of the params tree came from, for the messages: the params file, unless
    a profile or a ``--set`` overrode the key or a section above it (the last one to do so)."""

    def __init__(self, default: str) -> None:
        self.default = default
        self.keys: dict[str, str] = {}

    def record(self, dotted: str, origin: str) -> None:
        """``dotted`` (and everything below it) now comes from ``origin``."""
        self.keys = {k: v for k, v in self.keys.items() if not k.startswith(f"{dotted}.")}
        self.keys[dotted] = origin

    def __call__(self, key: str) -> str:
        """The origin of ``key`` (``section.key``, ``section.key[i]`` or ``section.key.k``)."""
        parts = re.sub(r"\[\d+\]", "", key).split(".")
        for n in range(len(parts), 0, -1):
            origin = self.keys.get(".".join(parts[:n]))
            if origin is not None:
                return origin
        return self.default


def _coerce(value: Any, tp: Any, key: str, source: _Origins) -> Any:
    def fail() -> typing.NoReturn:
        raise ConfigError(f"{source(key)}: {key}: expected {_type_name(tp)}, got {value!r}")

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


def _build(cls: type, values: dict, prefix: str, source: _Origins) -> Any:
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in values:
        if key not in names:
            dotted = f"{prefix}.{key}" if prefix else str(key)
            raise ConfigError(
                f"{source(dotted)}: unknown key {dotted} (known: {', '.join(sorted(names))})"
            )
    kwargs = {}
    for name in names:
        dotted = f"{prefix}.{name}" if prefix else name
        if name not in values:
            where = source(dotted)
            overlay = Path(where).parent.name == PROFILES_DIR.name
            raise ConfigError(
                f"{where}: missing key {dotted} (there are no built-in defaults"
                + (f"; {where} is a profile, an overlay on params.yaml: `make repro PROFILE="
                   f"{Path(where).stem}`, or --params params.yaml with its keys as --set)"
                   if overlay else ")")
            )
        kwargs[name] = _coerce(values[name], hints[name], dotted, source)
        _check_bound(dotted, kwargs[name], hints[name], source)
        _check_distinct(dotted, kwargs[name], source)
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
        raise ConfigError(
            f"{path}:{line} is not valid YAML for params: tag {tag} is not "
            "allowed (expected plain mappings, lists and scalars)"
        ) from None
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
    origins = _Origins(str(path))
    if profile and profile != "default":
        profile_dir = path.parent / PROFILES_DIR
        overlay = str(profile_dir / f"{profile}.yaml")
        for key, value in profile_overrides(profile, profile_dir):
            _set_dotted(tree, key, value, overlay)
            origins.record(key, overlay)
    for text in overrides:
        key, value = parse_override(text)
        _set_dotted(tree, key, value, f"--set {text}")
        origins.record(key, f"--set {text}")
    return _build(Config, tree, "", origins)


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
