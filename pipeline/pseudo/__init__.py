"""Pseudo-label generation (paper section "Pseudo-label Generation and Semi-supervised Learning").

Conventions for the whole package: keypoints are row vectors, 2D ``(B, K, 2)`` in pixels (OpenCV
pixel centres, as in :mod:`pipeline.raster`) and 3D ``(B, K, 3)`` with x-y in the same pixel
frame and z a depth (smaller = closer), with ``(B, K)`` bool masks beside them. Each call works on
**one category**: ``planes`` ``(P, V)`` holds that category's local keypoint indices (-1 padded)
and local plane ``p`` is segmentation class ``class_offset + p + 1`` (``class_offset`` = number of
global planes before the category; background is 0). Pseudo-labels are uint8 ``(B, H, W)`` class
maps with ``255 = uncertain``. Noise std given "normalised" is a fraction of the image size.

Modules, in pipeline order:

* :mod:`~pipeline.pseudo.welch`: vectorised Welch t-test (scipy semantics, defined zero-variance).
* :mod:`~pipeline.pseudo.mc`: MC-dropout certainty of segmentation logits.
* :mod:`~pipeline.pseudo.visibility`: depth-direction choice and plane occlusion.
* :mod:`~pipeline.pseudo.agreement`: the segmentation pseudo-labels.
* :mod:`~pipeline.pseudo.search`: 2D pseudo-targets by exploration-exploitation (eqs. 6-8).
"""

from pipeline.pseudo.agreement import UNCERTAIN, PseudoLabels, make_pseudo_labels
from pipeline.pseudo.mc import MCResult, mc_certainty
from pipeline.pseudo.search import SearchResult, draw_noise, search_pseudo_targets, sigma_to_px
from pipeline.pseudo.visibility import VisibilityResult, estimate_visibility
from pipeline.pseudo.welch import welch_t_test

__all__ = [
    "UNCERTAIN",
    "MCResult",
    "PseudoLabels",
    "SearchResult",
    "VisibilityResult",
    "draw_noise",
    "estimate_visibility",
    "make_pseudo_labels",
    "mc_certainty",
    "search_pseudo_targets",
    "sigma_to_px",
    "welch_t_test",
]
