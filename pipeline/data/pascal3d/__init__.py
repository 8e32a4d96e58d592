"""Prepared records from C3DPO's pre-processed PASCAL3D+ keypoints and the PASCAL3D+ images.

Input: ``pascal3d_train.json`` (the train split) and ``pascal3d_val.json`` (the test split), in
C3DPO's format, and the images under an image root. ``prepare`` scans a file first, reading no
image (:func:`scan_pascal3d`), then converts its samples a chunk at a time
(:func:`pascal3d_chunks`), so memory does not grow with the file; :func:`pascal3d_records`
converts a file whole (notebooks, tests). The return values are the records only; what is left
out or looks wrong is reported on stderr.

The modules, in the order a file goes through them (their docstrings are the exact rules):

- :mod:`~pipeline.data.pascal3d.c3dpo_json`: the file's format; its entries streamed and each
  entry's fields checked;
- :mod:`~pipeline.data.pascal3d.scan`: the entries of the run's classes reduced to their
  keypoints (hull order), image paths resolved, missing images and the 3D frame checked;
- :mod:`~pipeline.data.pascal3d.images`: image paths confined to the image root, images read;
- :mod:`~pipeline.data.pascal3d.segmentation`: keypoint visibility and the ground-truth planar
  segmentation;
- :mod:`~pipeline.data.pascal3d.records`: the crop (:mod:`pipeline.ops.crop`, the geometry
  ``pph predict`` shares) and the network-pixel keypoints of the prepared records.

Bad input stops with one line (:class:`pipeline.errors.DataError`) naming the file, the entry
index, the field and what was expected.
"""

from __future__ import annotations

from pipeline.data.pascal3d.c3dpo_json import P3D_CLASSES, Pascal3DEntry
from pipeline.data.pascal3d.images import resolve_image_path
from pipeline.data.pascal3d.records import pascal3d_chunks, pascal3d_records
from pipeline.data.pascal3d.scan import (
    Pascal3DSample,
    Pascal3DScan,
    check_3d_frame,
    frame_offsets,
    scan_pascal3d,
)
from pipeline.data.pascal3d.segmentation import (
    c3dpo_box_visibility,
    plane_visibility,
    segmentation_from_keypoints,
)

__all__ = [
    "P3D_CLASSES",
    "Pascal3DEntry",
    "Pascal3DSample",
    "Pascal3DScan",
    "c3dpo_box_visibility",
    "check_3d_frame",
    "frame_offsets",
    "pascal3d_chunks",
    "pascal3d_records",
    "plane_visibility",
    "resolve_image_path",
    "scan_pascal3d",
    "segmentation_from_keypoints",
]
