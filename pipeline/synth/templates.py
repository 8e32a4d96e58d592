"""3D templates and linear shape bases of the synthetic categories.

Conventions (they hold for every function in this module):

* Canonical template frame: x = the object's right, y = up, z = the object's front, in metres
  (real-world proportions), the ground at y = 0 and the object centred on x = 0. "Left" and
  "right" are the object's own sides, so this frame is *left-handed* in the physical sense;
  :mod:`pipeline.synth.camera` maps it to the (right-handed) camera frame with a y flip, and
  the rendered objects are physically correct, not mirror images.
* Shapes are row vectors ``(K, 3)`` or ``(N, K, 3)`` over the category's keypoints in the
  order of :data:`KEYPOINTS` (the order of the built-in hull set ``synthetic``).
* A shape basis ``(D, K, 3)`` holds D deformation modes in metres per unit coefficient; a
  sampled shape is ``template + alpha @ basis`` with ``alpha ~ scale * clip(N(0, 1), -2, 2)``.

Every shape is an *affine* function of a few named parameters (widths, heights, lengths), so
the basis (the parameter deltas of each mode) is exact and any coefficients give the same
kind of shape. Each plane of the ``synthetic`` hulls stays exactly planar for every
coefficient vector: shapes are left/right mirror symmetric, every plane over mirror pairs is
spanned by two segments parallel to x, and every one-sided plane (car, chair and sofa sides,
table and tv sides) keeps its points on a fixed plane (the car's tumblehome ``x = W - t (y -
r)`` with a constant slope ``t``; table and tv sides are spanned by two parallel segments).
The mode sizes keep every polygon simple and the backrests leaning back for coefficients
within the +-2 clip.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = [
    "CATEGORIES",
    "KEYPOINTS",
    "MODES",
    "sample_coefficients",
    "sample_shapes",
    "shape_basis",
    "template",
]

ALPHA_CLIP = 2.0  # coefficients are clipped to +-ALPHA_CLIP standard deviations (before scale)

KEYPOINTS: dict[str, tuple[str, ...]] = {
    "car": (
        "left_back_trunk", "left_back_wheel", "left_front_light", "left_front_wheel",
        "right_back_trunk", "right_back_wheel", "right_front_light", "right_front_wheel",
        "upper_left_rearwindow", "upper_left_windshield", "upper_right_rearwindow",
        "upper_right_windshield",
    ),
    "chair": (
        "back_upper_left", "back_upper_right", "leg_lower_left", "leg_lower_right",
        "leg_upper_left", "leg_upper_right", "seat_lower_left", "seat_lower_right",
        "seat_upper_left", "seat_upper_right",
    ),
    "diningtable": (
        "leg_lower_left", "leg_lower_right", "leg_upper_left", "leg_upper_right",
        "top_lower_left", "top_lower_right", "top_upper_left", "top_upper_right",
    ),
    "tvmonitor": (
        "back_bottom_left", "back_bottom_right", "back_top_left", "back_top_right",
        "front_bottom_left", "front_bottom_right", "front_top_left", "front_top_right",
    ),
    "sofa": (
        "front_bottom_left", "front_bottom_right", "left_bottom_back", "right_bottom_back",
        "seat_bottom_left", "seat_bottom_right", "seat_top_left", "seat_top_right",
        "top_left_corner", "top_right_corner",
    ),
}
CATEGORIES: tuple[str, ...] = tuple(KEYPOINTS)

Params = dict[str, float]
Points = dict[str, tuple[float, float, float]]


def _mirror(side: dict[str, tuple[float, float, float]], left: str, right: str) -> Points:
    """Left-side points ``name -> (half-width, y, z)`` to both sides (x = -hw left, +hw right)."""
    out: Points = {}
    for name, (hw, y, z) in side.items():
        out[name.replace("{s}", left)] = (-hw, y, z)
        out[name.replace("{s}", right)] = (hw, y, z)
    return out


# --- car: a box-like body with a cabin; sides lean in (tumblehome) -------------------------
_CAR_TUMBLEHOME = 0.15  # constant slope of the sides: half-width W - t * (y - wheel height)


def _car(p: Params) -> Points:
    def hw(y: float) -> float:
        return p["W"] - _CAR_TUMBLEHOME * (y - p["r"])

    side = {
        "{s}_back_trunk": (hw(p["hb"]), p["hb"], -p["Lb"]),
        "{s}_back_wheel": (hw(p["r"]), p["r"], -p["wb"]),
        "{s}_front_light": (hw(p["hf"]), p["hf"], p["Lf"]),
        "{s}_front_wheel": (hw(p["r"]), p["r"], p["wb"]),
        "upper_{s}_rearwindow": (hw(p["H"]), p["H"], p["zr"]),
        "upper_{s}_windshield": (hw(p["H"]), p["H"], p["zw"]),
    }
    return _mirror(side, "left", "right")


_CAR_MEAN = {"W": 0.9, "r": 0.33, "hb": 0.95, "hf": 0.78, "Lb": 2.1, "Lf": 2.1, "wb": 1.35,
             "H": 1.45, "zr": -0.95, "zw": 0.45}
_CAR_MODES = {
    "length": {"Lb": 0.22, "Lf": 0.22, "wb": 0.14, "zr": -0.08, "zw": 0.08},
    "roof_height": {"H": 0.1},
    "cabin_position": {"zr": 0.15, "zw": 0.15},
    "windshield_slope": {"zw": 0.15, "zr": -0.06},
    "width": {"W": 0.06},
    "body_height": {"hb": 0.07, "hf": 0.06},
    "hatchback": {"hb": 0.08, "zr": -0.18},
}


# --- chair: seat, leaning backrest, splayed legs; side polygons are L-shaped ---------------
def _chair(p: Params) -> Points:
    w = p["W"]
    side = {
        "back_upper_{s}": (w, p["hs"] + p["hback"], p["zb"] - p["lean"]),
        "leg_lower_{s}": (w, 0.0, p["zf"] + p["splay_f"]),
        "leg_upper_{s}": (w, 0.0, p["zb"] - p["splay_b"]),
        "seat_lower_{s}": (w, p["hs"], p["zf"]),
        "seat_upper_{s}": (w, p["hs"], p["zb"]),
    }
    return _mirror(side, "left", "right")


_CHAIR_MEAN = {"W": 0.23, "zf": 0.22, "zb": -0.22, "hs": 0.46, "hback": 0.46, "lean": 0.13,
               "splay_f": 0.03, "splay_b": 0.07}
_CHAIR_MODES = {
    "seat_height": {"hs": 0.05},
    "back_height": {"hback": 0.09},
    "back_lean": {"lean": 0.045},
    "seat_depth": {"zf": 0.035, "zb": -0.035},
    "width": {"W": 0.035},
    "leg_splay": {"splay_f": 0.012, "splay_b": 0.025},
}


# --- dining table: rectangular top, legs (slightly inset) -----------------------------------
def _diningtable(p: Params) -> Points:
    lw, ld = p["W"] - p["inset"], p["D"] - p["inset"]
    side = {
        "leg_lower_{s}": (lw, 0.0, ld),
        "leg_upper_{s}": (lw, 0.0, -ld),
        "top_lower_{s}": (p["W"], p["h"], p["D"]),
        "top_upper_{s}": (p["W"], p["h"], -p["D"]),
    }
    return _mirror(side, "left", "right")


_TABLE_MEAN = {"W": 0.8, "D": 0.45, "h": 0.75, "inset": 0.06}
_TABLE_MODES = {
    "width": {"W": 0.14},
    "depth": {"D": 0.08},
    "height": {"h": 0.06},
    "leg_inset": {"inset": 0.025},
}


# --- tv monitor: screen and a (tapered, possibly offset) back; a frustum ----------------------
def _tvmonitor(p: Params) -> Points:
    y0 = p["stand"]
    ymid = y0 + p["Hf"]
    side = {
        "front_bottom_{s}": (p["Wf"], y0, 0.0),
        "front_top_{s}": (p["Wf"], y0 + 2 * p["Hf"], 0.0),
        "back_bottom_{s}": (p["Wb"], ymid - p["Hb"] + p["oy"], -p["d"]),
        "back_top_{s}": (p["Wb"], ymid + p["Hb"] + p["oy"], -p["d"]),
    }
    return _mirror(side, "left", "right")


_TV_MEAN = {"stand": 0.08, "Wf": 0.3, "Hf": 0.22, "Wb": 0.22, "Hb": 0.16, "d": 0.26, "oy": -0.02}
_TV_MODES = {
    "width": {"Wf": 0.045, "Wb": 0.035},
    "height": {"Hf": 0.03, "Hb": 0.022},
    "depth": {"d": 0.06},
    "taper": {"Wb": 0.04, "Hb": 0.03},
    "back_offset": {"oy": 0.025},
}


# --- sofa: front, seat, leaning backrest and back; side polygons are L-shaped --------------
def _sofa(p: Params) -> Points:
    w = p["W"]
    side = {
        "front_bottom_{s}": (w, 0.0, p["F"]),
        "{s}_bottom_back": (w, 0.0, p["zbb"]),
        "seat_bottom_{s}": (w, p["hs"], p["F"]),
        "seat_top_{s}": (w, p["hs"], p["F"] - p["ds"]),
        "top_{s}_corner": (w, p["ht"], p["zt"]),
    }
    return _mirror(side, "left", "right")


_SOFA_MEAN = {"W": 0.95, "F": 0.45, "hs": 0.43, "ds": 0.63, "ht": 0.86, "zt": -0.33,
              "zbb": -0.46}
_SOFA_MODES = {
    "width": {"W": 0.18},
    "seat_depth": {"F": 0.055, "ds": 0.055},
    "backrest_height": {"ht": 0.06},
    "seat_height": {"hs": 0.035},
    "back_lean": {"zt": -0.03},
    "back_depth": {"zt": -0.025, "zbb": -0.04},
}

_SPECS: dict[str, tuple[Callable[[Params], Points], Params, dict[str, Params]]] = {
    "car": (_car, _CAR_MEAN, _CAR_MODES),
    "chair": (_chair, _CHAIR_MEAN, _CHAIR_MODES),
    "diningtable": (_diningtable, _TABLE_MEAN, _TABLE_MODES),
    "tvmonitor": (_tvmonitor, _TV_MEAN, _TV_MODES),
    "sofa": (_sofa, _SOFA_MEAN, _SOFA_MODES),
}

MODES: dict[str, tuple[str, ...]] = {c: tuple(spec[2]) for c, spec in _SPECS.items()}
"""Names of the deformation modes of each category, in basis order."""


def _spec(category: str):
    try:
        return _SPECS[category]
    except KeyError:
        raise ValueError(
            f"no synthetic template for category {category!r}; "
            f"expected one of {', '.join(CATEGORIES)}"
        ) from None


def _shape(category: str, params: Params) -> np.ndarray:
    """``(K, 3)`` float64 keypoints of ``category`` for the named parameters."""
    build, _, _ = _spec(category)
    points = build(params)
    return np.array([points[k] for k in KEYPOINTS[category]], dtype=np.float64)


def template(category: str) -> np.ndarray:
    """Mean shape of ``category``: ``(K, 3)`` float64 in the canonical frame, metres."""
    _, mean, _ = _spec(category)
    return _shape(category, mean)


def shape_basis(category: str) -> np.ndarray:
    """Deformation modes of ``category``: ``(D, K, 3)`` float64, metres per unit coefficient.

    Mode ``d`` is the change of the template when the parameters move by the mode's deltas
    (names in :data:`MODES`); the shape is affine in its parameters, so this is exact.
    """
    _, mean, modes = _spec(category)
    base = _shape(category, mean)
    rows = []
    for deltas in modes.values():
        params = dict(mean)
        for key, delta in deltas.items():
            params[key] += delta
        rows.append(_shape(category, params) - base)
    return np.stack(rows)


def sample_coefficients(
    category: str, n: int, rng: np.random.Generator, scale: float = 1.0
) -> np.ndarray:
    """``(n, D)`` float64 shape coefficients ``scale * clip(N(0, 1), -2, 2)``."""
    d = len(_spec(category)[2])
    return scale * np.clip(rng.standard_normal((n, d)), -ALPHA_CLIP, ALPHA_CLIP)


def sample_shapes(
    category: str, n: int, rng: np.random.Generator, scale: float = 1.0
) -> np.ndarray:
    """``n`` random shapes ``(n, K, 3)`` float64: template plus clipped Gaussian deformations.

    Args:
        category: one of :data:`CATEGORIES`.
        n: number of shapes.
        rng: the random generator (consumed: ``n * D`` standard normals).
        scale: standard deviation of the coefficients (0 gives the template); the +-2 clip
            scales with it, and only ``scale <= 1`` keeps the guarantees of the module docstring.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    alpha = sample_coefficients(category, n, rng, scale)  # (n, D)
    basis = shape_basis(category)  # (D, K, 3)
    return template(category)[None] + np.einsum("nd,dkc->nkc", alpha, basis)
