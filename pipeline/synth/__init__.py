"""The embedded default dataset: procedural images of planar objects (paper-style PPH data).

Five categories (car, chair, diningtable, tvmonitor, sofa; the built-in hull set
``synthetic``), each a canonical 3D template with a linear basis of non-rigid shape variation
(:mod:`~pipeline.synth.templates`), seen from any azimuth by an orthographic camera
(:mod:`~pipeline.synth.camera`), painted with per-plane-class textures, shading, clutter
backgrounds, noise and blur (:mod:`~pipeline.synth.appearance`), and generated with keypoints,
depth-tested visibility and z-buffered planar-map segmentation (:mod:`~pipeline.synth.generator`).

Keypoints are row vectors ``(N, K, 2)`` / ``(N, K, 3)`` with a ``(N, K)`` visibility mask; 2D in
pixels (OpenCV pixel-centre convention), 3D in the camera frame in pixel units (x right, y down,
z forward) with ``keypoints_2d == keypoints_3d[..., :2]``.
"""

from pipeline.synth.generator import (
    SynthConfig,
    SynthSamples,
    generate,
    generate_mixed,
    visibility_from_depth,
)
from pipeline.synth.templates import CATEGORIES, sample_shapes, shape_basis, template

__all__ = [
    "CATEGORIES",
    "SynthConfig",
    "SynthSamples",
    "generate",
    "generate_mixed",
    "sample_shapes",
    "shape_basis",
    "template",
    "visibility_from_depth",
]
