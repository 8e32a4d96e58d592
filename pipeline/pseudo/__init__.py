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

Over a whole unlabeled set, for the stages: :mod:`~pipeline.pseudo.inference` (MC-dropout
inference of a model, the ``infer`` rows), :mod:`~pipeline.pseudo.labelling` (``filter`` and
``search``), :mod:`~pipeline.pseudo.quality` (their metrics), :mod:`~pipeline.pseudo.io` (the
artifacts' typed rows) and :mod:`~pipeline.pseudo.store` (their Parquet schemas, parts, shards).

Import the submodules themselves (``from pipeline.pseudo.mc import mc_certainty``): this file
imports nothing, so each stage depends on the modules it uses only.
"""
