"""A recursion's pseudo-labelling over a whole unlabeled set, category by category.

Glue between the per-category kernels of :mod:`pipeline.pseudo` and dataset-wide arrays:
samples are grouped by category (each category has its own planes and class offset), each
group runs through the batched kernels, and results are scattered back in sample order.
Keypoints here are **category-local, in pixels**, as stored in the pseudo-label artifacts, and
the results are those artifacts' rows (:class:`~pipeline.pseudo.io.FilteredRows`,
:class:`~pipeline.pseudo.io.TargetRows`).

Randomness is per sample: the search noise of sample ``s`` is drawn from
``category_rng(seed, "search", s)`` (its ``sample_id``) and handed to the batched kernel as
``noise=``, so a sample's targets do not depend on which other samples share its category
batch, shard or process (:mod:`pipeline.runtime.distributed`).

A departure from a literal reading of the paper, measured: plane agreement (sec. 4.1) marks
uncertain every pixel where the planar map of the predicted 2D keypoints disagrees with the
segmentation, so on the remaining certain pixels the reference map of the search (sec. 4.2)
has IoU 1 and no noisy candidate can beat it: the search never moves a keypoint (observed on
the default profile: 0.0 % of keypoints moved in r1). The segmentation branch is trained on
the fully filtered L_E; the search scores candidates against L_E *before* plane agreement (MC
certainty and visibility applied), which keeps the segmentation's evidence where it
disagrees with the current keypoints.
"""

from __future__ import annotations

import numpy as np

from pipeline import UNCERTAIN
from pipeline.data.split import category_rng
from pipeline.errors import DataError
from pipeline.hulls import HullSet
from pipeline.pseudo.agreement import make_pseudo_labels
from pipeline.pseudo.io import FilteredRows, TargetRows
from pipeline.pseudo.mc import MCResult
from pipeline.pseudo.search import draw_noise, search_pseudo_targets
from pipeline.pseudo.visibility import estimate_visibility


def _check_finite(name: str, arrays: list[np.ndarray], sample_ids: list[str], where: str) -> None:
    for sid, a in zip(sample_ids, arrays, strict=True):
        if not np.all(np.isfinite(a)):
            raise DataError(f"{where}: row {sid}: field {name}: non-finite predictions")


def filter_pseudo_labels(
    hulls: HullSet,
    categories: list[str],
    keypoints_2d: list[np.ndarray],
    keypoints_3d: list[np.ndarray],
    labels: np.ndarray,
    certain: np.ndarray,
    sample_ids: list[str],
    use_mc: bool = True,
    use_visibility: bool = True,
    use_agreement: bool = True,
    occlusion_threshold: float = 0.5,
    where: str = "mc",
) -> FilteredRows:
    """Segmentation pseudo-labels L_E: MC certainty, visibility with depth reversal, plane
    agreement (paper sec. 4.1). Per sample ``keypoints_2d[i]`` ``(k_z, 2)`` and
    ``keypoints_3d[i]`` ``(k_z, 3)`` pixels; ``labels``/``certain`` ``(N, H, W)``. Returns the
    rows of the ``filtered`` artifact, in the order of the arguments."""
    _check_finite("keypoints_2d", keypoints_2d, sample_ids, where)
    _check_finite("keypoints_3d", keypoints_3d, sample_ids, where)
    n, h, w = labels.shape
    out_labels = np.full((n, h, w), UNCERTAIN, np.uint8)
    search_labels = np.full((n, h, w), UNCERTAIN, np.uint8)
    direction = np.ones(n, np.int8)
    agreement = np.zeros((n, 2), np.float32)
    visible: list[np.ndarray] = [np.zeros(0, bool)] * n
    cats = np.asarray(categories)
    for cat in hulls.category_names:
        rows = np.flatnonzero(cats == cat)
        if len(rows) == 0:
            continue
        planes = hulls[cat].local_planes()
        offset = hulls.class_offset(cat)
        kp2 = np.stack([keypoints_2d[i] for i in rows]).astype(np.float64)
        kp3 = np.stack([keypoints_3d[i] for i in rows]).astype(np.float64)
        vis = estimate_visibility(
            kp3, planes, offset, labels[rows], certain[rows], threshold=occlusion_threshold
        )
        mc = MCResult(
            labels[rows],
            np.zeros_like(labels[rows]),
            np.zeros((len(rows), h, w), np.float32),
            certain[rows],
            np.zeros((len(rows), h, w), np.float32),
        )
        args = (mc, kp2, vis.depths, vis.plane_visible, planes, offset, h, w)
        filtered = make_pseudo_labels(*args, use_mc=use_mc, use_visibility=use_visibility,
                                      use_agreement=use_agreement)
        # The search compares planes rendered from noisy 2D keypoints with the labels; after
        # plane agreement every certain pixel agrees with the reference map by construction,
        # so the reference would always win. The search therefore sees the labels before that
        # step (MC certainty and visibility only); see this module's docstring.
        for_search = make_pseudo_labels(*args, use_mc=use_mc, use_visibility=use_visibility,
                                        use_agreement=False)
        out_labels[rows] = filtered.labels
        search_labels[rows] = for_search.labels
        direction[rows] = vis.direction
        agreement[rows] = vis.agreement.astype(np.float32)
        for j, i in enumerate(rows):
            visible[i] = vis.plane_visible[j]
    return FilteredRows(list(sample_ids), list(categories), out_labels, search_labels,
                        direction, visible, agreement)


def with_oracle_labels(filtered: FilteredRows, segmentation: np.ndarray, maps: str = "all",
                       where: str = "data") -> FilteredRows:
    """``filtered`` with the ground-truth planar segmentation ``(N, H, W)`` uint8 (the prepared
    data's ``segmentation``, samples in the same order), every pixel certain, as the search's
    labels (``maps="search"``: the segmentation branch still trains on the pseudo-labels) or
    as both label maps (``"all"``); the depth direction, plane visibility and agreement stay
    the filter's.

    A diagnostic, not the method: the ceiling of any filter for the same predictions (what the
    search, and with ``"all"`` the segmentation branch, could reach with perfect labels).
    ``where`` names the data in the error for maps that do not match."""
    if maps not in ("search", "all"):
        raise ValueError(f"with_oracle_labels: maps must be 'search' or 'all', got {maps!r}")
    if filtered.pseudo_labels is None:
        raise ValueError("with_oracle_labels: filtered rows without pseudo_labels")
    expected = filtered.pseudo_labels.shape
    if segmentation.shape != expected:
        raise DataError(f"{where}: field segmentation_png: expected {len(filtered.sample_ids)} "
                        f"maps of {expected[1]}x{expected[2]}, got shape "
                        f"{tuple(segmentation.shape)}")
    labels = np.array(segmentation, dtype=np.uint8)  # a copy: the caller keeps its maps
    if np.any(labels == UNCERTAIN):
        raise DataError(f"{where}: field segmentation_png: value {UNCERTAIN} is the uncertain "
                        "class, not a plane")
    if maps == "search":
        return filtered._replace(search_labels=labels)
    return filtered._replace(pseudo_labels=labels, search_labels=labels.copy())


def search_targets(
    hulls: HullSet,
    categories: list[str],
    keypoints_2d: list[np.ndarray],
    keypoints_3d: list[np.ndarray],
    direction: np.ndarray,
    pseudo_labels: np.ndarray,
    sample_ids: list[str],
    n_candidates: int,
    sigma: float,
    seed: int,
    enabled: bool = True,
    where: str = "mc",
    n_rounds: int = 1,
    threads: int = 1,
) -> TargetRows:
    """2D pseudo-targets by the exploration-exploitation search (paper sec. 4.2, eqs. 6-8);
    ``sigma`` in normalised coordinates. ``enabled=False`` gives plain self-training (the
    target is the prediction itself).

    ``n_rounds`` > 1 repeats the search, each round exploring around the previous round's
    targets (depths stay the prediction's); one round is the paper's single step. The paper
    runs the search online at every training step, so its targets move a little at each of
    many steps; an offline, cacheable search stage gets that accumulation by iterating
    (measured in reports/benchmark.md). The returned plane, candidate and IoU are the last
    round's; ``moved`` compares the final target with the prediction. ``threads`` workers
    render and count at once (:func:`search_pseudo_targets`; no byte depends on it). Returns
    the rows of the ``targets`` artifact, in the order of the arguments."""
    if int(n_rounds) < 1:
        raise ValueError(f"search_targets: n_rounds must be >= 1, got {n_rounds}")
    _check_finite("keypoints_2d", keypoints_2d, sample_ids, where)
    _check_finite("keypoints_3d", keypoints_3d, sample_ids, where)
    n, _h, w = pseudo_labels.shape
    fields = TargetRows._fields[2:]  # after sample_ids, categories
    columns: dict[str, list] = {name: [None] * n for name in fields}
    cats = np.asarray(categories)
    for cat in hulls.category_names:
        rows = np.flatnonzero(cats == cat)
        if len(rows) == 0:
            continue
        kp2 = np.stack([keypoints_2d[i] for i in rows]).astype(np.float64)
        if enabled:
            kp3 = np.stack([keypoints_3d[i] for i in rows]).astype(np.float64)
            depths = direction[rows, None].astype(np.float64) * kp3[..., 2]
            k = kp2.shape[1]
            # (rounds, B, n_Q, K, 2) pixels; round t is the t-th draw of each sample's stream
            noise = np.zeros((n_rounds, len(rows), n_candidates, k, 2))
            for j, i in enumerate(rows):
                rng = category_rng(seed, "search", sample_ids[i])
                for t in range(n_rounds):
                    noise[t, j] = draw_noise(rng, 1, n_candidates, k, sigma * w)[0]
            current = kp2
            for t in range(n_rounds):
                searched = search_pseudo_targets(
                    current,
                    depths,
                    pseudo_labels[rows],
                    hulls[cat].local_planes(),
                    hulls.class_offset(cat),
                    n_candidates=n_candidates,
                    sigma_px=sigma * w,
                    noise=noise[t],
                    threads=threads,
                )
                current = searched.targets.astype(np.float64)
            moved = (searched.targets != kp2.astype(np.float32)).any(-1)
            parts = (searched.targets, searched.chosen_plane, searched.chosen_candidate,
                     searched.iou, moved)
        else:
            k = kp2.shape[1]
            parts = (
                kp2.astype(np.float32),
                np.full((len(rows), k), -1, np.int16),
                np.full((len(rows), k), -1, np.int16),
                np.full((len(rows), k), np.nan, np.float32),
                np.zeros((len(rows), k), bool),
            )
        for name, values in zip(fields, parts, strict=True):
            for j, i in enumerate(rows):
                columns[name][i] = values[j]
    return TargetRows(list(sample_ids), list(categories), **columns)
