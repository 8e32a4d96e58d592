"""What every argument set shares: strict, frozen pydantic models, value ranges that say what
they admit in words, and a way to derive a section from a library argument set.

A range is pydantic's own constraint (``Ge``, ``Gt``, ``Le``, ``Lt``, ``MultipleOf``) with an
optional :class:`Words` marker beside it for the message: ``Annotated[float, Gt(0), Le(1),
Words("a value")]`` reads "a value in (0, 1]". :func:`describe` turns the constraints of a key
into that text; ``pph.config`` puts it in its one-line errors.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass
from typing import Annotated, Any

import annotated_types as at
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, create_model
from pydantic_core import PydanticCustomError


class Section(BaseModel):
    """A strict, frozen argument set: unknown keys, wrong types (no "3" for 3, no 1 for True)
    and non-finite floats are refused; ints are accepted where floats are expected."""

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True, allow_inf_nan=False)


@dataclass(frozen=True)
class Words:
    """How a range's message names its values (``noun``, e.g. "a level") and why it holds."""

    noun: str = ""
    why: str = ""


def _bounded(tp: Any, *metadata: Any) -> Any:
    return Annotated[(tp, *metadata)]


PositiveInt = _bounded(int, at.Ge(1))
NonNegativeInt = _bounded(int, at.Ge(0))
NonNegative = _bounded(float, at.Ge(0))
Fraction = _bounded(float, at.Ge(0), at.Le(1), Words("a fraction"))
Seed = _bounded(int, at.Ge(0), at.Le(2**32 - 1), Words(why="numpy refuses negative seeds"))


def distinct(noun: str) -> AfterValidator:
    """A list whose items must differ; ``noun`` names an item in the message."""

    def check(items: list) -> list:
        seen = set()
        for item in items:
            if item in seen:
                raise PydanticCustomError(
                    "distinct", f"{noun} {item!r} is listed twice; expected each once")
            seen.add(item)
        return items

    return AfterValidator(check)


def ordered(pair: tuple[float, float]) -> tuple[float, float]:
    """A ``(low, high)`` pair with ``low <= high``."""
    if pair[0] > pair[1]:
        raise PydanticCustomError(
            "ordered", f"expected a pair [low, high] with low <= high, got {list(pair)!r}")
    return pair


def _number(x: float) -> str:
    """A limit as written: whole numbers in full (4294967295, not 4.29497e+09)."""
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


def describe(metadata: list[Any], integer: bool) -> str | None:
    """The values a key's constraints admit, in words ("an integer >= 1", "a level in (0, 1)",
    "a multiple of 16 in [16, 4096] (the backbone's stride, 16)"); None without a range."""
    low = high = step = None
    open_low = open_high = False
    words = Words()
    for m in metadata:
        if isinstance(m, at.Ge | at.Gt):
            low, open_low = (m.ge, False) if isinstance(m, at.Ge) else (m.gt, True)
        elif isinstance(m, at.Le | at.Lt):
            high, open_high = (m.le, False) if isinstance(m, at.Le) else (m.lt, True)
        elif isinstance(m, at.MultipleOf):
            step = m.multiple_of
        elif isinstance(m, Words):
            words = m
    if low is None:
        return None
    noun = words.noun or (f"a multiple of {step}" if step else "an integer" if integer
                          else "a number")
    if high is None:
        text = f"{noun} {'>' if open_low else '>='} {_number(low)}"
    else:
        text = f"{noun} in {'(' if open_low else '['}{_number(low)}, {_number(high)}" + (
            ")" if open_high else "]")
    return f"{text} ({words.why})" if words.why else text


def required_section(
    name: str, source: type[BaseModel], exclude: tuple[str, ...], *, constraints: bool = True
) -> type[Section]:
    """The params section of a library argument set: ``source``'s fields less ``exclude``, in
    its order, each required (params.yaml is the only source of defaults); with
    ``constraints`` their ranges too, else the types only (where the library checks the values
    itself, together, when it is built)."""
    fields: dict[str, Any] = {}
    for key, info in source.model_fields.items():
        if key in exclude:
            continue
        tp = info.annotation
        if constraints and info.metadata:
            tp = Annotated[(tp, *info.metadata)]
        fields[key] = (tp, Field())
    return create_model(name, __base__=Section, __doc__=source.__doc__, **fields)


def unwrap(tp: Any) -> tuple[Any, list[Any]]:
    """``Annotated[T, *m]`` -> ``(T, [*m])``; any other type -> ``(tp, [])``."""
    if typing.get_origin(tp) is Annotated:
        base, *metadata = typing.get_args(tp)
        return base, list(metadata)
    return tp, []
