"""Reading params.yaml: the file, a profile overlay and ``--set`` overrides, into a validated
:class:`~pipeline.args.sections.Config`.

This is the only module that reads ``params.yaml``, the only source of default values: the
sections (:mod:`pipeline.args.sections`, pydantic models) carry types and ranges, no defaults,
so the file must hold every key. pydantic validates; this module turns its first complaint into
one line naming where the value came from (the params file, the profile or the ``--set``), the
dotted key and what was expected. Stage commands take ``--params FILE`` and repeatable ``--set
section.key=value`` overrides (values parsed as YAML scalars/lists, so ``--set train.epochs=3``
is an int and ``--set data.categories=[car,chair]`` a list).

Profiles: ``params.yaml`` is the ``default`` profile. ``profiles/<name>.yaml`` holds an overlay
(a nested mapping of the keys that differ); :func:`profile_overrides` turns it into dotted
``key=value`` pairs, which ``make repro PROFILE=<name>`` hands to ``dvc exp run -S``.
"""

from __future__ import annotations

import re
import types
import typing
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ValidationError

from pipeline.args.base import describe, unwrap
from pipeline.args.sections import Config
from pipeline.errors import UserError

__all__ = ["BOUNDS", "Config", "ConfigError", "as_dict", "flatten", "load_config",
           "parse_override", "profile_overrides", "read_yaml"]

PROFILES_DIR = Path("profiles")
_RANGE_ERRORS = {"greater_than", "greater_than_equal", "less_than", "less_than_equal",
                 "multiple_of", "finite_number"}


class ConfigError(UserError):
    """A params file or override that does not match the schema (one line, names the key)."""


def _type_name(tp: Any) -> str:
    tp, _ = unwrap(tp)
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(tp))
    if origin in (list, tuple):
        return f"list of {_type_name(typing.get_args(tp)[0])}"
    if origin is dict:
        return "mapping"
    return getattr(tp, "__name__", str(tp))


def _walk(loc: tuple[str | int, ...]) -> tuple[str, Any, list[Any], type[BaseModel] | None]:
    """A pydantic error location -> (dotted key, its type, its constraints, its section)."""
    key, tp, metadata, parent = "", Config, [], None
    for part in loc:
        tp, _ = unwrap(tp)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            if part not in tp.model_fields:
                return (f"{key}.{part}" if key else str(part)), None, [], tp
            info, parent = tp.model_fields[part], tp
            tp, metadata = info.annotation, list(info.metadata)
        else:
            args = typing.get_args(tp)
            tp = args[-1] if typing.get_origin(tp) is dict else args[min(int(part), len(args) - 1)]
            tp, metadata = unwrap(tp)
        key = f"{key}[{part}]" if isinstance(part, int) else (f"{key}.{part}" if key else part)
    return key, tp, metadata, parent


def _message(error: dict[str, Any], origin: _Origins) -> str:
    key, tp, metadata, parent = _walk(error["loc"])
    kind, value, where = error["type"], error.get("input"), origin(key)
    if kind == "extra_forbidden":
        known = ", ".join(sorted(parent.model_fields))
        return f"{where}: unknown key {key} (known: {known})"
    if kind == "missing":
        overlay = Path(where).parent.name == PROFILES_DIR.name
        return f"{where}: missing key {key} (there are no built-in defaults" + (
            f"; {where} is a profile, an overlay on params.yaml: `make repro PROFILE="
            f"{Path(where).stem}`, or --params params.yaml with its keys as --set)"
            if overlay else ")")
    if kind in ("distinct", "ordered"):
        return f"{where}: {key}: {error['msg']}"
    words = describe(metadata, integer=tp is int) if kind in _RANGE_ERRORS else None
    if words is not None:
        shown = float(value) if tp is float and isinstance(value, int) else value
        return f"{where}: {key}: expected {words}, got {shown!r}"
    return f"{where}: {key}: expected {_type_name(tp)}, got {value!r}"


def _ranges(model: type[BaseModel], prefix: str = "") -> dict[str, str]:
    """Dotted key -> the values its range admits, for every key with a range."""
    found = {}
    for name, info in model.model_fields.items():
        dotted = f"{prefix}.{name}" if prefix else name
        tp, metadata = info.annotation, list(info.metadata)
        if typing.get_origin(tp) in (list, tuple):
            tp, metadata = unwrap(typing.get_args(tp)[0])
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            found |= _ranges(tp, dotted)
        elif (words := describe(metadata, integer=tp is int)) is not None:
            found[dotted] = words
    return found


# Every key with a range (refused when the file is read), and what it admits.
BOUNDS: dict[str, str] = _ranges(Config)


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
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark is not None else ""
        if isinstance(exc, yaml.constructor.ConstructorError):  # !!python/object: never built
            tag = (exc.problem or "of an object").split()[-1]
            raise ConfigError(f"{path}:{line} is not valid YAML for params: tag {tag} is not "
                              "allowed (expected plain mappings, lists and scalars)") from None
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
    try:
        return Config.model_validate(tree)
    except ValidationError as exc:  # unknown keys first, as a reader fixes them first
        errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
        raise ConfigError(_message(errors[0], origins)) from None


def flatten(tree: dict, prefix: str = "") -> list[tuple[str, Any]]:
    """A nested mapping's dotted ``(key, value)`` leaves (lists are values)."""
    out = []
    for key, value in tree.items():
        dotted = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, dict) and value:
            out.extend(flatten(value, dotted))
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
    return flatten(read_yaml(path))


def as_dict(config: BaseModel) -> dict:
    """The resolved configuration as plain data, lists for ranges (checkpoints, run keys)."""
    return config.model_dump(mode="json")
