"""Exploration-exploitation search for 2D keypoint pseudo-targets (paper eqs. 6-8).

One call handles a batch of one category (local ``planes`` ``(P, V)``; local plane ``p`` is
class ``c(p) = class_offset + p + 1``). Inputs are the 2D prediction ``Y`` ``(B, K, 2)``
(pixels), the chosen-direction depths ``(B, K)`` and the segmentation pseudo-labels ``L``
``(B, H, W)`` uint8 (255 = uncertain; *certain* = ``L != 255``). The search runs under no
gradient (plain numpy) and is deterministic given ``rng`` or ``noise``.

Candidates. Candidate 0 is the reference map ``M_R`` (the prediction itself); candidates
``1..n_Q`` add Gaussian noise to the x-y of **all** keypoints (depths are not perturbed):
``Y + noise[q - 1]``, ``noise ~ N(0, sigma_px**2)`` per coordinate (``sigma_px`` a scalar or an
``(x, y)`` pair; :func:`sigma_to_px` converts the paper's normalised std, 0.01, into pixels:
``0.01 * W`` in x, ``0.01 * H`` in y). Every candidate is rendered with all planes and the
front-most planar map decides each plane's *visible region* in that candidate.

IoU of plane ``p`` in candidate ``q``, over certain pixels:
``I = |vis_q(p) ∩ {L = c(p)}|``, ``U = |(vis_q(p) ∪ {L = c(p)}) ∩ certain|``, IoU ``= I / U``
(0 when ``U = 0``). Pixels whose label is uncertain count neither way.

Eq. 6. For keypoint ``i``, among the planes whose polygon lists ``i``, a plane *qualifies* when
its class has at least one certain pseudo-label pixel and its reference-map IoU is > 0 (so a
plane hidden or absent in the reference never qualifies). ``P_hat_i`` is the qualifying plane
of largest reference IoU, ties to the lower plane index; none qualifying: ``P_hat_i`` = empty.

Eq. 7. The selected candidate of plane ``p`` is the ``q`` in ``0..n_Q`` of largest IoU of ``p``,
ties to the lowest ``q`` (so the reference wins ties). It depends on ``p`` only, so the set
``P_U`` of eq. 8 is ``{(p, q*(p)) : p = P_hat_j for some keypoint j}``.

Eq. 8. Keypoint ``i``'s target is the mean over the pairs ``(p, q*(p))`` in ``P_U`` whose plane
lists ``i`` of the candidate's position of ``i`` (``Y_i`` for ``q = 0``, ``Y_i + noise`` else);
``Y_i`` itself where ``P_hat_i`` is empty. Keypoints whose planes all lack certain pixels are
therefore never moved, and without any certain pixel the targets are the predictions.

Fast path: the ``n_Q + 1`` maps of ``CHUNK`` samples at a time in one
:func:`pipeline.ops.raster.render_planar_maps` call, then the IoU counts of every (map, plane)
pair in one numba pass over their pixels (a ``np.bincount`` over (map, plane) keys did the same
but cost ~2.5 ms per sample at n_Q = 32, 64 x 64; the kernel ~0.3 ms). Both kernels release the
GIL, so ``threads`` workers take chunks at once; a sample's counts do not depend on its chunk
or on the thread count, so neither changes a byte. Chunks also keep the maps small (a whole
category's maps at once were ~100 MB, paid in page faults). Eqs. 6-8 are numpy array
operations; no Python loop over samples, candidates, planes or keypoints.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numba
import numpy as np

from pipeline import UNCERTAIN
from pipeline.ops.raster import render_planar_maps
from pipeline.pseudo.visibility import check_category_planes

__all__ = ["SearchResult", "draw_noise", "search_pseudo_targets", "sigma_to_px"]

CHUNK = 8  # samples per render-and-count call: (n_Q + 1) * CHUNK maps
_UNCERTAIN_LOCAL = -(1 << 40)  # below every certain label's local index (-1 - class_offset)


class SearchResult(NamedTuple):
    """2D pseudo-targets of a batch (B samples, K keypoints)."""

    targets: np.ndarray  # (B, K, 2) float32: pseudo-target pixels (eq. 8)
    chosen_plane: np.ndarray  # (B, K) int16: P_hat_i, local plane index (eq. 6); -1 none
    chosen_candidate: np.ndarray  # (B, K) int16: q*(P_hat_i), 0 = reference (eq. 7); -1 none
    iou: np.ndarray  # (B, K) float32: IoU of (P_hat_i, q*(P_hat_i)); NaN none
    moved: np.ndarray  # (B, K) bool: target differs from the prediction


@numba.njit(cache=True, nogil=True)
def _iou_counts_kernel(maps, labels, class_offset, n_planes, inter, vis_certain, lab_count):
    """One pass over every pixel of every map; see _iou_counts."""
    n_batch, n_q1, n_pix = maps.shape
    local = np.empty(n_pix, dtype=np.int64)  # label as a local plane; _UNCERTAIN_LOCAL
    for b in range(n_batch):
        for j in range(n_pix):
            lab = labels[b, j]
            if lab == UNCERTAIN:
                local[j] = _UNCERTAIN_LOCAL
            else:
                local[j] = np.int64(lab) - (class_offset + 1)
                if 0 <= local[j] < n_planes:
                    lab_count[b, local[j]] += 1
        for q in range(n_q1):
            for j in range(n_pix):
                p = maps[b, q, j]
                if p >= 0 and local[j] != _UNCERTAIN_LOCAL:
                    vis_certain[b, q, p] += 1
                    if p == local[j]:
                        inter[b, q, p] += 1


def _iou_counts(maps: np.ndarray, labels: np.ndarray, class_offset: int, n_planes: int):
    """IoU pixel counts of every (sample, candidate, plane).

    Args:
        maps: (B, n_Q + 1, HW) int32 planar maps (-1 background).
        labels: (B, HW) uint8 pseudo-labels, 255 = uncertain.

    Returns:
        inter (B, n_Q + 1, P) int64 ``|vis ∩ {L = c(p)}|``; vis_certain (B, n_Q + 1, P) int64
        ``|vis ∩ certain|``; lab_count (B, P) int64 ``|L = c(p)|``.
    """
    n_batch, n_q1, _ = maps.shape
    inter = np.zeros((n_batch, n_q1, n_planes), dtype=np.int64)
    vis_certain = np.zeros((n_batch, n_q1, n_planes), dtype=np.int64)
    lab_count = np.zeros((n_batch, n_planes), dtype=np.int64)
    _iou_counts_kernel(np.ascontiguousarray(maps), np.ascontiguousarray(labels),
                       int(class_offset), int(n_planes), inter, vis_certain, lab_count)
    return inter, vis_certain, lab_count


def _candidate_counts(cand, depths, labels, planes, class_offset, height, width, threads):
    """IoU counts (:func:`_iou_counts`) of the candidate maps, ``CHUNK`` samples per call.

    Args:
        cand: (B, n_Q + 1, K, 2) float64 candidate keypoints; depths (B, K) float64.
        labels: (B, HW) uint8 pseudo-labels; threads: workers (>= 1).
    """
    n_batch, n_q1, n_kp, _ = cand.shape
    n_planes = planes.shape[0]

    def counts(start: int):
        stop = min(start + CHUNK, n_batch)
        n = stop - start
        maps = render_planar_maps(
            cand[start:stop].reshape(n * n_q1, n_kp, 2),
            np.repeat(depths[start:stop], n_q1, axis=0),
            planes, height, width, return_masks=False,
        ).planar_map.reshape(n, n_q1, height * width)
        return _iou_counts(maps, labels[start:stop], class_offset, n_planes)

    starts = range(0, n_batch, CHUNK)
    if threads > 1 and len(starts) > 1:
        with ThreadPoolExecutor(min(threads, len(starts))) as pool:
            parts = list(pool.map(counts, starts))
    else:
        parts = [counts(start) for start in starts]
    if not parts:  # an empty batch
        shape = (0, n_q1, n_planes)
        return (np.zeros(shape, np.int64), np.zeros(shape, np.int64),
                np.zeros((0, n_planes), np.int64))
    return tuple(np.concatenate(arrays) for arrays in zip(*parts, strict=True))


def sigma_to_px(sigma: float, height: int, width: int) -> tuple[float, float]:
    """Normalised noise std (fraction of the image size) -> (x, y) std in pixels."""
    return float(sigma) * width, float(sigma) * height


def _as_rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)


def draw_noise(rng, n_batch: int, n_candidates: int, n_keypoints: int,
               sigma_px) -> np.ndarray:
    """Pixel offsets of the candidates: (B, n_Q, K, 2) float64 ``N(0, sigma_px**2)``.

    Args:
        rng: np.random.Generator, or a seed for ``np.random.default_rng``.
        n_batch, n_candidates, n_keypoints: B, n_Q, K.
        sigma_px: std in pixels, a scalar or an (x, y) pair, >= 0.
    """
    sigma = np.broadcast_to(np.asarray(sigma_px, dtype=np.float64), (2,))
    if not (np.isfinite(sigma).all() and (sigma >= 0).all()):
        raise ValueError(f"draw_noise: sigma_px must be finite and >= 0, got {sigma_px!r}")
    z = _as_rng(rng).standard_normal((n_batch, n_candidates, n_keypoints, 2))
    return z * sigma


def search_pseudo_targets(
    keypoints_2d: np.ndarray,
    depths: np.ndarray,
    pseudo_labels: np.ndarray,
    planes: np.ndarray,
    class_offset: int,
    n_candidates: int = 32,
    sigma_px=0.64,
    rng=None,
    noise: np.ndarray | None = None,
    threads: int = 1,
) -> SearchResult:
    """2D keypoint pseudo-targets from segmentation pseudo-labels (module docstring).

    Args:
        keypoints_2d: (B, K, 2) float predicted 2D keypoints, pixels (finite).
        depths: (B, K) float depths in the chosen direction.
        pseudo_labels: (B, H, W) uint8 class ids, 255 = uncertain.
        planes: (P, V) int local keypoint indices per plane, -1 padded.
        class_offset: number of global planes before this category.
        n_candidates: n_Q >= 0 noisy candidates (besides the reference).
        sigma_px: noise std in pixels, scalar or (x, y); default 0.64 = 0.01 * 64.
        rng: np.random.Generator or seed (None: fresh entropy); unused when ``noise`` is given.
        noise: optional (B, n_Q, K, 2) pixel offsets to use instead of drawing them (then
            ``n_candidates`` must equal its n_Q).
        threads: workers that render and count chunks of samples at once (the result does
            not depend on it).

    Returns:
        SearchResult: targets (B, K, 2) float32, chosen_plane (B, K) int16, chosen_candidate
        (B, K) int16, iou (B, K) float32, moved (B, K) bool.
    """
    name = "search_pseudo_targets"
    keypoints_2d = np.asarray(keypoints_2d, dtype=np.float64)
    if keypoints_2d.ndim != 3 or keypoints_2d.shape[2] != 2:
        raise ValueError(f"{name}: keypoints_2d must have shape (B, K, 2), got "
                         f"{keypoints_2d.shape}")
    if not np.isfinite(keypoints_2d).all():
        raise ValueError(f"{name}: keypoints_2d must be finite")
    n_batch, n_kp, _ = keypoints_2d.shape
    depths = np.asarray(depths, dtype=np.float64)
    if depths.shape != (n_batch, n_kp):
        raise ValueError(f"{name}: depths must have shape (B, K) = {(n_batch, n_kp)}, got "
                         f"{depths.shape}")
    planes = check_category_planes(planes, class_offset, n_kp, name)
    n_planes = planes.shape[0]
    pseudo_labels = np.asarray(pseudo_labels)
    if (pseudo_labels.ndim != 3 or pseudo_labels.shape[0] != n_batch
            or pseudo_labels.dtype != np.uint8):
        raise ValueError(f"{name}: pseudo_labels must be uint8 (B={n_batch}, H, W), got dtype "
                         f"{pseudo_labels.dtype} and shape {pseudo_labels.shape}")
    _, height, width = pseudo_labels.shape
    if noise is None:
        if int(n_candidates) < 0:
            raise ValueError(f"{name}: n_candidates must be >= 0, got {n_candidates}")
        noise = draw_noise(rng, n_batch, int(n_candidates), n_kp, sigma_px)
    else:
        noise = np.asarray(noise, dtype=np.float64)
        if noise.shape != (n_batch, int(n_candidates), n_kp, 2):
            raise ValueError(f"{name}: noise must have shape (B, n_Q, K, 2) = "
                             f"{(n_batch, int(n_candidates), n_kp, 2)}, got {noise.shape}")
        if not np.isfinite(noise).all():
            raise ValueError(f"{name}: noise must be finite")
    if int(threads) < 1:
        raise ValueError(f"{name}: threads must be >= 1, got {threads}")

    # Candidate keypoints: (B, n_Q + 1, K, 2), candidate 0 = the prediction.
    cand = np.concatenate([keypoints_2d[:, None], keypoints_2d[:, None] + noise], axis=1)
    inter, vis_certain, lab_count = _candidate_counts(
        cand, depths, pseudo_labels.reshape(n_batch, height * width), planes, class_offset,
        height, width, int(threads))
    lab_count = lab_count[:, None]  # (B, 1, P): |L = c(p)|

    union = vis_certain + lab_count - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)  # (B, n_Q + 1, P)

    # Eq. 6: best qualifying reference plane per keypoint.
    member = np.zeros((n_planes, n_kp), dtype=bool)  # plane p lists keypoint i
    rows, cols = np.nonzero(planes >= 0)
    member[rows, planes[rows, cols]] = True
    iou_ref = iou[:, 0]  # (B, P)
    qualifies = (lab_count[:, 0] > 0) & (iou_ref > 0)  # (B, P)
    score = np.where(qualifies, iou_ref, -1.0)  # (B, P)
    score_kp = np.where(member[None], score[:, :, None], -1.0)  # (B, P, K)
    chosen_plane = score_kp.argmax(axis=1)  # (B, K), ties -> lowest plane
    has_plane = np.take_along_axis(score_kp, chosen_plane[:, None], axis=1)[:, 0] > 0

    # Eq. 7: best candidate per plane, ties -> lowest candidate (reference first).
    best_q = iou.argmax(axis=1)  # (B, P)
    best_iou = np.take_along_axis(iou, best_q[:, None], axis=1)[:, 0]  # (B, P)

    # Eq. 8: P_U = planes chosen by some keypoint, each with its best candidate.
    in_pu = np.zeros((n_batch, n_planes), dtype=bool)
    b_idx = np.broadcast_to(np.arange(n_batch)[:, None], chosen_plane.shape)
    in_pu[b_idx[has_plane], chosen_plane[has_plane]] = True
    # Position of keypoint i in plane p's selected candidate: (B, P, K, 2).
    pos = cand[np.arange(n_batch)[:, None], best_q]  # (B, P, K, 2)
    use = in_pu[:, :, None] & member[None]  # (B, P, K)
    n_use = use.sum(axis=1)  # (B, K)
    total = np.where(use[..., None], pos, 0.0).sum(axis=1)  # (B, K, 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / n_use[..., None]
    targets = np.where(has_plane[..., None], mean, keypoints_2d)

    cp = np.where(has_plane, chosen_plane, -1)
    cq = np.where(has_plane, np.take_along_axis(best_q, chosen_plane, axis=1), -1)
    ciou = np.where(has_plane, np.take_along_axis(best_iou, chosen_plane, axis=1), np.nan)
    targets32 = targets.astype(np.float32)
    return SearchResult(
        targets=targets32,
        chosen_plane=cp.astype(np.int16),
        chosen_candidate=cq.astype(np.int16),
        iou=ciou.astype(np.float32),
        moved=(targets32 != keypoints_2d.astype(np.float32)).any(axis=-1),
    )
