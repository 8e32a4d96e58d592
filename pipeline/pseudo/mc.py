"""Monte Carlo dropout certainty of segmentation logits (paper: "Monte Carlo Dropout").

The segmentation branch is run ``N_D`` times with dropout on, giving logits ``(B, N_D, S, H, W)``
(``S`` classes: background 0 and the planes of all categories). Per pixel ``u``:

* ``M_u = argmax_s mean_{N_D} softmax_s`` (most probable class by mean softmax) and ``N_u`` the
  second most probable (``argmax`` over ``s != M_u``). Ties go to the lower class index, for both
  ``M`` and ``N`` (first maximum, the numpy / torch ``argmax`` rule).
* Welch's two-sided t-test (:func:`pipeline.pseudo.welch.welch_t_test`, float64) on the ``N_D``
  logits of class ``M_u`` against the ``N_D`` logits of class ``N_u``. The pixel is *certain*
  when ``p < alpha`` (paper: uncertain if ``p >= 0.05``).

Choices: the softmax is taken over all ``S`` classes of each pass (not only the sample's
category); identical passes (dropout off) give zero variances, so ``M`` and ``N`` with different
logits are certain and equal logits uncertain (see ``welch``); non-finite logits give NaN
``p_value`` and are never certain. Memory: the softmax is accumulated one pass at a time (one
``(B, S, H, W)`` buffer), and only the two chosen classes' logits ``(B, N_D, H, W)`` are gathered
for the test. torch tensors (any device) are reduced with torch and moved to the CPU only after
the gather; numpy arrays with numpy.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pipeline import UNCERTAIN
from pipeline.pseudo.welch import welch_t_test

__all__ = ["MCResult", "mc_certainty", "mean_softmax"]

MAX_CLASSES = UNCERTAIN  # class ids must fit uint8 below the 'uncertain' value 255


class MCResult(NamedTuple):
    """Per-pixel MC-dropout statistics of a batch (B images, H x W pixels)."""

    labels: np.ndarray  # (B, H, W) uint8: M, most probable class by mean softmax
    second: np.ndarray  # (B, H, W) uint8: N, second most probable class
    p_value: np.ndarray  # (B, H, W) float32: Welch two-sided p of logits(M) vs logits(N)
    certain: np.ndarray  # (B, H, W) bool: p_value < alpha
    mean_prob: np.ndarray  # (B, H, W) float32: mean softmax probability of M


def _top2_numpy(logits: np.ndarray):
    """(M, N, mean prob of M, logits of M, logits of N) from numpy logits (B, N_D, S, H, W)."""
    n_passes = logits.shape[1]
    prob_sum = None
    for d in range(n_passes):
        z = logits[:, d].astype(np.float64)  # (B, S, H, W)
        z -= z.max(axis=1, keepdims=True)
        np.exp(z, out=z)
        z /= z.sum(axis=1, keepdims=True)
        prob_sum = z if prob_sum is None else prob_sum + z
    mean_prob = prob_sum / n_passes  # (B, S, H, W)
    first = mean_prob.argmax(axis=1)  # (B, H, W)
    p_first = np.take_along_axis(mean_prob, first[:, None], axis=1)[:, 0]
    np.put_along_axis(mean_prob, first[:, None], -np.inf, axis=1)
    second = mean_prob.argmax(axis=1)
    v_m = np.take_along_axis(logits, first[:, None, None], axis=2)[:, :, 0]  # (B, N_D, H, W)
    v_n = np.take_along_axis(logits, second[:, None, None], axis=2)[:, :, 0]
    return first, second, p_first, v_m, v_n


def mean_softmax(logits):
    """Mean over the ``N_D`` passes of the softmax over classes, float64, of a torch tensor
    ``(B, N_D, S, H, W)``: ``(B, S, H, W)``, the pass sums taken in pass order."""
    import torch

    with torch.no_grad():
        prob_sum = None
        for d in range(logits.shape[1]):
            z = torch.softmax(logits[:, d].double(), dim=1)  # (B, S, H, W)
            prob_sum = z if prob_sum is None else prob_sum.add_(z)
        return prob_sum / logits.shape[1]


def _top2_torch(logits, mean_prob=None):
    """Same as _top2_numpy for a torch tensor (``mean_prob``: its :func:`mean_softmax` when the
    caller has it already); returns numpy arrays."""
    import torch

    with torch.no_grad():
        n_passes = logits.shape[1]
        mean_prob = mean_softmax(logits) if mean_prob is None else mean_prob.clone()
        first = mean_prob.argmax(dim=1)  # (B, H, W)
        p_first = mean_prob.gather(1, first[:, None])[:, 0]
        mean_prob.scatter_(1, first[:, None], -torch.inf)
        second = mean_prob.argmax(dim=1)
        idx_shape = (logits.shape[0], n_passes, 1, *logits.shape[3:])
        v_m = logits.gather(2, first[:, None, None].expand(idx_shape))[:, :, 0]
        v_n = logits.gather(2, second[:, None, None].expand(idx_shape))[:, :, 0]
        out = (first, second, p_first, v_m, v_n)
        return tuple(x.detach().cpu().numpy() for x in out)


def mc_certainty(logits, alpha: float = 0.05, mean_prob=None) -> MCResult:
    """Most probable class and its Welch-test certainty from Monte Carlo dropout logits.

    Args:
        logits: (B, N_D, S, H, W) float logits (numpy array or torch tensor) of N_D >= 2
            dropout passes over S classes, 2 <= S <= 255.
        alpha: significance level in (0, 1]; a pixel is certain when p < alpha.
        mean_prob: for torch logits, their :func:`mean_softmax` if the caller computed it
            (it is not computed twice); None computes it.

    Returns:
        MCResult: labels (B, H, W) uint8, second (B, H, W) uint8, p_value (B, H, W) float32,
        certain (B, H, W) bool, mean_prob (B, H, W) float32.
    """
    if not 0.0 < float(alpha) <= 1.0:
        raise ValueError(f"mc_certainty: alpha must be in (0, 1], got {alpha}")
    is_torch = type(logits).__module__.startswith("torch")
    if not is_torch:
        logits = np.asarray(logits)
        if not np.issubdtype(logits.dtype, np.floating):
            raise ValueError(
                f"mc_certainty: logits must be a float array, got dtype {logits.dtype}"
            )
    elif not logits.is_floating_point():
        raise ValueError(f"mc_certainty: logits must be a float tensor, got {logits.dtype}")
    shape = tuple(logits.shape)
    if len(shape) != 5:
        raise ValueError(f"mc_certainty: logits must have shape (B, N_D, S, H, W), got {shape}")
    _, n_passes, n_classes, _, _ = shape
    if n_passes < 2:
        raise ValueError(f"mc_certainty: need N_D >= 2 dropout passes, got {n_passes}")
    if not 2 <= n_classes <= MAX_CLASSES:
        raise ValueError(
            f"mc_certainty: need 2 <= S <= {MAX_CLASSES} classes (uint8 labels, 255 is "
            f"'uncertain'), got S={n_classes}"
        )

    if mean_prob is not None and (not is_torch or tuple(mean_prob.shape) != shape[:1] + shape[2:]):
        raise ValueError("mc_certainty: mean_prob must be the torch logits' (B, S, H, W) mean")
    top2 = _top2_torch(logits, mean_prob) if is_torch else _top2_numpy(logits)
    first, second, p_first, v_m, v_n = top2
    _, p = welch_t_test(v_m, v_n, axis=1)  # (B, H, W)
    with np.errstate(invalid="ignore"):
        certain = p < alpha
    return MCResult(
        labels=first.astype(np.uint8),
        second=second.astype(np.uint8),
        p_value=p.astype(np.float32),
        certain=certain,
        mean_prob=p_first.astype(np.float32),
    )
