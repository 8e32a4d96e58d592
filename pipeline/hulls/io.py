"""Reading and writing hull files.

The format, exactly::

    categories:
      car:
        keypoints: [left_front_wheel, ...]   # order = the category's keypoint order
        planes:
          roof: [upper_left_windshield, ...] # ordered polygon over keypoint names

Parsing is safe (``yaml.safe_load``) and checks every structural rule, collecting all
violations: unknown or missing fields, duplicate keypoint or plane names, planes with fewer
than 3 distinct known keypoints, keypoints that lie in no plane.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import yaml

from pipeline.hulls.model import CategoryHull, HullError, HullSet

BUILTIN_DIR = Path(__file__).parent / "builtin"
PROJECT_ROOT = Path(__file__).resolve().parents[2]  # pipeline/hulls/io.py -> the repository
BUILTIN_HULL_SETS = tuple(sorted(p.stem for p in BUILTIN_DIR.glob("*.yaml")))


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate mapping keys (YAML silently keeps the last one)."""


def _construct_unique(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False):
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise HullError(f"line {key_node.start_mark.line + 1}: duplicate name {key!r}")
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_unique)


def _violations(data: object, source: str) -> list[str]:
    """Every structural violation, one line each (empty when the data is a valid hull set)."""
    if not isinstance(data, dict) or set(data) != {"categories"}:
        return [f"{source}: expected a mapping with the single key 'categories'"]
    cats = data["categories"]
    if not isinstance(cats, dict) or not cats:
        return [f"{source}: 'categories' must be a non-empty mapping of category name -> hull"]
    out: list[str] = []
    for cname, body in cats.items():
        where = f"{source}: category {cname}"
        if not isinstance(body, dict) or set(body) != {"keypoints", "planes"}:
            out.append(f"{where}: expected exactly the fields 'keypoints' and 'planes'")
            continue
        kps, planes = body["keypoints"], body["planes"]
        if not isinstance(kps, list) or not all(isinstance(k, str) for k in kps) or not kps:
            out.append(f"{where}: 'keypoints' must be a non-empty list of names")
            continue
        seen: set[str] = set()
        for k in kps:
            if k in seen:
                out.append(f"{where}: keypoint {k} is listed twice")
            seen.add(k)
        if not isinstance(planes, dict) or not planes:
            out.append(f"{where}: 'planes' must be a non-empty mapping of plane name -> polygon")
            continue
        covered: set[str] = set()
        for pname, poly in planes.items():
            pwhere = f"{where}, plane {pname}"
            if not isinstance(poly, list) or not all(isinstance(k, str) for k in poly):
                out.append(f"{pwhere}: polygon must be a list of keypoint names")
                continue
            for k in poly:
                if k not in seen:
                    out.append(f"{pwhere}: keypoint {k} is not among the category's keypoints")
            repeated = sorted({k for k in poly if poly.count(k) > 1})
            for k in repeated:
                out.append(f"{pwhere}: keypoint {k} appears more than once in the polygon")
            distinct = {k for k in poly if k in seen}
            if len(distinct) < 3:
                out.append(
                    f"{pwhere}: needs at least 3 distinct known keypoints, has {len(distinct)}"
                )
            covered |= distinct
        for k in kps:
            if k not in covered:
                out.append(f"{where}: keypoint {k} lies in no plane (every keypoint needs one)")
    return out


def parse_hulls(text: str, name: str, source: str | None = None) -> HullSet:
    """Parse hull YAML ``text`` into a :class:`HullSet` named ``name``.

    Raises :class:`HullError` whose ``violations`` attribute lists one line per broken rule.
    """
    source = source or name
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)
    except HullError as exc:
        err = HullError(f"{source}: {exc}")
        err.violations = [str(err)]
        raise err from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark is not None else ""
        err = HullError(f"{source}:{line} is not valid YAML ({getattr(exc, 'problem', exc)})")
        err.violations = [str(err)]
        raise err from None
    violations = _violations(data, source)
    if violations:
        err = HullError(violations[0] if len(violations) == 1 else "\n".join(violations))
        err.violations = violations
        raise err
    categories = {
        cname: CategoryHull(
            name=cname,
            keypoints=tuple(body["keypoints"]),
            planes={p: tuple(v) for p, v in body["planes"].items()},
        )
        for cname, body in data["categories"].items()
    }
    return HullSet(name=name, categories=categories)


def load_hulls(name_or_path: str | Path, categories: Sequence[str] = ()) -> HullSet:
    """A built-in hull set by name (see ``BUILTIN_HULL_SETS``) or a hull file by path, restricted
    to ``categories`` (in that order) when given; an unknown one raises
    :class:`UnknownCategoryError`.

    A relative path not found from the working directory is looked up from the project root
    (where DVC runs the stages), so params.yaml's ``pipeline/hulls/builtin/...`` works from any
    directory.
    """
    hulls = _load_all(name_or_path)
    return hulls.select(list(categories)) if categories else hulls


def _load_all(name_or_path: str | Path) -> HullSet:
    path = Path(name_or_path)
    if str(name_or_path) in BUILTIN_HULL_SETS:
        path = BUILTIN_DIR / f"{name_or_path}.yaml"
        return parse_hulls(path.read_text(), str(name_or_path), source=f"built-in {path.name}")
    if not path.is_absolute() and not path.exists() and (PROJECT_ROOT / path).is_file():
        path = PROJECT_ROOT / path
    if not path.is_file():
        raise HullError(
            f"{name_or_path}: no such hull file and not a built-in hull set "
            f"(built-ins: {', '.join(BUILTIN_HULL_SETS)})"
        )
    return parse_hulls(path.read_text(), path.stem, source=str(path))


def dump_hulls(hulls: HullSet) -> str:
    """The hull set in the file format (flow-style lists, block-style mappings)."""
    lines = ["categories:"]
    for cname, cat in hulls.categories.items():
        lines.append(f"  {cname}:")
        lines.append(f"    keypoints: [{', '.join(cat.keypoints)}]")
        lines.append("    planes:")
        for pname, poly in cat.planes.items():
            lines.append(f"      {pname}: [{', '.join(poly)}]")
    return "\n".join(lines) + "\n"
