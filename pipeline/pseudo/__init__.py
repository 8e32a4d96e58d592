"""Pseudo-label generation (paper section "Pseudo-label Generation and Semi-supervised Learning").

Conventions for the whole package: keypoints are row vectors, 2D ``(B, K, 2)`` in pixels (OpenCV
pixel centres, as in :mod:`pipeline.ops.raster`) and 3D ``(B, K, 3)`` with x-y in the same pixel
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

Over a whole unlabeled set, for the stages: :mod:`~pipeline.pseudo.inference` (MC-dropout rows,
``infer``), :mod:`~pipeline.pseudo.labelling` (``filter`` and ``search``),
:mod:`~pipeline.pseudo.quality` (their metrics) and :mod:`~pipeline.pseudo.io` (the artifacts).
"""

# The names below load their module on first use (PEP 562), not on ``import pipeline.pseudo``:
# importing one submodule (``pipeline.pseudo.mc`` for MC dropout in training) runs this file, and
# an eager import of every submodule would tie each stage's DVC code dependencies to all of them
# (tests/test_dvc_deps.py follows the imports of each stage).
_EXPORTS = {
    "UNCERTAIN": "agreement",
    "PseudoLabels": "agreement",
    "make_pseudo_labels": "agreement",
    "MCResult": "mc",
    "mc_certainty": "mc",
    "SearchResult": "search",
    "draw_noise": "search",
    "search_pseudo_targets": "search",
    "sigma_to_px": "search",
    "VisibilityResult": "visibility",
    "estimate_visibility": "visibility",
    "welch_t_test": "welch",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
