"""Fixtures for the PASCAL3D+ tests: 3D class templates and C3DPO-format JSON/image builders.

Templates play the role of each class's mean ``kp_loc_3d`` (the real one cannot be downloaded
here). Frame: x = the object's right, y = up, z = the object's front, metres, ground at y = 0;
"left" / "right" are the object's own sides (x < 0 is its left). Keypoints are given by name so
that the order is taken from the hull file, never assumed.

The JSON builders write entries exactly in the layout of C3DPO's ``pascal3d_{train,val}.json``
(``{"dataset": ..., "data": [entry, ...]}``, 124 global keypoints in C3DPO's class order), with
images written by ``cv2.imwrite`` under a temporary image root.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

# C3DPO's class order and keypoint counts (dataset_configs.P3D_NUM_KEYPOINTS): the 124-vector.
P3D_LAYOUT: tuple[tuple[str, int], ...] = (
    ("aeroplane", 8), ("car", 12), ("tvmonitor", 8), ("sofa", 10), ("motorbike", 10),
    ("diningtable", 12), ("chair", 10), ("bus", 12), ("bottle", 7), ("boat", 7),
    ("bicycle", 11), ("train", 17),
)
N_GLOBAL = sum(n for _, n in P3D_LAYOUT)  # 124

# The reference's keypoint names (shared/reference/c3dpo-and-pascal3d.md), alphabetical.
P3D_KEYPOINTS: dict[str, tuple[str, ...]] = {
    "aeroplane": ("left_elevator", "left_wing", "noselanding", "right_elevator", "right_wing",
                  "rudder_lower", "rudder_upper", "tail"),
    "bicycle": ("head_center", "left_back_wheel", "left_front_wheel", "left_handle",
                "left_pedal_center", "right_back_wheel", "right_front_wheel", "right_handle",
                "right_pedal_center", "seat_back", "seat_front"),
    "boat": ("head", "head_down", "head_left", "head_right", "tail", "tail_left", "tail_right"),
    "bottle": ("body", "body_left", "body_right", "bottom", "bottom_left", "bottom_right",
               "mouth"),
    "bus": ("body_back_left_lower", "body_back_left_upper", "body_back_right_lower",
            "body_back_right_upper", "body_front_left_lower", "body_front_left_upper",
            "body_front_right_lower", "body_front_right_upper", "left_back_wheel",
            "left_front_wheel", "right_back_wheel", "right_front_wheel"),
    "car": ("left_back_trunk", "left_back_wheel", "left_front_light", "left_front_wheel",
            "right_back_trunk", "right_back_wheel", "right_front_light", "right_front_wheel",
            "upper_left_rearwindow", "upper_left_windshield", "upper_right_rearwindow",
            "upper_right_windshield"),
    "chair": ("back_upper_left", "back_upper_right", "leg_lower_left", "leg_lower_right",
              "leg_upper_left", "leg_upper_right", "seat_lower_left", "seat_lower_right",
              "seat_upper_left", "seat_upper_right"),
    "diningtable": ("leg_lower_left", "leg_lower_right", "leg_upper_left", "leg_upper_right",
                    "top_down", "top_left", "top_lower_left", "top_lower_right", "top_right",
                    "top_up", "top_upper_left", "top_upper_right"),
    "motorbike": ("back_seat", "front_seat", "head_center", "headlight_center",
                  "left_back_wheel", "left_front_wheel", "left_handle_center",
                  "right_back_wheel", "right_front_wheel", "right_handle_center"),
    "sofa": ("front_bottom_left", "front_bottom_right", "left_bottom_back", "right_bottom_back",
             "seat_bottom_left", "seat_bottom_right", "seat_top_left", "seat_top_right",
             "top_left_corner", "top_right_corner"),
    "train": ("head_left_bottom", "head_left_top", "head_right_bottom", "head_right_top",
              "head_top", "mid1_left_bottom", "mid1_left_top", "mid1_right_bottom",
              "mid1_right_top", "mid2_left_bottom", "mid2_left_top", "mid2_right_bottom",
              "mid2_right_top", "tail_left_bottom", "tail_left_top", "tail_right_bottom",
              "tail_right_top"),
    "tvmonitor": ("back_bottom_left", "back_bottom_right", "back_top_left", "back_top_right",
                  "front_bottom_left", "front_bottom_right", "front_top_left",
                  "front_top_right"),
}

# Round-table and rectangular-table keypoints of diningtable (never defined together).
TABLE_ROUND = ("top_down", "top_left", "top_right", "top_up")
TABLE_RECT = ("top_lower_left", "top_lower_right", "top_upper_left", "top_upper_right")

Point = tuple[float, float, float]


def _mirror(left: dict[str, Point], swap: tuple[str, str] = ("left", "right")) -> dict[str, Point]:
    """Add the mirror image (x -> -x) of every ``left`` point under the ``right`` name."""
    out = dict(left)
    for name, (x, y, z) in left.items():
        out[name.replace(swap[0], swap[1])] = (-x, y, z)
    return out


def _named_templates() -> dict[str, dict[str, Point]]:
    t: dict[str, dict[str, Point]] = {}
    # Airliner scaled to a 2 m length: low swept wings, tailplane at the fin root, fin above.
    t["aeroplane"] = {
        "noselanding": (0.0, 0.0, 1.0),
        "rudder_lower": (0.0, 0.06, -0.75),
        "tail": (0.0, 0.06, -1.0),
        "rudder_upper": (0.0, 0.40, -0.98),
        **_mirror({"left_wing": (-0.9, -0.02, -0.05), "left_elevator": (-0.3, 0.06, -0.92)}),
    }
    # Hatchback-ish sedan, 4.2 m long, sides with a constant tumblehome (planar sides).
    def car_side(y: float) -> float:  # half-width at height y (wheel centre height 0.33)
        return -(0.9 - 0.15 * (y - 0.33))

    t["car"] = _mirror({
        "left_back_wheel": (car_side(0.33), 0.33, -1.35),
        "left_front_wheel": (car_side(0.33), 0.33, 1.35),
        "left_back_trunk": (car_side(0.95), 0.95, -2.1),
        "left_front_light": (car_side(0.78), 0.78, 2.1),
        "upper_left_rearwindow": (car_side(1.42), 1.42, -0.9),
        "upper_left_windshield": (car_side(1.42), 1.42, 0.45),
    })
    # Monitor: screen 0.6 x 0.44 on a 0.08 m stand, smaller back 0.26 m behind.
    t["tvmonitor"] = _mirror({
        "front_bottom_left": (-0.30, 0.08, 0.13), "front_top_left": (-0.30, 0.52, 0.13),
        "back_bottom_left": (-0.22, 0.14, -0.13), "back_top_left": (-0.22, 0.46, -0.13),
    })
    # Sofa: seat at 0.43 m, backrest leaning back to 0.86 m; sides are the armrest profiles.
    t["sofa"] = _mirror({
        "front_bottom_left": (-0.95, 0.0, 0.45), "seat_bottom_left": (-0.95, 0.43, 0.45),
        "seat_top_left": (-0.95, 0.43, -0.18), "top_left_corner": (-0.95, 0.86, -0.33),
        "left_bottom_back": (-0.95, 0.0, -0.45),
    })
    # Motorbike: hubs 0.2 m apart laterally, seat below the tank / steering head.
    t["motorbike"] = {
        "back_seat": (0.0, 0.80, -0.45), "front_seat": (0.0, 0.80, -0.05),
        "head_center": (0.0, 0.95, 0.40), "headlight_center": (0.0, 0.85, 0.62),
        **_mirror({
            "left_back_wheel": (-0.10, 0.30, -0.70), "left_front_wheel": (-0.10, 0.30, 0.70),
            "left_handle_center": (-0.35, 1.05, 0.30),
        }),
    }
    # Dining table 1.6 x 0.9 x 0.75 m, legs inset 6 cm. The round table (diameter 1.1 m) is a
    # different table: no sample defines both tops (kp_defined), so the union template draws
    # its top 3 cm higher, where a thicker round top would be, to keep the two tops apart.
    t["diningtable"] = _mirror({
        "top_lower_left": (-0.80, 0.75, 0.45), "top_upper_left": (-0.80, 0.75, -0.45),
        "leg_lower_left": (-0.74, 0.0, 0.39), "leg_upper_left": (-0.74, 0.0, -0.39),
        "top_left": (-0.55, 0.78, 0.0),
    })
    t["diningtable"].update({"top_down": (0.0, 0.78, 0.55), "top_up": (0.0, 0.78, -0.55)})
    # Chair: seat 0.46 m high and 0.44 m deep, backrest leaning back by 0.13 m.
    t["chair"] = _mirror({
        "leg_lower_left": (-0.23, 0.0, 0.22), "leg_upper_left": (-0.23, 0.0, -0.22),
        "seat_lower_left": (-0.23, 0.46, 0.22), "seat_upper_left": (-0.23, 0.46, -0.22),
        "back_upper_left": (-0.23, 0.92, -0.35),
    })
    # City bus 12 x 2.5 x 3 m, body from 0.35 m, wheel centres at 0.5 m.
    t["bus"] = _mirror({
        "body_back_left_lower": (-1.25, 0.35, -6.0), "body_back_left_upper": (-1.25, 3.0, -6.0),
        "body_front_left_lower": (-1.25, 0.35, 6.0), "body_front_left_upper": (-1.25, 3.0, 6.0),
        "left_back_wheel": (-1.25, 0.5, -3.5), "left_front_wheel": (-1.25, 0.5, 3.6),
    })
    # Bottle 0.3 m: body radius 4 cm up to the shoulder at 0.2 m, mouth at 0.3 m; "body" and
    # "bottom" are the front-centre points of the shoulder and base circles.
    t["bottle"] = {
        "body": (0.0, 0.20, 0.04), "bottom": (0.0, 0.0, 0.04), "mouth": (0.0, 0.30, 0.0),
        **_mirror({"body_left": (-0.04, 0.20, 0.0), "bottom_left": (-0.04, 0.0, 0.0)}),
    }
    # Motor boat 4 m: V hull, stem from head down to head_down, transom bottom "tail".
    t["boat"] = {
        "head": (0.0, 0.9, 2.0), "head_down": (0.0, 0.1, 1.8), "tail": (0.0, 0.25, -2.0),
        **_mirror({"head_left": (-0.75, 0.85, 1.0), "tail_left": (-0.7, 0.8, -2.0)}),
    }
    # Bicycle 1.7 m: hubs 0.1 m apart, pedals 0.24 m apart, saddle above the steering head.
    t["bicycle"] = {
        "head_center": (0.0, 0.80, 0.38), "seat_front": (0.0, 0.90, -0.10),
        "seat_back": (0.0, 0.90, -0.25),
        **_mirror({
            "left_back_wheel": (-0.05, 0.35, -0.50), "left_front_wheel": (-0.05, 0.35, 0.55),
            "left_pedal_center": (-0.12, 0.28, 0.0), "left_handle": (-0.25, 1.00, 0.30),
        }),
    }
    # Train car 20 m x 3 m x 3.5 m, raked front face (top set back), mid sections at 1/4, 5/8.
    t["train"] = _mirror({
        "head_left_bottom": (-1.5, 0.5, 10.3), "head_left_top": (-1.5, 4.0, 10.0),
        "mid1_left_bottom": (-1.5, 0.5, 5.0), "mid1_left_top": (-1.5, 4.0, 5.0),
        "mid2_left_bottom": (-1.5, 0.5, -2.5), "mid2_left_top": (-1.5, 4.0, -2.5),
        "tail_left_bottom": (-1.5, 0.5, -10.0), "tail_left_top": (-1.5, 4.0, -10.0),
    })
    t["train"]["head_top"] = (0.0, 4.3, 10.0 - 0.3 * 0.3 / 3.5)  # on the raked front plane
    return t


NAMED_TEMPLATES = _named_templates()


def template(category: str, keypoints: tuple[str, ...] | list[str]) -> np.ndarray:
    """``(K_z, 3)`` template of ``category`` in the given keypoint order (a hull's order)."""
    named = NAMED_TEMPLATES[category]
    missing = [k for k in keypoints if k not in named]
    if missing:
        raise KeyError(f"fixture template {category}: no point for {missing}")
    return np.array([named[k] for k in keypoints], dtype=np.float64)


def templates_for(hulls) -> dict[str, np.ndarray]:
    """Templates of every category of a hull set, in its keypoint order."""
    return {name: template(name, cat.keypoints) for name, cat in hulls.categories.items()}


# ---------------------------------------------------------------------------------------------
# C3DPO-format entries


def global_slice(category: str) -> slice:
    """The slice of ``category`` in the 124-vector (C3DPO's layout)."""
    start = 0
    for name, n in P3D_LAYOUT:
        if name == category:
            return slice(start, start + n)
        start += n
    raise KeyError(category)


def rotation_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def project(points: np.ndarray, azimuth: float, elevation: float, scale: float,
            centre: tuple[float, float]) -> np.ndarray:
    """Orthographic camera-frame keypoints ``(K, 3)`` [u, v, depth] in source pixels.

    Template points are rotated about the vertical, tilted by the elevation, flipped to the
    image's y-down frame and scaled; x-y are then the image position, z the depth (pixels).
    """
    rotated = (rotation_x(elevation) @ rotation_y(azimuth) @ points.T).T
    cam = rotated * np.array([1.0, -1.0, -1.0]) * scale
    cam[:, 0] += centre[0]
    cam[:, 1] += centre[1]
    return cam


def make_entry(
    category: str,
    kp_3d_local: np.ndarray,
    vis_local: np.ndarray,
    image_path: str,
    defined_local: np.ndarray | None = None,
    bbox: list[float] | None = None,
    path_field: str = "image_path",
    kp_2d_local: np.ndarray | None = None,
) -> dict:
    """One C3DPO-format entry: local ``(K_z, 3)`` keypoints scattered into the 124-vector.

    ``kp_loc`` is the x-y of ``kp_loc_3d`` unless ``kp_2d_local`` is given; ``bbox`` defaults
    to the tight box of the visible keypoints. Keypoints of other classes are zero.
    """
    sl = global_slice(category)
    k = sl.stop - sl.start
    defined_local = np.ones(k, bool) if defined_local is None else np.asarray(defined_local)
    kp_2d_local = kp_3d_local[:, :2] if kp_2d_local is None else kp_2d_local
    kp_loc = np.zeros((2, N_GLOBAL))
    kp_loc_3d = np.zeros((3, N_GLOBAL))
    kp_vis = np.zeros(N_GLOBAL)
    class_mask = np.zeros(N_GLOBAL)
    kp_defined = np.zeros(N_GLOBAL)
    kp_loc[:, sl] = np.where(defined_local, kp_2d_local.T, 0.0)
    kp_loc_3d[:, sl] = np.where(defined_local, kp_3d_local.T, 0.0)
    kp_vis[sl] = vis_local & defined_local
    class_mask[sl] = 1
    kp_defined[sl] = defined_local
    if bbox is None:
        pts = kp_2d_local[np.asarray(vis_local, bool) & defined_local]
        lo, hi = pts.min(0), pts.max(0)
        bbox = [float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1])]
    return {
        "kp_loc": kp_loc.tolist(),
        "kp_vis": kp_vis.tolist(),
        "kp_loc_3d": kp_loc_3d.tolist(),
        "class_mask": class_mask.tolist(),
        "kp_defined": kp_defined.tolist(),
        "p3d_info": {"p3d_class": category, "bbox": [float(b) for b in bbox]},
        path_field: image_path,
    }


def coordinate_image(height: int, width: int) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB image whose pixel (u, v) is (u mod 256, v mod 256, 200)."""
    v, u = np.mgrid[0:height, 0:width]
    return np.stack([u % 256, v % 256, np.full_like(u, 200)], axis=-1).astype(np.uint8)


def write_image(root: Path, rel: str, rgb: np.ndarray) -> None:
    """Write an RGB image with cv2.imwrite (BGR on disk) under ``root``."""
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]))


def write_json(path: Path, entries: list[dict], dataset: str = "pascal3d") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"dataset": dataset, "data": entries}))
    return path


def sample_entry(
    category: str,
    keypoints: tuple[str, ...],
    image_rel: str,
    azimuth: float = 0.6,
    elevation: float = 0.3,
    scale: float = 40.0,
    centre: tuple[float, float] = (80.0, 60.0),
    vis_local: np.ndarray | None = None,
    defined_local: np.ndarray | None = None,
) -> tuple[dict, np.ndarray]:
    """An entry of ``category`` posed by (azimuth, elevation); returns it and local kp_loc_3d."""
    kp3 = project(template(category, keypoints), azimuth, elevation, scale, centre)
    vis = np.ones(len(keypoints), bool) if vis_local is None else np.asarray(vis_local, bool)
    return make_entry(category, kp3, vis, image_rel, defined_local), kp3


def table_defined(keypoints: tuple[str, ...], round_table: bool) -> np.ndarray:
    """kp_defined of a round (round-top keypoints) or rectangular table (corner keypoints)."""
    drop = TABLE_RECT if round_table else TABLE_ROUND
    return np.array([k not in drop for k in keypoints])


def annotated_visibility(planes: np.ndarray, kp3: np.ndarray, height: int, width: int,
                         defined: np.ndarray | None = None) -> np.ndarray:
    """``(K,)`` bool visibility as an annotator marks it: inside the image and not behind a
    plane of the hull (z-buffer of the posed template, 2 % depth tolerance)."""
    from pipeline.ops.raster import render_planar_maps

    defined = np.ones(len(kp3), bool) if defined is None else np.asarray(defined, bool)
    maps = render_planar_maps(kp3[None, :, :2], kp3[None, :, 2], planes, height, width,
                              valid=defined[None], return_masks=False)
    u = np.round(kp3[:, 0]).astype(int)
    v = np.round(kp3[:, 1]).astype(int)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    depth = np.full(len(kp3), np.inf)
    depth[inside] = maps.depth[0, v[inside], u[inside]]
    tol = 0.02 * float(np.ptp(kp3[defined, 2]))
    return inside & defined & (kp3[:, 2] <= depth + tol)


class SmallDataset(NamedTuple):
    train_json: Path
    val_json: Path
    image_root: Path
    train: list[dict]
    val: list[dict]


# (class, azimuth, elevation, object scale px, image (H, W), path field, image format, table kind)
TRAIN_SPECS = (
    ("car", 0.7, 0.35, 22.0, (120, 160), "image_path", "png", None),
    ("car", -2.3, 0.25, 18.0, (100, 140), "file_name", "jpg", None),
    ("car", 1.9, 0.4, 25.0, (140, 180), "image_path", "png", None),
    ("car", -0.4, 0.2, 20.0, (120, 160), "image_path", "jpg", None),
    ("chair", 0.6, 0.4, 90.0, (120, 120), "image_path", "png", None),
    ("chair", -0.9, 0.3, 80.0, (110, 130), "file_name", "png", None),
    ("chair", 2.6, 0.5, 70.0, (100, 100), "image_path", "jpg", None),
    ("diningtable", 0.5, 0.5, 50.0, (120, 160), "image_path", "png", "rect"),
    ("diningtable", -1.1, 0.4, 45.0, (120, 160), "image_path", "png", "round"),
    ("diningtable", 2.2, 0.6, 55.0, (130, 170), "file_name", "jpg", "rect"),
    ("boat", 0.8, 0.3, 20.0, (120, 160), "image_path", "png", None),
)
VAL_SPECS = (
    ("car", 0.3, 0.3, 24.0, (120, 160), "image_path", "png", None),
    ("chair", -0.5, 0.35, 85.0, (120, 120), "image_path", "png", None),
    ("car", 2.8, 0.2, 20.0, (110, 150), "file_name", "png", None),
    ("diningtable", 0.9, 0.45, 50.0, (120, 160), "image_path", "png", "rect"),
    ("chair", 1.4, 0.3, 75.0, (100, 120), "image_path", "png", None),
)


def build_entries(specs, hulls, root: Path, prefix: str, seed: int = 0) -> list[dict]:
    """Entries (and their images under ``root``) for ``specs``; visibility from a z-buffer."""
    rng = np.random.default_rng(seed)
    entries = []
    for i, (cls, az, el, scale, (h, w), field, fmt, table) in enumerate(specs):
        cat = hulls[cls]
        kp = cat.keypoints
        defined = table_defined(kp, table == "round") if table else np.ones(len(kp), bool)
        centre = (w / 2 + rng.uniform(-8, 8), h / 2 + rng.uniform(-6, 6))
        kp3 = project(template(cls, kp), az, el, scale, centre)
        kp3[:, 2] += rng.uniform(-50, 50)  # arbitrary depth origin, as in camera coordinates
        vis = annotated_visibility(cat.local_planes(), kp3, h, w, defined)
        rel = f"{prefix}/{cls}_{i:02d}.{fmt}"
        entries.append(make_entry(cls, kp3, vis, rel, defined, path_field=field))
        image = (rng.random((h, w, 3)) * 60 + 70).astype(np.uint8)
        write_image(root, rel, image)
    return entries


def small_dataset(base: Path, hulls) -> SmallDataset:
    """car, chair, diningtable (rectangular and round) and a boat: train and val JSON files in
    C3DPO's format, images under ``base/images``. ``hulls`` must hold these classes."""
    root = base / "images"
    train = build_entries(TRAIN_SPECS, hulls, root, "train", seed=1)
    val = build_entries(VAL_SPECS, hulls, root, "val", seed=2)
    return SmallDataset(write_json(base / "pascal3d_train.json", train),
                        write_json(base / "pascal3d_val.json", val), root, train, val)


def generated_dataset(
    base: Path,
    hulls,
    n_train: int,
    n_val: int,
    image_hw: tuple[int, int] = (240, 320),
    n_images: int = 24,
    seed: int = 0,
) -> SmallDataset:
    """``n_train`` / ``n_val`` entries cycling over every class of ``hulls`` (all 12 for the
    built-in ``pascal3d`` hulls) in random poses, written as C3DPO's JSON files. Entries share
    ``n_images`` noise JPEGs (objects drawn over a common background, as real photographs
    hold several), so thousands of entries cost little disk; the visibility comes from the
    posed template's z-buffer. For the smoke test and the prepare memory benchmark."""
    rng = np.random.default_rng(seed)
    root = base / "images"
    h, w = image_hw
    rels = [f"shared/{i:03d}.jpg" for i in range(n_images)]
    for rel in rels:
        write_image(root, rel, (rng.random((h, w, 3)) * 120 + 60).astype(np.uint8))
    classes = list(hulls.category_names)

    def entries(n: int) -> list[dict]:
        out = []
        for i in range(n):
            cls = classes[i % len(classes)]
            cat = hulls[cls]
            kp = cat.keypoints
            defined = (
                table_defined(kp, bool(rng.integers(2))) if cls == "diningtable"
                else np.ones(len(kp), bool)
            )
            scale = min(h, w) * rng.uniform(0.25, 0.4)
            centre = (w / 2 + rng.uniform(-0.15, 0.15) * w, h / 2 + rng.uniform(-0.1, 0.1) * h)
            az, el = rng.uniform(-np.pi, np.pi), rng.uniform(0.1, 0.6)
            kp3 = project(template(cls, kp), az, el, scale, centre)
            kp3[:, 2] += rng.uniform(-50, 50)
            vis = annotated_visibility(cat.local_planes(), kp3, h, w, defined)
            lo = np.clip(kp3[defined, :2].min(0), 0, [w - 1, h - 1])
            hi = np.clip(kp3[defined, :2].max(0), 0, [w - 1, h - 1])
            box = [*lo.tolist(), *np.maximum(hi - lo, 4.0).tolist()]  # the whole object's box
            out.append(make_entry(cls, kp3, vis, rels[i % n_images], defined, bbox=box))
        return out

    train, val = entries(n_train), entries(n_val)
    return SmallDataset(write_json(base / "pascal3d_train.json", train),
                        write_json(base / "pascal3d_val.json", val), root, train, val)
