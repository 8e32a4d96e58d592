"""Prediction on arbitrary images: load a self-describing checkpoint, crop, predict, map back.

Notebook use::

    from pipeline.predict import load_model, read_image
    model = load_model("models/r3/model.pt")          # knows its hull set and image size
    image = read_image("car.jpg")                      # (H, W, 3) uint8 RGB
    result = model.predict([image], ["car"])           # boxes=None: the whole image
    result.keypoints_2d[0]                             # (k_z, 2) source pixels

    photo = model.read("big.jpg", box=None)            # decoded at 1/f: what the crop needs
    result = model.predict([photo], ["car"])           # same outputs, maps at 1/f (map_scale)

Cropping follows :mod:`pipeline.ops.crop` (the rule prepare uses): a square window of
side ``round(enlarge * max(w, h))`` around the box centre, zero padded where it leaves the
image, resized to the model's image size (area averaging when shrinking, bilinear when
enlarging). Without a box the window is the square of side ``max(H, W)`` around the image
centre (``enlarge = 1``), so an image of the model's size is used as is (the synthetic data).

Reduced decoding (:meth:`PPHPredictor.read`, what ``pph predict`` uses): the file's header
gives its size before anything is decoded; above ``max_pixels`` (:data:`MAX_PIXELS`) the file
is refused in one line. The crop window is then known, and the file is decoded at ``1/f`` of
its resolution, ``f`` in 1, 2, 4, 8 the largest that leaves the window at least
:data:`DECODE_OVERSAMPLE` (4) times the model's input size (:func:`reduction_factor`):
libjpeg's DCT scaling for JPEG (the full-size image is never in memory), a decode at 1/2 then
area averaging for other formats (OpenCV decodes them whole first). The window is cut from the
reduced image by exact area averaging over its fractional extent (:func:`area_crop`), so the
network sees what the full-resolution crop would show, up to the decoder's resampling.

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
- ``segmentation[i]`` uint8 class map (0 background, global plane ``p`` -> ``p + 1``, see
  :mod:`pipeline`) on the grid of ``map_scale[i] = f`` source pixels per map pixel:
  ``(ceil(H / f), ceil(W / f))``, map pixel ``(r, c)`` covering source rows ``r*f .. r*f+f-1``
  and columns ``c*f .. c*f+f-1``. ``f`` is 1 (source pixels, ``(H, W)``) for in-memory arrays
  and files decoded at full size, the decode factor for a reduced file;
  ``segmentation_network[i]`` the network's ``(S, S)`` map;
- with ``mc > 0``: ``certain[i]`` bool on the same grid, ``p_value_network[i]`` the
  ``(S, S)`` float32 p-values (MC-dropout Welch test, :func:`pipeline.pseudo.inference.mc_predict`)
  and ``p_value[i]`` those on the map grid, float32, computed when indexed (not stored: a
  full-resolution float map of a large photo would be 4 bytes per source pixel).

Modules: :mod:`~pipeline.predict.decode` (headers, the pixel limit, reduced decoding, on
:mod:`pipeline.ops.image_io`), :mod:`~pipeline.predict.crop` (the window of a box; the area
crops and maps back to source pixels are :mod:`pipeline.ops.crop`),
:mod:`~pipeline.predict.predictor` (:func:`load_model`, :class:`PPHPredictor`) and
:mod:`~pipeline.predict.table` (records and the Parquet table); the picture is
:mod:`pipeline.report.prediction`.
"""

from __future__ import annotations

from pipeline.ops.crop import MAX_CROP_RATIO, area_crop, map_shape, segmentation_to_source
from pipeline.predict.crop import window_for
from pipeline.predict.decode import (
    DECODE_OVERSAMPLE,
    IMAGE_SUFFIXES,
    MAX_PIXELS,
    DecodedImage,
    ImageHeader,
    as_rgb,
    check_pixels,
    decode_for,
    image_header,
    read_image,
    reduction_factor,
)
from pipeline.predict.predictor import (
    PPHPredictor,
    PredictionResult,
    check_options,
    load_model,
)
from pipeline.predict.table import record, write_table_of

__all__ = [
    "DECODE_OVERSAMPLE",
    "IMAGE_SUFFIXES",
    "MAX_CROP_RATIO",
    "MAX_PIXELS",
    "DecodedImage",
    "ImageHeader",
    "PPHPredictor",
    "PredictionResult",
    "area_crop",
    "as_rgb",
    "check_options",
    "check_pixels",
    "decode_for",
    "image_header",
    "load_model",
    "map_shape",
    "read_image",
    "record",
    "reduction_factor",
    "segmentation_to_source",
    "window_for",
    "write_table_of",
]
