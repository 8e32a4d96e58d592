"""3D templates for hull validation: ``{category: (k_z, 3)}`` in the category's keypoint order.

A template file is JSON, keyed by names so that keypoint order cannot be confused::

    {"car": {"left_back_trunk": [x, y, z], ...}, ...}

The built-in synthetic categories have their templates in :mod:`pipeline.synth.templates`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.errors import UserError
from pipeline.hulls.model import HullSet


def load_templates(path: str | Path, hulls: HullSet) -> dict[str, np.ndarray]:
    """Read a name-keyed JSON template file for the categories of ``hulls`` it covers."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{path}: template file not found") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: not valid JSON (line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: expected an object {{category: {{keypoint: [x, y, z]}}}}")
    out = {}
    for name, cat in hulls.categories.items():
        if name not in data:
            continue
        entry = data[name]
        if not isinstance(entry, dict):
            raise UserError(f"{path}: {name}: expected an object keypoint -> [x, y, z]")
        missing = [k for k in cat.keypoints if k not in entry]
        if missing:
            raise UserError(f"{path}: {name}: missing keypoint {missing[0]}")
        rows = []
        for k in cat.keypoints:
            v = entry[k]
            if not (
                isinstance(v, list) and len(v) == 3 and all(isinstance(x, int | float) for x in v)
            ):
                raise UserError(f"{path}: {name}.{k}: expected [x, y, z] numbers, got {v!r}")
            rows.append(v)
        out[name] = np.asarray(rows, dtype=np.float64)
    return out


def write_templates(path: str | Path, hulls: HullSet, templates: dict[str, np.ndarray]) -> None:
    """Write templates in the name-keyed JSON format."""
    data = {
        name: {k: [float(x) for x in templates[name][i]] for i, k in enumerate(cat.keypoints)}
        for name, cat in hulls.categories.items()
        if name in templates
    }
    Path(path).write_text(json.dumps(data, indent=1) + "\n")


def builtin_templates(hulls: HullSet) -> dict[str, np.ndarray]:
    """Templates of the synthetic generator for categories whose keypoints match it exactly."""
    from pipeline.synth import templates as synth_templates

    out = {}
    for name, cat in hulls.categories.items():
        if name in synth_templates.CATEGORIES and tuple(synth_templates.KEYPOINTS[name]) == tuple(
            cat.keypoints
        ):
            out[name] = synth_templates.template(name)
    return out
