"""PPH: semi-supervised 3D shape and pose learning with Piecewise Planar Hulls.

The importable library behind the DVC pipeline (Can, Liniger, Paudel, Van Gool, CVPR 2023).
Nothing here reads ``params.yaml``: the stage modules in ``stages/`` parse the configuration
and call these functions with explicit arguments, so everything is usable from a notebook.

Conventions, stated once for the whole package:

- Keypoints are row vectors: 2D ``(B, K, 2)``, 3D ``(B, K, 3)``, with a ``(B, K)`` bool mask
  (visibility, definedness or category membership) next to them.
- ``K`` is either a category's own keypoint count ``k_z`` ("local") or the global count
  ``k = sum_z k_z`` over all categories of a hull set ("global", the paper's eq. 2); the
  :class:`pipeline.hulls.HullSet` owns the mapping between the two.
- Pixel coordinates follow OpenCV: the centre of the pixel in column ``u``, row ``v`` is at
  ``(x=u, y=v)``; x points right, y down. Normalised image coordinates are
  ``x_n = (x + 0.5) / W`` in ``[0, 1]``.
- 3D keypoints live in the camera frame of an orthographic camera: ``X[..., :2]`` is the image
  position, ``z`` the depth, larger = farther.
- Segmentation classes: 0 is the shared background, the global plane ``p`` is class ``p + 1``;
  :data:`UNCERTAIN` (255) marks a pixel without a label: uncertain in a pseudo-label, ignored
  by the segmentation loss.
"""

__version__ = "0.1.0"

UNCERTAIN = 255  # uint8 class id of a pixel without a label (the one definition)
