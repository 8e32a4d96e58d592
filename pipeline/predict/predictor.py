"""The predictor: a checkpoint loaded with its hull set (:func:`load_model`), images cropped,
predicted and mapped back to source pixels (:class:`PPHPredictor`, :class:`PredictionResult`)."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.errors import DataError, UserError
from pipeline.eval.evaluation import keypoints_px
from pipeline.hulls import HullSet, load_hulls
from pipeline.nets import PPHNet
from pipeline.nets.checkpoint import load_checkpoint, net_from_checkpoint
from pipeline.nets.inference import predict as net_predict
from pipeline.ops.coords import points3d_to_pixels
from pipeline.ops.crop import (
    CropWindow,
    area_crop,
    crop_image,
    map_shape,
    segmentation_to_source,
)
from pipeline.predict.crop import window_for
from pipeline.predict.decode import (
    DECODE_OVERSAMPLE,
    MAX_PIXELS,
    DecodedImage,
    as_rgb,
    decode_for,
)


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

class SourceMaps(Sequence[np.ndarray]):
    """Network-resolution maps shown on each image's map grid when indexed, not stored (see
    :attr:`PredictionResult.p_value`)."""

    def __init__(
        self,
        maps: list[np.ndarray],
        windows: list[CropWindow],
        shapes: list[tuple[int, int]],
        scales: list[int],
        fill: float = 0,
    ) -> None:
        self.maps, self.windows, self.shapes, self.scales = maps, windows, shapes, scales
        self.fill = fill

    def __len__(self) -> int:
        return len(self.maps)

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        f = self.scales[i]
        h, w = map_shape(self.shapes[i], f)
        return segmentation_to_source(self.maps[i], self.windows[i], h, w, self.fill, f)

    def __iter__(self) -> Iterator[np.ndarray]:
        return (self[i] for i in range(len(self)))


@dataclass
class PredictionResult:
    """Predictions for N images, per-image arrays in the category's local keypoint order.

    Per-pixel maps are on the grid of ``map_scale[i]`` source pixels per map pixel, shape
    :func:`map_shape` ``(image_shapes[i], map_scale[i])``: ``(H, W)`` source pixels for
    arrays and full-size decodes, ``(ceil(H / f), ceil(W / f))`` for a file decoded at 1/f.
    """

    categories: list[str]
    image_shapes: list[tuple[int, int]]  # (H, W) of each source image
    windows: list[CropWindow]  # the crop of each image (x0, y0, side, size), source pixels
    keypoint_names: list[list[str]]
    keypoints_2d: list[np.ndarray]  # (k_z, 2) float64 source pixels
    keypoints_2d_network: list[np.ndarray]  # (k_z, 2) float64 network pixels
    visibility: list[np.ndarray]  # (k_z,) bool
    depth_direction: np.ndarray  # (N,) int8
    keypoints_3d: list[np.ndarray]  # (k_z, 3) float64 camera frame, source pixel units
    keypoints_3d_lifted: list[np.ndarray]  # (k_z, 3) float64 the lifter's own x, y, z, source px
    canonical_3d: list[np.ndarray]  # (k_z, 3) float32 canonical frame, network units
    segmentation: list[np.ndarray | None]  # uint8 on the map grid, None without T_S
    segmentation_network: list[np.ndarray | None]  # (S, S) uint8
    certain: list[np.ndarray] | None = None  # bool on the map grid, with mc > 0
    p_value: Sequence[np.ndarray] | None = None  # float32 on the map grid when indexed, mc > 0
    p_value_network: list[np.ndarray] | None = None  # (S, S) float32, with mc > 0
    map_scale: list[int] = field(default_factory=list)  # source pixels per map pixel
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

    def _window_of(
        self,
        path: Path,
        shape: tuple[int, ...],
        box: Sequence[float] | None,
        enlarge: float | None,
    ) -> CropWindow:
        """:meth:`window`, a box this image cannot use being the file's :class:`DataError`."""
        try:
            return self.window(shape, box, enlarge)
        except UserError as exc:
            raise DataError(f"{path}: {exc}") from None

    def read(
        self,
        path: str | Path,
        box: Sequence[float] | None = None,
        enlarge: float | None = None,
        max_pixels: int | None = MAX_PIXELS,
        reduce: bool = True,
        option: str = "max_pixels",
    ) -> DecodedImage:
        """Decode the image file at ``path`` for a prediction with ``box`` (``(x0, y0, x1, y1)``
        source pixels, None: the whole image) and ``enlarge``: at ``1/f`` of its resolution,
        ``f`` the largest reduction that leaves the crop at least :data:`DECODE_OVERSAMPLE`
        times the model's input size (:func:`reduction_factor`; ``reduce=False``: at full
        size). Predict it with the same box and enlargement.

        The size comes from the header first: a file of more than ``max_pixels`` pixels (None:
        no limit) is refused before anything is decoded, the message naming ``option``. Raises
        :class:`DataError` (one line naming the file) for that, a missing or undecodable file,
        and a box this image cannot use (``FILE: bbox: ...``, see :func:`window_for`).
        """
        path = Path(path)

        def side_of(shape: tuple[int, int]) -> float:
            return self._window_of(path, shape, box, enlarge).side

        decoded = decode_for(path, side_of if reduce else None, DECODE_OVERSAMPLE * self.image_size,
                             max_pixels, option)
        self._window_of(path, decoded.source_shape, box, enlarge)  # the box, decoded orientation
        return decoded

    def prepare(
        self,
        images: Sequence[np.ndarray | DecodedImage],
        boxes: Sequence[Sequence[float] | None] | None = None,
        enlarge: float | None = None,
    ) -> tuple[np.ndarray, list[CropWindow]]:
        """Crop and resize: ``(N, S, S, 3)`` uint8 network inputs and their windows (source
        pixels). A :class:`DecodedImage` at ``1/f`` is cropped by :func:`area_crop` over the
        source window's extent in its pixels."""
        enlarge = self.bbox_enlarge if enlarge is None else enlarge
        check_options(enlarge=enlarge)
        if boxes is not None and len(boxes) != len(images):
            raise UserError(f"boxes: {len(boxes)} boxes for {len(images)} images")
        s = self.image_size
        out = np.empty((len(images), s, s, 3), np.uint8)
        windows = []
        for i, img in enumerate(images):
            box = None if boxes is None else boxes[i]
            if isinstance(img, DecodedImage):
                win = self.window(img.shape, box, enlarge)
                if img.factor == 1:
                    out[i] = crop_image(img.pixels, win)
                else:
                    out[i] = area_crop(img.pixels, win, img.edges(0), img.edges(1))
                windows.append(win)
                continue
            img = np.asarray(img)
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                img = as_rgb(img, f"images[{i}]")
            win = self.window(img.shape, box, enlarge)
            out[i] = crop_image(img, win)
            windows.append(win)
        return out, windows

    @torch.no_grad()
    def predict(
        self,
        images: Sequence[np.ndarray | DecodedImage],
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
            images: N RGB images (grey ``(H, W)`` and RGBA are converted, as BGR-free arrays),
                or files decoded by :meth:`read` (at the reduction their crop allows).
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
        pred = net_predict(self.net, crops, class_mask, batch_size, self.device, progress)
        s = self.image_size
        kp2n_a, kp3n_a, canon_a, seg_a = pred
        mcp = None
        if mc > 0 and n and self.net.segmentation is not None:
            from pipeline.pseudo.inference import mc_predict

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
            p_value_network=[] if mcp is not None else None,
            **{name: [] for name in lists},
        )
        res.extra = {"hulls": self.hulls.name, "image_size": s, "mc": int(mc), "alpha": alpha}
        for i, (img, cat, win) in enumerate(zip(images, categories, windows, strict=True)):
            if isinstance(img, DecodedImage):
                (h, w), f = img.source_shape, img.factor
            else:
                (h, w), f = np.asarray(img).shape[:2], 1
            mh, mw = map_shape((h, w), f)
            sl = self.hulls.keypoint_slice(cat)
            net2 = kp2_px[i, sl].astype(np.float64)
            net3 = kp3_px[i, sl]
            res.image_shapes.append((int(h), int(w)))
            res.map_scale.append(f)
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
                None if seg_i is None else segmentation_to_source(seg_i, win, mh, mw, 0, f)
            )
            vis, direction = self._visibility(
                cat, net3, seg_i, None if mcp is None else mcp.certain[i]
            )
            res.visibility.append(vis)
            res.depth_direction[i] = direction
            if mcp is not None:
                cert = mcp.certain[i].astype(np.uint8)
                res.certain.append(segmentation_to_source(cert, win, mh, mw, 0, f).astype(bool))
                res.p_value_network.append(mcp.p_value[i].astype(np.float32))
        if mcp is not None:
            res.p_value = SourceMaps(
                res.p_value_network, res.windows, res.image_shapes, res.map_scale, 1.0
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
    net = net_from_checkpoint(ckpt, path, device)
    model_args = net.args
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
    enlarge = float((data.get("pascal3d") or {}).get("bbox_enlarge", 1.1))
    return PPHPredictor(net, hulls, model_args.image_size, enlarge, device, str(path))
