"""Welch's unequal-variance two-sample t-test, vectorised over every axis but the sample axis.

The semantics are those of ``scipy.stats.ttest_ind(a, b, axis=axis, equal_var=False)`` with the
two-sided alternative, computed in float64:

* ``v = sum((x - mean)**2) / (n - 1)`` per sample (ddof = 1), ``se2 = v_a / n_a + v_b / n_b``;
* ``t = (mean_a - mean_b) / sqrt(se2)``;
* Welch-Satterthwaite ``df = se2**2 / ((v_a / n_a)**2 / (n_a - 1) + (v_b / n_b)**2 / (n_b - 1))``;
* ``p = 2 * stdtr(df, -|t|)`` (Student's t survival function, ``scipy.special.stdtr``).

Choices beyond scipy (documented and tested):

* **Both variances zero** (scipy gives NaN for equal means): equal means give ``t = 0, p = 1``
  (no evidence of a difference: *uncertain*); different means give ``t = +-inf, p = 0``
  (scipy agrees there: *certain*). If exactly one variance is zero the ordinary formulas apply
  (then ``df = n_other - 1``).
* **Constant samples have exactly zero variance.** Means and variances are computed about the
  first element of each sample (``x0 + mean(x - x0)``; the mean difference as
  ``(x0_a - x0_b) + (mean(a - x0_a) - mean(b - x0_b))``, so large common offsets cancel
  first). A sample whose values are all equal thus has variance exactly 0 and mean exactly
  ``x0``, whereas scipy's plain mean can leave a rounding residue (``mean([0.1] * 3) != 0.1``)
  and a spurious ~1e-34 variance, so whether scipy sees the zero-variance case depends on
  rounding. Elsewhere the two agree to rounding (p-values to 1e-9, tested).
* Deviations are divided by the pair's largest ``|deviation|`` before squaring and ``df`` is
  computed from the variance shares ``(v/n) / se2``, so nothing under- or overflows for finite
  inputs with ``|x| < 1e307`` (scipy's ``df`` overflows beyond ~1e75 and its variances
  underflow for spreads below ~1e-160). ``t`` is then finite except in the zero-variance case
  or where the mean difference exceeds ~1e308 standard errors (``t = +-inf``, ``p = 0``);
  ``p`` is always in [0, 1].
* NaN inputs propagate to NaN ``t`` and ``p`` (no ``nan_policy``); samples smaller than 2 along
  ``axis`` are an error (the variance is undefined), as are non-numeric inputs.
"""

from __future__ import annotations

import numpy as np
from scipy import special

__all__ = ["welch_t_test"]


def _centred(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x0, mean - x0, deviations from the mean) over axis 0, about the first sample x0."""
    x0 = x[0]
    d = x - x0  # (n, ...)
    md = d.mean(axis=0)
    return x0, md, d - md


def welch_t_test(
    a: np.ndarray,
    b: np.ndarray,
    axis: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Two-sided Welch t-test between samples ``a`` and ``b`` along ``axis``.

    Args:
        a: (..., n_a, ...) real samples; n_a >= 2 along ``axis``.
        b: (..., n_b, ...) real samples; n_b >= 2 along ``axis``. The other axes of ``a`` and
            ``b`` must broadcast against each other.
        axis: the sample axis (of both inputs).

    Returns:
        t: float64 statistic, shape = broadcast of the non-sample axes (0-d arrays for 1-d input).
        p: float64 two-sided p-value in [0, 1], same shape; see the module docstring for the
            zero-variance cases.
    """
    try:
        a = np.asarray(a, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"welch_t_test: a and b must be real numeric arrays: {err}") from None
    if a.ndim == 0 or b.ndim == 0:
        raise ValueError("welch_t_test: a and b must have at least one (sample) axis")
    try:
        a = np.moveaxis(a, axis, 0)
        b = np.moveaxis(b, axis, 0)
    except np.exceptions.AxisError:
        raise ValueError(
            f"welch_t_test: axis {axis} is out of range for a of shape {a.shape} "
            f"and b of shape {b.shape}") from None
    n_a, n_b = a.shape[0], b.shape[0]
    if n_a < 2 or n_b < 2:
        raise ValueError(
            f"welch_t_test: each sample needs at least 2 values along axis {axis}, "
            f"got n_a={n_a}, n_b={n_b}")
    try:
        np.broadcast_shapes(a.shape[1:], b.shape[1:])
    except ValueError:
        raise ValueError(
            f"welch_t_test: the non-sample axes must broadcast; got a {a.shape[1:]} and "
            f"b {b.shape[1:]} (sample axis moved first)") from None

    x0_a, md_a, dev_a = _centred(a)  # (...), (...), (n_a, ...)
    x0_b, md_b, dev_b = _centred(b)
    # Deviations are divided by the largest |deviation| of the pair, so the squares neither
    # underflow (tiny spreads) nor overflow (huge ones); t and df are scale-free.
    scale = np.maximum(np.abs(dev_a).max(axis=0), np.abs(dev_b).max(axis=0))  # (...)
    scale = np.where(scale > 0, scale, 1.0)
    dev_a = dev_a / scale
    dev_b = dev_b / scale
    vn_a = np.einsum("i...,i...->...", dev_a, dev_a) / ((n_a - 1) * n_a)  # v_a / n_a / scale**2
    vn_b = np.einsum("i...,i...->...", dev_b, dev_b) / ((n_b - 1) * n_b)
    se2 = vn_a + vn_b  # (...) squared standard error / scale**2
    with np.errstate(over="ignore"):
        # mean_a - mean_b, grouped so that large common offsets cancel exactly first
        diff = ((x0_a - x0_b) + (md_a - md_b)) / scale

    with np.errstate(divide="ignore", invalid="ignore"):
        t = diff / np.sqrt(se2)
        r_a = vn_a / se2
        r_b = vn_b / se2
        df = 1.0 / (r_a * r_a / (n_a - 1) + r_b * r_b / (n_b - 1))
        zero = se2 == 0.0
        if np.any(zero):
            # Both variances zero: t = 0 for equal means, +-inf otherwise.
            t = np.where(zero, np.where(diff == 0.0, 0.0, np.copysign(np.inf, diff)), t)
            df = np.where(zero, 1.0, df)  # any finite df: stdtr(df, 0) = 0.5, stdtr(df, -inf) = 0
    p = 2.0 * special.stdtr(df, -np.abs(t))
    p = np.minimum(p, 1.0)
    return np.asarray(t), np.asarray(p)
