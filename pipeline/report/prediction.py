"""The picture ``pph predict`` writes per image: keypoints and hull edges, the planar
segmentation (with uncertain pixels when MC dropout ran) and the lifted hull from two views,
each panel with a legend of its marks, at a display size whatever the photo's."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from pipeline.predict.decode import DecodedImage, as_rgb
from pipeline.predict.table import map_scale_of

if TYPE_CHECKING:
    from pipeline.predict.predictor import PPHPredictor, PredictionResult


#: The figure ``pph predict`` writes per image, in pixels (at 100 dpi): whatever the photo's size,
#: it is drawn at this display size.
FIGURE_SIZE = (1600, 560)
#: The longest side an image or map is resampled to before it is drawn in its panel (a panel
#: is about 390 px wide; matplotlib would otherwise resample the full image in float RGBA).
PANEL_MAX_SIDE = 800


def _display(pixels: np.ndarray, interpolation: int) -> np.ndarray:
    """``pixels`` shrunk to at most :data:`PANEL_MAX_SIDE` on its longer side."""
    h, w = pixels.shape[:2]
    g = max(h, w) / PANEL_MAX_SIDE
    if g <= 1:
        return pixels
    size = (max(1, round(w / g)), max(1, round(h / g)))
    return cv2.resize(pixels, size, interpolation=interpolation)


def figure(
    model: PPHPredictor,
    result: PredictionResult,
    i: int,
    image: np.ndarray | DecodedImage,
    title: str = "",
) -> np.ndarray:
    """:data:`FIGURE_SIZE` ``(H', W', 3)`` uint8 picture of image ``i`` (the array or the
    :class:`DecodedImage` it was predicted from), :func:`draw_figure` rendered."""
    import matplotlib.pyplot as plt

    fig = draw_figure(model, result, i, image, title)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    plt.close(fig)
    return np.ascontiguousarray(rgba[..., :3])


def draw_figure(
    model: PPHPredictor,
    result: PredictionResult,
    i: int,
    image: np.ndarray | DecodedImage,
    title: str = "",
) -> Any:
    """The matplotlib figure of :func:`figure` (:data:`FIGURE_SIZE`; close it when done):
    keypoints and hull edges on the image, the segmentation overlay (and the uncertain pixels
    with ``mc``), the lifted hull from two viewpoints, each panel with a legend saying what its
    marks are. The image and maps are drawn from at most :data:`PANEL_MAX_SIDE` pixels."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from pipeline.report.figures import class_palette

    cat = result.categories[i]
    hull = model.hulls[cat]
    planes = hull.local_planes()
    kp2, vis = result.keypoints_2d[i], result.visibility[i]
    x3 = result.keypoints_3d[i].copy()
    x3[:, 2] *= result.depth_direction[i]
    offset = model.hulls.class_offset(cat)
    palette = class_palette(model.hulls.num_classes)
    pal = palette.astype(np.float64) / 255.0
    height, width = result.image_shapes[i]
    if isinstance(image, DecodedImage):
        pixels, extent, factor = image.pixels, image.extent, image.factor
    else:
        pixels = np.asarray(image)
        if pixels.dtype != np.uint8 or pixels.ndim != 3 or pixels.shape[2] != 3:
            pixels = as_rgb(pixels)
        extent, factor = (-0.5, pixels.shape[1] - 0.5, pixels.shape[0] - 0.5, -0.5), 1
    shown = _display(pixels, cv2.INTER_AREA)
    plane_colour = [pal[offset + p + 1] for p in range(len(planes))]

    fig_w, fig_h = FIGURE_SIZE
    fig = plt.figure(figsize=(fig_w / 100, fig_h / 100), dpi=100)
    grid = fig.add_gridspec(1, 4, left=0.01, right=0.99, top=0.9, bottom=0.25, wspace=0.06)
    legend_kw = {"loc": "upper center", "frameon": False, "fontsize": 9, "handlelength": 1.6}

    def image_axes(col: int):
        ax = fig.add_subplot(grid[0, col])
        ax.imshow(shown, extent=extent, interpolation="antialiased")
        ax.set_xlim(-0.5, width - 0.5)
        ax.set_ylim(height - 0.5, -0.5)
        ax.set_xticks([])
        ax.set_yticks([])
        return ax

    # 1: keypoints and hull edges
    ax = image_axes(0)
    for p, poly in enumerate(planes):
        idx = poly[poly >= 0]
        pts = kp2[np.r_[idx, idx[:1]]]
        ax.plot(pts[:, 0], pts[:, 1], "-", lw=1.5, color=plane_colour[p])
    ax.scatter(kp2[vis, 0], kp2[vis, 1], s=36, c="red", edgecolors="white", linewidths=0.8)
    ax.scatter(kp2[~vis, 0], kp2[~vis, 1], s=36, facecolors="none", edgecolors="red", lw=1.5)
    ax.set_title(f"{cat}: 2D keypoints and hull edges", fontsize=10)
    ax.legend(
        handles=[
            Line2D(
                [], [], ls="", marker="o", ms=7, mfc="red", mec="white", label="visible keypoint"
            ),
            Line2D(
                [],
                [],
                ls="",
                marker="o",
                ms=7,
                mfc="none",
                mec="red",
                mew=1.5,
                label="hidden keypoint\n(its planes are occluded)",
            ),
            Line2D(
                [],
                [],
                color="0.35",
                lw=1.5,
                label="hull plane edges\n(colour = plane)",
            ),
        ],
        bbox_to_anchor=(0.5, -0.02),
        **legend_kw,
    )

    # 2: segmentation (and certainty)
    ax = image_axes(1)
    seg = result.segmentation[i]
    handles: list[Any] = []
    if seg is not None:
        scale = map_scale_of(result, i)
        mh, mw = seg.shape[:2]
        extent_map = (-0.5, mw * scale - 0.5, mh * scale - 0.5, -0.5)
        seg_d = _display(seg, cv2.INTER_NEAREST)  # the maps at display size, then coloured
        rgba = np.zeros((*seg_d.shape, 4), np.uint8)
        rgba[..., :3] = palette[seg_d]
        rgba[..., 3] = np.where(seg_d > 0, 150, 0)
        if result.certain is not None:  # uncertain pixels of the crop: darker, greyed
            cert_d = _display(result.certain[i].view(np.uint8), cv2.INTER_NEAREST) > 0
            win = result.windows[i]
            ys = (np.arange(seg_d.shape[0]) + 0.5) * (extent_map[2] + 0.5) / seg_d.shape[0] - 0.5
            xs = (np.arange(seg_d.shape[1]) + 0.5) * (extent_map[1] + 0.5) / seg_d.shape[1] - 0.5
            inside = ((ys >= win.y0 - 0.5) & (ys < win.y0 + win.side - 0.5))[:, None] & (
                (xs >= win.x0 - 0.5) & (xs < win.x0 + win.side - 0.5)
            )[None]
            unsure = inside & ~cert_d
            rgba[unsure, :3] = (rgba[unsure, :3] * 0.35).astype(np.uint8)
            rgba[unsure, 3] = np.where(seg_d[unsure] > 0, 220, 110)
        ax.imshow(rgba, extent=extent_map, interpolation="nearest")
        ax.set_xlim(-0.5, width - 0.5)
        ax.set_ylim(height - 0.5, -0.5)
        ax.set_title("planar segmentation (colour = plane)", fontsize=10)
        handles = [
            Patch(color=plane_colour[p], label=f"plane {name}")
            for p, name in enumerate(hull.plane_names)
        ]
        if result.certain is not None:
            mc, alpha = result.extra.get("mc", "?"), result.extra.get("alpha", "?")
            handles.append(
                Patch(
                    color=(0.2, 0.2, 0.2),
                    label=f"darker: uncertain\n({mc} MC-dropout passes,\n"
                    f"Welch test at alpha {alpha})",
                )
            )
        handles.append(Patch(facecolor="none", edgecolor="0.5", label="uncoloured: background"))
    else:
        ax.set_title("no segmentation branch in this model", fontsize=10)
    if handles:
        ax.legend(handles=handles, bbox_to_anchor=(0.5, -0.02), ncol=2, **legend_kw)

    # 3, 4: x right, y down in the image, z = depth; plotted with the camera looking along +z.
    pts3 = np.stack([x3[:, 0], x3[:, 2], -x3[:, 1]], axis=1)
    centre = pts3.mean(0)
    radius = max(float(np.abs(pts3 - centre).max()), 1e-6)
    for j, (elev, azim) in enumerate(((10, -90), (35, -35))):
        ax = fig.add_subplot(grid[0, 2 + j], projection="3d")
        polys = [pts3[poly[poly >= 0]] for poly in planes]
        colours = [(*plane_colour[p], 0.55) for p in range(len(planes))]
        ax.add_collection3d(
            Poly3DCollection(polys, facecolors=colours, edgecolors="k", linewidths=0.5)
        )
        ax.scatter(pts3[:, 0], pts3[:, 1], pts3[:, 2], s=10, c="red")
        for axis_set, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=True):
            axis_set(c - radius, c + radius)
        ax.view_init(elev=elev, azim=azim)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_zticks([])
        ax.set_title("lifted hull, front" if j == 0 else "lifted hull, 3/4 view", fontsize=10)
    fig.legend(
        handles=[
            Line2D([], [], ls="", marker="o", ms=5, mfc="red", mec="red", label="3D keypoint"),
            Patch(
                facecolor=(0.6, 0.6, 0.8, 0.55),
                edgecolor="k",
                lw=0.5,
                label="hull plane (colours as in the segmentation)",
            ),
        ],
        bbox_to_anchor=(0.75, 0.24),
        **legend_kw,
    )
    source = f"source {width} x {height} px" + (f", decoded at 1/{factor}" if factor > 1 else "")
    fig.suptitle(f"{title}  ({source})" if title else source, fontsize=10)
    return fig
