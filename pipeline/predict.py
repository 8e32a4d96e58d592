"""Prediction on arbitrary images: load a self-describing checkpoint, crop, predict, map back.

Notebook use::

    from pipeline.predict import load_model, read_image
    model = load_model("models/r3/model.pt")          # knows its hull set and image size
    image = read_image("car.jpg")                      # (H, W, 3) uint8 RGB
    result = model.predict([image], ["car"])           # boxes=None: the whole image
    result.keypoints_2d[0]                             # (k_z, 2) source pixels

Cropping follows :mod:`pipeline.data.pascal3d` (the rule prepare uses): a square window of
side ``round(enlarge * max(w, h))`` around the box centre, zero padded where it leaves the
image, resized to the model's image size (area averaging when shrinking, bilinear when
enlarging). Without a box the window is the square of side ``max(H, W)`` around the image
centre (``enlarge = 1``), so an image of the model's size is used as is (the synthetic data).

Outputs per image ``i`` of category ``z`` (``k_z`` local keypoints, hull order):

- ``keypoints_2d[i]`` ``(k_z, 2)``: source-image pixels (OpenCV centres);
- ``visibility[i]`` ``(k_z,)``: the keypoint is a vertex of a plane that is not occluded in
  the lifted hull, with the depth direction that best agrees with the predicted segmentation
  (:func:`pipeline.pseudo.visibility.estimate_visibility`); ``depth_direction[i]`` is that
  direction (+1 as predicted, -1 reversed);
- ``keypoints_3d[i]`` ``(k_z, 3)``: camera frame in source pixel units (C3DPO's protocol as in
  ``pph evaluate``, :func:`pipeline.eval.evaluation.keypoints_px`: x, y = the 2D estimate,
  z = the lifted depth scaled to source pixels);
- ``keypoints_3d_lifted[i]`` ``(k_z, 3)``: the lifter's own camera-frame output (x, y its
  reprojection, not the 2D estimate), source pixel units;
- ``canonical_3d[i]`` ``(k_z, 3)``: the lifter's canonical-frame shape (network units);
- ``segmentation[i]`` ``(H, W)`` uint8 class map in source pixels (0 background, global
  plane ``p`` -> ``p + 1``, see :mod:`pipeline`); ``segmentation_network[i]`` the network's map;
- with ``mc > 0``: ``certain[i]`` ``(H, W)`` bool and ``p_value[i]`` ``(H, W)`` float32
  (MC-dropout Welch test, :func:`pipeline.train.engine.mc_predict`), in source pixels.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from tqdm import tqdm

from pipeline.data.pascal3d import (
    MAX_CROP_RATIO,
    CropWindow,
    checked_window,
    crop_image,
    crop_window,
)
from pipeline.errors import DataError, UserError
from pipeline.eval.evaluation import keypoints_px
from pipeline.hulls import HullSet, load_hulls
from pipeline.nets import ModelArgs, PPHNet, build_model
from pipeline.ops.coords import points3d_to_pixels
from pipeline.train.checkpoint import load_checkpoint
from pipeline.train.engine import image_tensor

__all__ = [
    "IMAGE_SUFFIXES",
    "MAX_CROP_RATIO",
    "PPHPredictor",
    "PredictionResult",
    "check_options",
    "load_model",
    "read_image",
    "window_for",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")


def read_image(path: str | Path) -> np.ndarray:
    """Read any image OpenCV decodes as ``(H, W, 3)`` uint8 RGB (grey, RGBA, 16 bit converted).

    Raises :class:`DataError` (one line naming the file) when missing or not decodable.
    """
    path = Path(path)
    try:
        raw = np.frombuffer(path.read_bytes(), np.uint8)
    except FileNotFoundError:
        raise DataError(f"{path}: file not found") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror or type(exc).__name__})") from None
    img = _decode(raw, cv2.IMREAD_COLOR)  # grey, RGBA and 16-bit files come out as 8-bit BGR
    if img is None:
        unchanged = _decode(raw, cv2.IMREAD_UNCHANGED)  # decodes float TIFFs, which COLOR does not
        why = "not a readable image (corrupt or not an image file)"
        if unchanged is not None and unchanged.dtype not in (np.uint8, np.uint16):
            why = f"{unchanged.dtype} pixels are not supported; expected an 8- or 16-bit image"
        raise DataError(f"{path}: {why}")
    return np.ascontiguousarray(img[..., ::-1])


def _decode(raw: np.ndarray, flags: int) -> np.ndarray | None:
    """``cv2.imdecode`` without its log lines; None for nothing decoded."""
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        img = cv2.imdecode(raw, flags) if raw.size else None
    except cv2.error:
        img = None
    finally:
        cv2.utils.logging.setLogLevel(level)
    return img if img is not None and img.size else None


def as_rgb(img: np.ndarray, where: str = "image") -> np.ndarray:
    """An in-memory uint8 ``(H, W)``, ``(H, W, 1|3|4)`` array in grey / RGB(A) order -> RGB."""
    img = np.asarray(img)
    if img.dtype != np.uint8:
        raise DataError(f"{where}: expected uint8 pixels, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        return np.ascontiguousarray(img[..., :3])
    raise DataError(
        f"{where}: unsupported image shape {img.shape}; expected (H, W) or (H, W, 1|3|4)"
    )


def window_for(
    shape: tuple[int, ...], size: int, box: Sequence[float] | None, enlarge: float
) -> CropWindow:
    """The crop window of an image of ``shape (H, W, ...)``; ``box`` is ``(x0, y0, x1, y1)``
    in source pixels (None: the whole image, no enlargement).

    Raises :class:`UserError` for a box that is empty, not finite, outside the image, or whose
    crop would be longer than :data:`MAX_CROP_RATIO` times the image's longer side.
    """
    h, w = shape[:2]
    if box is None:
        return crop_window(np.array([0.0, 0.0, w, h]), 1.0, size)
    x0, y0, x1, y1 = (float(v) for v in box)
    if not (x1 > x0 and y1 > y0) or not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
        raise UserError(f"bbox: expected x0,y0,x1,y1 with x1 > x0 and y1 > y0, got {list(box)}")
    window, problem = checked_window(np.array([x0, y0, x1 - x0, y1 - y0]), enlarge, size, h, w)
    if problem:
        raise UserError(f"bbox: {[x0, y0, x1, y1]} {problem}")
    return window


def check_options(
    *, mc: int = 0, alpha: float = 0.05, enlarge: float | None = None, prefix: str = ""
) -> None:
    """Raise :class:`UserError` naming the option (``prefix`` + name) for an MC pass count,
    test level or crop enlargement that no prediction can use."""
    if mc != 0 and mc < 2:
        raise UserError(
            f"{prefix}mc: expected 0 (off) or at least 2 passes (the Welch test compares "
            f"two or more), got {mc}"
        )
    if not 0 < alpha < 1:
        raise UserError(f"{prefix}alpha: expected a level in (0, 1), got {alpha}")
    if enlarge is not None and not (math.isfinite(enlarge) and enlarge > 0):
        raise UserError(f"{prefix}enlarge: expected a finite factor > 0, got {enlarge}")


def segmentation_to_source(
    seg: np.ndarray, window: CropWindow, height: int, width: int, fill: float = 0
) -> np.ndarray:
    """A network-resolution map ``(S, S)`` -> ``(height, width)`` source map (nearest)."""
    s = window.scale
    tx = (0.5 - window.x0) / s - 0.5
    ty = (0.5 - window.y0) / s - 0.5
    m = np.array([[1.0 / s, 0.0, tx], [0.0, 1.0 / s, ty]])
    return cv2.warpAffine(
        np.ascontiguousarray(seg),
        m,
        (width, height),
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=fill,
    )


@dataclass
class PredictionResult:
    """Predictions for N images, per-image arrays in the category's local keypoint order."""

    categories: list[str]
    image_shapes: list[tuple[int, int]]  # (H, W) of each source image
    windows: list[CropWindow]  # the crop of each image (x0, y0, side, size)
    keypoint_names: list[list[str]]
    keypoints_2d: list[np.ndarray]  # (k_z, 2) float64 source pixels
    keypoints_2d_network: list[np.ndarray]  # (k_z, 2) float64 network pixels
    visibility: list[np.ndarray]  # (k_z,) bool
    depth_direction: np.ndarray  # (N,) int8
    keypoints_3d: list[np.ndarray]  # (k_z, 3) float64 camera frame, source pixel units
    keypoints_3d_lifted: list[np.ndarray]  # (k_z, 3) float64 the lifter's own x, y, z, source px
    canonical_3d: list[np.ndarray]  # (k_z, 3) float32 canonical frame, network units
    segmentation: list[np.ndarray | None]  # (H, W) uint8 source pixels, None without T_S
    segmentation_network: list[np.ndarray | None]  # (S, S) uint8
    certain: list[np.ndarray] | None = None  # (H, W) bool, with mc > 0
    p_value: list[np.ndarray] | None = None  # (H, W) float32, with mc > 0
    extra: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.categories)


class PPHPredictor:
    """A trained model with its hull set, categories and image size (see :func:`load_model`)."""

    def __init__(
        self,
        net: PPHNet,
        hulls: HullSet,
        image_size: int,
        bbox_enlarge: float = 1.1,
        device: str = "cpu",
        source: str = "",
    ) -> None:
        self.net = net.eval()
        self.hulls = hulls
        self.image_size = image_size
        self.bbox_enlarge = bbox_enlarge
        self.device = device
        self.source = source

    @property
    def categories(self) -> tuple[str, ...]:
        return self.hulls.category_names

    def __repr__(self) -> str:
        return (
            f"PPHPredictor({self.source or 'model'}: hulls {self.hulls.name!r}, categories "
            f"{list(self.categories)}, image size {self.image_size})"
        )

    def window(
        self, shape: tuple[int, ...], box: Sequence[float] | None, enlarge: float | None = None
    ) -> CropWindow:
        """:func:`window_for` at this model's input size; ``enlarge`` defaults to the
        checkpoint's ``bbox_enlarge``."""
        factor = self.bbox_enlarge if enlarge is None else enlarge
        return window_for(shape, self.image_size, box, factor)

    def prepare(
        self,
        images: Sequence[np.ndarray],
        boxes: Sequence[Sequence[float] | None] | None = None,
        enlarge: float | None = None,
    ) -> tuple[np.ndarray, list[CropWindow]]:
        """Crop and resize: ``(N, S, S, 3)`` uint8 network inputs and their windows."""
        enlarge = self.bbox_enlarge if enlarge is None else enlarge
        check_options(enlarge=enlarge)
        if boxes is not None and len(boxes) != len(images):
            raise UserError(f"boxes: {len(boxes)} boxes for {len(images)} images")
        s = self.image_size
        out = np.empty((len(images), s, s, 3), np.uint8)
        windows = []
        for i, img in enumerate(images):
            img = np.asarray(img)
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                img = as_rgb(img, f"images[{i}]")
            win = self.window(img.shape, None if boxes is None else boxes[i], enlarge)
            out[i] = crop_image(img, win)
            windows.append(win)
        return out, windows

    @torch.no_grad()
    def predict(
        self,
        images: Sequence[np.ndarray],
        categories: Sequence[str] | str,
        boxes: Sequence[Sequence[float] | None] | None = None,
        enlarge: float | None = None,
        mc: int = 0,
        alpha: float = 0.05,
        batch_size: int = 32,
        progress: bool = False,
        seed: int | None = 0,
    ) -> PredictionResult:
        """Predict ``images`` (each ``(H, W, 3)`` uint8 RGB, any size) of ``categories``.

        Args:
            images: N RGB images (grey ``(H, W)`` and RGBA are converted, as BGR-free arrays).
            categories: one category name per image, or one name for all.
            boxes: per image ``(x0, y0, x1, y1)`` source pixels or None (whole image).
            enlarge: crop side / longer box side (default: the checkpoint's bbox_enlarge).
            mc: MC-dropout passes (0: none) for ``certain`` / ``p_value``.
            alpha: the Welch test's significance level.

        Raises :class:`UserError` (one line naming the argument) for a category outside the
        hull set, a bad box, ``mc`` of 1 or below 0, ``alpha`` outside (0, 1) or an
        ``enlarge`` that is not a finite positive factor.
        """
        check_options(mc=mc, alpha=alpha)  # enlarge: prepare() checks the one it uses
        n = len(images)
        if isinstance(categories, str):
            categories = [categories] * n
        categories = list(categories)
        if len(categories) != n:
            raise UserError(f"categories: {len(categories)} names for {n} images")
        for c in categories:
            if c not in self.hulls.categories:
                raise UserError(
                    f"category: {c!r} is not in hull set {self.hulls.name!r} "
                    f"(has {', '.join(self.categories)})"
                )
        crops, windows = self.prepare(images, boxes, enlarge)
        cat_index = np.array([self.hulls.category_index(c) for c in categories], np.int64)
        class_mask = self.hulls.keypoint_category()[None, :] == cat_index[:, None]
        dev = torch.device(self.device)
        kp2n, kp3n, canon, seg = [], [], [], []
        for start in tqdm(
            range(0, n, batch_size), desc="predict", disable=not progress, leave=False
        ):
            sl = slice(start, start + batch_size)
            x = image_tensor(crops[sl], dev)
            out = self.net(x, torch.from_numpy(class_mask[sl]).to(dev))
            kp2n.append(out.keypoints_2d.float().cpu().numpy())
            kp3n.append(out.keypoints_3d.float().cpu().numpy())
            canon.append(out.canonical_shape.float().cpu().numpy())
            if out.segmentation_logits is not None:
                seg.append(out.segmentation_logits.argmax(1).to(torch.uint8).cpu().numpy())
        s = self.image_size
        k = self.hulls.num_keypoints
        kp2n_a = np.concatenate(kp2n) if kp2n else np.zeros((0, k, 2), np.float32)
        kp3n_a = np.concatenate(kp3n) if kp3n else np.zeros((0, k, 3), np.float32)
        canon_a = np.concatenate(canon) if canon else np.zeros((0, k, 3), np.float32)
        seg_a = np.concatenate(seg) if seg else None
        mcp = None
        if mc > 0 and n and self.net.segmentation is not None:
            from pipeline.train.engine import mc_predict

            mcp = mc_predict(
                self.net,
                crops,
                class_mask,
                mc,
                alpha,
                batch_size,
                self.device,
                progress=progress,
                seed=seed,
            )
            seg_a = mcp.labels
        kp2_px, kp3_px = keypoints_px(kp2n_a, kp3n_a, s)  # network pixels, as pph evaluate
        lists = (
            "image_shapes",
            "keypoint_names",
            "keypoints_2d",
            "keypoints_2d_network",
            "visibility",
            "keypoints_3d",
            "keypoints_3d_lifted",
            "canonical_3d",
            "segmentation",
            "segmentation_network",
        )
        res = PredictionResult(
            categories=categories,
            windows=windows,
            depth_direction=np.ones(n, np.int8),
            certain=[] if mcp is not None else None,
            p_value=[] if mcp is not None else None,
            **{name: [] for name in lists},
        )
        res.extra = {"hulls": self.hulls.name, "image_size": s, "mc": int(mc), "alpha": alpha}
        for i, (img, cat, win) in enumerate(zip(images, categories, windows, strict=True)):
            h, w = np.asarray(img).shape[:2]
            sl = self.hulls.keypoint_slice(cat)
            net2 = kp2_px[i, sl].astype(np.float64)
            net3 = kp3_px[i, sl]
            res.image_shapes.append((h, w))
            res.keypoint_names.append(list(self.hulls[cat].keypoints))
            res.keypoints_2d_network.append(net2)
            src2 = win.to_source(net2)
            res.keypoints_2d.append(src2)
            res.keypoints_3d.append(np.concatenate([src2, net3[:, 2:] * win.scale], axis=1))
            lifted = points3d_to_pixels(kp3n_a[i, sl], s)  # network pixel units
            res.keypoints_3d_lifted.append(
                np.concatenate([win.to_source(lifted[:, :2]), lifted[:, 2:] * win.scale], axis=1)
            )
            res.canonical_3d.append(canon_a[i, sl].copy())
            seg_i = None if seg_a is None else seg_a[i]
            res.segmentation_network.append(seg_i)
            res.segmentation.append(
                None if seg_i is None else segmentation_to_source(seg_i, win, h, w)
            )
            vis, direction = self._visibility(
                cat, net3, seg_i, None if mcp is None else mcp.certain[i]
            )
            res.visibility.append(vis)
            res.depth_direction[i] = direction
            if mcp is not None:
                cert = segmentation_to_source(mcp.certain[i].astype(np.uint8), win, h, w)
                res.certain.append(cert.astype(bool))
                res.p_value.append(
                    segmentation_to_source(mcp.p_value[i].astype(np.float32), win, h, w, 1.0)
                )
        return res

    def _visibility(
        self, cat: str, net3: np.ndarray, seg: np.ndarray | None, certain: np.ndarray | None
    ) -> tuple[np.ndarray, int]:
        """``(k_z,)`` bool keypoint visibility and the depth direction of one sample."""
        from pipeline.pseudo.visibility import estimate_visibility

        hull = self.hulls[cat]
        s = self.image_size
        labels = np.zeros((1, s, s), np.uint8) if seg is None else seg[None]
        try:
            vis = estimate_visibility(
                net3[None],
                hull.local_planes(),
                self.hulls.class_offset(cat),
                labels,
                None if certain is None else certain[None],
            )
        except (ValueError, FloatingPointError):
            return np.ones(hull.num_keypoints, bool), 1
        member = hull.plane_membership()  # (P, k_z)
        visible = (member & vis.plane_visible[0][:, None]).any(axis=0)
        return visible, int(vis.direction[0])


def load_model(
    path: str | Path, hulls: HullSet | str | Path | None = None, device: str = "cpu"
) -> PPHPredictor:
    """Load a ``pph train`` checkpoint as a :class:`PPHPredictor`.

    The hull set comes from the checkpoint's resolved config (``data.hulls`` restricted to
    ``data.categories``), unless ``hulls`` (a :class:`HullSet`, a name or a file) is given;
    its keypoint and class counts are checked against the stored model arguments.
    """
    ckpt = load_checkpoint(path)
    config = ckpt.get("config") or {}
    data = config.get("data") or {}
    stored_args = dict(ckpt.get("model_args") or {})
    try:
        model_args = ModelArgs(**stored_args)
    except TypeError as exc:
        raise DataError(f"{path}: field model_args: {exc}") from None
    if hulls is None:
        name = data.get("hulls")
        if not name:
            raise DataError(f"{path}: field config.data.hulls: missing; pass hulls=")
        hulls = load_hulls(name)
        if data.get("categories"):
            hulls = hulls.select(list(data["categories"]))
    elif not isinstance(hulls, HullSet):
        hulls = load_hulls(hulls)
    counts = (model_args.num_keypoints, model_args.num_seg_classes)
    if (hulls.num_keypoints, hulls.num_classes) != counts:
        raise DataError(
            f"{path}: field model_args.num_keypoints: checkpoint has {model_args.num_keypoints} "
            f"keypoints / {model_args.num_seg_classes} classes, hull set {hulls.name!r} has "
            f"{hulls.num_keypoints} / {hulls.num_classes}"
        )
    # every weight is in the checkpoint: never read the ImageNet file it was trained from (it
    # need not exist on this machine)
    net = build_model(dataclasses.replace(model_args, backbone_weights=None))
    try:
        net.load_state_dict(ckpt["model"])
    except (KeyError, RuntimeError) as exc:
        first = str(exc).splitlines()[0][:160]
        raise DataError(f"{path}: field model: not loadable ({first})") from None
    net.to(torch.device(device))
    enlarge = float((data.get("pascal3d") or {}).get("bbox_enlarge", 1.1))
    return PPHPredictor(net, hulls, model_args.image_size, enlarge, device, str(path))


# --- Writing results: the Parquet table, one JSON and one picture per image ---------------

TABLE_SCHEMA_NAME = "image-predictions"
TABLE_SCHEMA_VERSION = 1


def _table_schema():
    import pyarrow as pa

    return pa.schema(
        [
            ("source", pa.string()),
            ("category", pa.string()),
            ("width", pa.int32()),
            ("height", pa.int32()),
            ("crop", pa.list_(pa.int32())),  # x0, y0, side (source pixels)
            ("keypoint_names", pa.list_(pa.string())),
            ("keypoints_2d", pa.list_(pa.float32())),  # k_z * 2, source pixels
            ("visibility", pa.list_(pa.bool_())),
            ("depth_direction", pa.int8()),
            ("keypoints_3d", pa.list_(pa.float32())),  # k_z * 3, camera frame, source px
            ("keypoints_3d_lifted", pa.list_(pa.float32())),  # k_z * 3, lifter x, y, z
            ("canonical_3d", pa.list_(pa.float32())),  # k_z * 3, canonical frame
            ("segmentation_png", pa.binary()),  # (H, W) uint8 class map, null without T_S
            ("certain_png", pa.binary()),  # (H, W) 0/1, null without --mc
        ]
    )


def record(result: PredictionResult, i: int, source: str) -> dict[str, Any]:
    """Image ``i`` as plain JSON-able data (no pixel maps)."""
    win = result.windows[i]
    h, w = result.image_shapes[i]
    rec: dict[str, Any] = {
        "source": source,
        "category": result.categories[i],
        "width": int(w),
        "height": int(h),
        "crop": [int(win.x0), int(win.y0), int(win.side)],
        "keypoint_names": result.keypoint_names[i],
        "keypoints_2d": np.round(result.keypoints_2d[i], 4).tolist(),
        "visibility": result.visibility[i].astype(bool).tolist(),
        "depth_direction": int(result.depth_direction[i]),
        "keypoints_3d": np.round(result.keypoints_3d[i], 4).tolist(),
        "keypoints_3d_lifted": np.round(result.keypoints_3d_lifted[i], 4).tolist(),
        "canonical_3d": np.round(result.canonical_3d[i].astype(np.float64), 6).tolist(),
    }
    if result.segmentation[i] is not None:
        counts = np.bincount(result.segmentation[i].ravel(), minlength=1)
        rec["segmentation_pixels"] = {str(c): int(v) for c, v in enumerate(counts) if v}
    if result.certain is not None:
        rec["certain_fraction"] = float(result.certain[i].mean())
    return rec


def write_table_of(
    path: str | Path, results: list[tuple[PredictionResult, list[str]]], extra: dict[str, Any]
) -> int:
    """Write the Parquet table of ``(result, sources)`` chunks; returns the row count."""
    import pyarrow as pa

    from pipeline.data.parquet import write_table
    from pipeline.data.png import encode_png

    schema = _table_schema()
    cols: dict[str, list] = {f.name: [] for f in schema}
    for res, sources in results:
        for i, src in enumerate(sources):
            rec = record(res, i, src)
            for key in (
                "source",
                "category",
                "width",
                "height",
                "crop",
                "keypoint_names",
                "visibility",
                "depth_direction",
            ):
                cols[key].append(rec[key])
            cols["keypoints_2d"].append(res.keypoints_2d[i].reshape(-1).astype(np.float32))
            cols["keypoints_3d"].append(res.keypoints_3d[i].reshape(-1).astype(np.float32))
            cols["keypoints_3d_lifted"].append(
                res.keypoints_3d_lifted[i].reshape(-1).astype(np.float32)
            )
            cols["canonical_3d"].append(res.canonical_3d[i].reshape(-1).astype(np.float32))
            seg = res.segmentation[i]
            cols["segmentation_png"].append(None if seg is None else encode_png(seg))
            cert = None if res.certain is None else res.certain[i]
            cols["certain_png"].append(None if cert is None else encode_png(cert.astype(np.uint8)))
    table = pa.Table.from_arrays(
        [pa.array(cols[f.name], type=f.type) for f in schema], schema=schema
    )
    write_table(path, table, TABLE_SCHEMA_NAME, TABLE_SCHEMA_VERSION, extra)
    return table.num_rows


def figure(
    model: PPHPredictor, result: PredictionResult, i: int, image: np.ndarray, title: str = ""
) -> np.ndarray:
    """``(H', W', 3)`` uint8 picture of image ``i``: keypoints and hull edges on the image,
    the segmentation overlay, and the lifted hull from two viewpoints."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from pipeline.report.figures import class_palette, overlay_labels

    cat = result.categories[i]
    hull = model.hulls[cat]
    planes = hull.local_planes()
    kp2, vis = result.keypoints_2d[i], result.visibility[i]
    x3 = result.keypoints_3d[i].copy()
    x3[:, 2] *= result.depth_direction[i]
    offset = model.hulls.class_offset(cat)
    pal = class_palette(model.hulls.num_classes).astype(np.float64) / 255.0
    img = np.asarray(image)
    fig = plt.figure(figsize=(13, 3.6), dpi=100)
    ax = fig.add_subplot(1, 4, 1)
    ax.imshow(img, interpolation="nearest")
    for p, poly in enumerate(planes):
        idx = poly[poly >= 0]
        pts = kp2[np.r_[idx, idx[:1]]]
        ax.plot(pts[:, 0], pts[:, 1], "-", lw=1, color=pal[offset + p + 1])
    ax.scatter(kp2[vis, 0], kp2[vis, 1], s=14, c="red", edgecolors="white", linewidths=0.5)
    ax.scatter(kp2[~vis, 0], kp2[~vis, 1], s=14, facecolors="none", edgecolors="red")
    ax.set_title(f"{cat}: keypoints (o hidden)", fontsize=9)
    ax.set_xlim(-0.5, img.shape[1] - 0.5)
    ax.set_ylim(img.shape[0] - 0.5, -0.5)
    ax.axis("off")
    ax = fig.add_subplot(1, 4, 2)
    seg = result.segmentation[i]
    if seg is not None:
        ax.imshow(
            overlay_labels(img, seg, class_palette(model.hulls.num_classes), 0.6),
            interpolation="nearest",
        )
        ax.set_title("planar segmentation", fontsize=9)
    else:
        ax.imshow(img, interpolation="nearest")
        ax.set_title("no segmentation branch", fontsize=9)
    ax.axis("off")
    # 3D: x right, y down in the image, z = depth; plotted with the camera looking along +z.
    pts3 = np.stack([x3[:, 0], x3[:, 2], -x3[:, 1]], axis=1)
    centre = pts3.mean(0)
    radius = max(float(np.abs(pts3 - centre).max()), 1e-6)
    for j, (elev, azim) in enumerate(((10, -90), (35, -35))):
        ax = fig.add_subplot(1, 4, 3 + j, projection="3d")
        polys = [pts3[poly[poly >= 0]] for poly in planes]
        colours = [(*pal[offset + p + 1], 0.55) for p in range(len(planes))]
        ax.add_collection3d(
            Poly3DCollection(polys, facecolors=colours, edgecolors="k", linewidths=0.5)
        )
        ax.scatter(pts3[:, 0], pts3[:, 1], pts3[:, 2], s=6, c="red")
        for axis_set, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=True):
            axis_set(c - radius, c + radius)
        ax.view_init(elev=elev, azim=azim)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_zticks([])
        ax.set_title("lifted hull (front)" if j == 0 else "lifted hull (3/4 view)", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    plt.close(fig)
    return np.ascontiguousarray(rgba[..., :3])
