"""Compare a pipeline run with the committed one: figures that moved, and output hashes.

Two checks, both on plain data (the stage tool ``pph reproduce`` reads the files):

* **exact** (:func:`moved_figures`, :func:`moved_outputs`): every number of every committed
  metric file and every output hash of ``dvc.lock`` must come out the same; where bytes are
  expected to match (the same params on an x86-64 machine with AVX2,
  :mod:`pipeline.runtime.numerics`).
* **tolerance** (:func:`outside_tolerance`): where bytes cannot match (a GPU, another
  architecture), each test-split mean of each recursion must stay within ``k`` standard
  deviations of the committed value, the deviations being the seed spread the benchmark
  measured (``reports/benchmark.json``'s ``spread``: recursion 0 and final recursion).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from typing import Any, NamedTuple

from pipeline.errors import UserError


class Moved(NamedTuple):
    """One figure that differs: where (``file:key.key``), committed value, new value."""

    where: str
    committed: Any
    new: Any

    @property
    def delta(self) -> float | None:
        """``new - committed`` for two numbers, else None."""
        if _is_number(self.committed) and _is_number(self.new):
            return float(self.new) - float(self.committed)
        return None

    def describe(self) -> str:
        d = self.delta
        if d is None:
            return f"{self.where}: {self.committed!r} -> {self.new!r}"
        rel = f", {d / self.committed:+.2%}" if self.committed else ""
        return f"{self.where}: {self.committed:g} -> {self.new:g} ({d:+.6g}{rel})"


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def flatten(tree: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """``(dotted.key, leaf)`` of a JSON tree, in key order (lists by index)."""
    if isinstance(tree, Mapping):
        for key in sorted(tree):
            yield from flatten(tree[key], f"{prefix}.{key}" if prefix else str(key))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from flatten(v, f"{prefix}[{i}]")
    else:
        yield prefix, tree


def _same(a: Any, b: Any) -> bool:
    if _is_number(a) and _is_number(b):
        return float(a) == float(b) or (math.isnan(float(a)) and math.isnan(float(b)))
    return a == b


def moved_figures(name: str, committed: Any, new: Any) -> list[Moved]:
    """Every leaf of two JSON trees that differs, present in one only included (as None)."""
    old, cur = dict(flatten(committed)), dict(flatten(new))
    return [
        Moved(f"{name}:{key}", old.get(key), cur.get(key))
        for key in sorted(old.keys() | cur.keys())
        if not _same(old.get(key), cur.get(key))
    ]


def _recorded(lock: Mapping[str, Any], sections: tuple[str, ...]) -> dict[tuple[str, str], Any]:
    """``{(stage, name): recorded value}`` of a parsed ``dvc.lock``: each ``outs`` / ``deps``
    path's md5 and each ``params`` file's values (named ``params:<file>``)."""
    recorded: dict[tuple[str, str], Any] = {}
    for stage, entry in (lock.get("stages") or {}).items():
        for section in sections:
            if section == "params":
                for name, values in (entry.get("params") or {}).items():
                    recorded[(stage, f"params:{name}")] = values
            else:
                for item in entry.get(section) or []:
                    recorded[(stage, str(item.get("path")))] = item.get("md5")
    return recorded


def _differing(
    committed_lock: Mapping[str, Any], new_lock: Mapping[str, Any], sections: tuple[str, ...]
) -> list[tuple[tuple[str, str], Any, Any]]:
    """``((stage, name), committed, new)`` for every entry of ``sections`` that differs between
    two locks or that one of them lacks (None there), sorted by stage and name."""
    old, cur = _recorded(committed_lock, sections), _recorded(new_lock, sections)
    return [
        (key, old.get(key), cur.get(key))
        for key in sorted(old.keys() | cur.keys())
        if old.get(key) != cur.get(key)
    ]


def moved_outputs(committed_lock: Mapping[str, Any], new_lock: Mapping[str, Any]) -> list[Moved]:
    """Outputs whose hash differs between two ``dvc.lock`` files (or exist in one only)."""
    return [
        Moved(f"dvc.lock:{stage}/{path}", old, new)
        for (stage, path), old, new in _differing(committed_lock, new_lock, ("outs",))
    ]


def changed_dependencies(
    committed_lock: Mapping[str, Any], new_lock: Mapping[str, Any]
) -> dict[str, list[str]]:
    """``{dependency: [stages]}``: every dependency path (or ``params:<file>``) whose recorded
    hash or values differ between two ``dvc.lock`` files, or that one of them lacks, with the
    stages that record it so (the code or params changed after the committed lock was made)."""
    changed: dict[str, list[str]] = {}
    for (stage, dep), _, _ in _differing(committed_lock, new_lock, ("deps", "params")):
        changed.setdefault(dep, []).append(stage)
    return dict(sorted(changed.items()))


class Outside(NamedTuple):
    """A test-split mean beyond ``k`` seed standard deviations of its committed value."""

    recursion: str
    metric: str
    committed: float
    new: float
    sigma: float
    k: float

    def describe(self) -> str:
        d = self.new - self.committed
        return (
            f"{self.recursion} test {self.metric}: {self.committed:g} -> {self.new:g} "
            f"({d:+.4g}, |d| = {abs(d) / self.sigma:.2f} sigma > {self.k:g}; "
            f"sigma {self.sigma:.4g})"
        )


def seed_sigmas(spread: Mapping[str, Any]) -> dict[str, dict[str, float]]:
    """``{metric: {"r0": std, "final": std}}`` from the benchmark report's ``spread``."""
    out = {}
    for metric, entry in spread.items():
        if isinstance(entry, Mapping) and entry.get("r0_std") and entry.get("final_std"):
            out[metric] = {"r0": float(entry["r0_std"]), "final": float(entry["final_std"])}
    return out


def check_tolerance(k: float, name: str = "tolerance") -> None:
    """Raise :class:`UserError` naming ``name`` unless ``k`` is a finite number of standard
    deviations > 0."""
    if not (math.isfinite(k) and k > 0):
        raise UserError(f"{name}: expected a finite number of standard deviations > 0, got {k}")


def outside_tolerance(
    committed: Mapping[str, Mapping[str, Any]],
    new: Mapping[str, Mapping[str, Any]],
    sigmas: Mapping[str, Mapping[str, float]],
    k: float,
) -> tuple[list[Outside], int]:
    """Test-split means of each recursion that moved by more than ``k`` seed sigmas.

    Args:
        committed, new: ``{recursion: metrics.json}`` (``r0``, ``r1``, ...), each
            ``{split: {metric: mean}}`` (:func:`pipeline.eval.evaluation.headline`).
        sigmas: :func:`seed_sigmas`; recursion 0 uses ``"r0"``, later ones ``"final"``.
        k: allowed distance in standard deviations (> 0).
    Returns:
        the figures outside, and how many figures were compared.
    """
    check_tolerance(k)
    outside, compared = [], 0
    for rec in sorted(committed):
        if rec not in new:
            raise KeyError(f"recursion {rec}: no metrics in the new run")
        for metric, sig in sorted(sigmas.items()):
            old = (committed[rec].get("test") or {}).get(metric)
            cur = (new[rec].get("test") or {}).get(metric)
            if old is None or cur is None:
                continue
            sigma = sig["r0"] if rec == "r0" else sig["final"]
            compared += 1
            if abs(float(cur) - float(old)) > k * sigma:
                outside.append(Outside(rec, metric, float(old), float(cur), sigma, k))
    return outside, compared
