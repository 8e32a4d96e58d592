"""welch_t_test against scipy.stats.ttest_ind(equal_var=False) and its documented edge cases."""

import warnings

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy import stats

from pipeline.pseudo.welch import welch_t_test

P_ATOL = 1e-9  # p-values equal scipy's to this absolute tolerance
T_RTOL = 1e-9


def scipy_welch(a, b, axis=0):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = stats.ttest_ind(np.asarray(a, np.float64), np.asarray(b, np.float64), axis=axis,
                              equal_var=False)
    return np.asarray(res.statistic), np.asarray(res.pvalue)


def assert_matches_scipy(a, b, axis=0):
    t, p = welch_t_test(a, b, axis=axis)
    t_ref, p_ref = scipy_welch(a, b, axis=axis)
    assert t.shape == t_ref.shape and p.shape == p_ref.shape
    assert t.dtype == np.float64 and p.dtype == np.float64
    np.testing.assert_allclose(p, p_ref, rtol=0, atol=P_ATOL)
    np.testing.assert_allclose(t, t_ref, rtol=T_RTOL, atol=1e-12)


def test_random_logit_maps_match_scipy():
    rng = np.random.default_rng(0)
    a = rng.normal(0.0, 1.0, size=(50, 16, 16))
    b = rng.normal(0.3, 2.0, size=(50, 16, 16))
    assert_matches_scipy(a, b)


@pytest.mark.parametrize("axis", [0, 1, 2, -1])
def test_axis_and_unequal_sizes(axis):
    rng = np.random.default_rng(1)
    shape_a = [4, 5, 6]
    shape_b = [4, 5, 6]
    shape_a[axis] = 7
    shape_b[axis] = 3
    a = rng.normal(size=shape_a)
    b = rng.normal(0.5, 3.0, size=shape_b)
    assert_matches_scipy(a, b, axis=axis)


def test_broadcast_other_axes():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(6, 3, 1))
    b = rng.normal(size=(5, 1, 4))
    t, p = welch_t_test(a, b)
    assert t.shape == p.shape == (3, 4)
    t_ref, p_ref = scipy_welch(np.broadcast_to(a, (6, 3, 4)), np.broadcast_to(b, (5, 3, 4)))
    np.testing.assert_allclose(p, p_ref, rtol=0, atol=P_ATOL)
    np.testing.assert_allclose(t, t_ref, rtol=T_RTOL)


def test_tiny_samples_n2():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(2, 50))
    b = rng.normal(1.0, 1.0, size=(2, 50))
    assert_matches_scipy(a, b)


@pytest.mark.parametrize("scale", [1e12, 1e-12, 1e60, 1e-60])
def test_huge_and_tiny_values(scale):
    rng = np.random.default_rng(4)
    a = scale * rng.normal(size=(20, 30))
    b = scale * rng.normal(0.4, 1.5, size=(15, 30))
    assert_matches_scipy(a, b)


@pytest.mark.parametrize(("offset", "scale"), [(1e6, 1.0), (-1e9, 1e3)])
def test_large_offsets(offset, scale):
    """Ill-conditioned for scipy's plain mean: p still equal to 1e-9; t is checked against scipy
    on the same data shifted back exactly (x - offset is exact here by Sterbenz's lemma)."""
    rng = np.random.default_rng(4)
    a = offset + scale * rng.normal(size=(20, 30))
    b = offset + scale * rng.normal(0.4, 1.5, size=(15, 30))
    t, p = welch_t_test(a, b)
    _, p_ref = scipy_welch(a, b)
    np.testing.assert_allclose(p, p_ref, rtol=0, atol=P_ATOL)
    t_ref, p_exact = scipy_welch(a - offset, b - offset)
    np.testing.assert_allclose(t, t_ref, rtol=1e-12)
    np.testing.assert_allclose(p, p_exact, rtol=0, atol=1e-13)


def test_tiny_spread_does_not_underflow():
    # scipy's squared deviations underflow to 0 here; ours are scaled first.
    a = np.array([0.0, 2e-200, 1e-200])
    b = np.array([1e-200, 3e-200, 5e-200])
    t, p = welch_t_test(a, b)
    t_ref, p_ref = scipy_welch(a * 1e200, b * 1e200)
    np.testing.assert_allclose([t, p], [t_ref, p_ref], rtol=1e-12)


def test_one_constant_sample_matches_scipy():
    rng = np.random.default_rng(5)
    a = np.full((8, 10), 3.0)  # exact mean, so scipy's variance is exactly 0 too
    b = rng.normal(3.0, 1.0, size=(8, 10))
    assert_matches_scipy(a, b)
    assert_matches_scipy(b, a)


def test_zero_variances_equal_means_is_uncertain():
    t, p = welch_t_test(np.full(10, 0.1), np.full(10, 0.1))
    assert t == 0.0 and p == 1.0
    t, p = welch_t_test(np.full((5, 3), -2.0), np.full((7, 3), -2.0))
    assert (t == 0.0).all() and (p == 1.0).all()


def test_zero_variances_different_means_is_certain():
    t, p = welch_t_test(np.full(10, 0.1), np.full(10, 0.2))
    assert t == -np.inf and p == 0.0
    t, p = welch_t_test(np.full(4, 5.0), np.full(3, 1.0))
    assert t == np.inf and p == 0.0
    # scipy agrees on this case (its NaN is only for equal means)
    _, p_ref = scipy_welch(np.full(4, 5.0), np.full(3, 1.0))
    assert p_ref == 0.0


def test_constant_samples_with_rounding_residue():
    # mean([0.1] * 3) != 0.1 in floating point (scipy sees a ~1e-34 variance); ours is exactly 0
    assert np.full(3, 0.1).mean() != 0.1
    t, p = welch_t_test(np.full((3, 2), 0.1), np.full((3, 2), 0.1))
    assert (t == 0).all() and (p == 1).all()
    t, p = welch_t_test(np.full(3, 0.1), np.full(3, 0.1 + 2**-55))
    assert t == -np.inf and p == 0.0


def test_nan_propagates():
    a = np.array([1.0, np.nan, 2.0])
    t, p = welch_t_test(a, np.array([1.0, 2.0, 3.0]))
    assert np.isnan(t) and np.isnan(p)


def test_input_errors():
    with pytest.raises(ValueError, match="at least 2"):
        welch_t_test(np.ones(1), np.ones(3))
    with pytest.raises(ValueError, match="out of range"):
        welch_t_test(np.ones((3, 2)), np.ones((3, 2)), axis=2)
    with pytest.raises(ValueError, match="broadcast"):
        welch_t_test(np.ones((3, 2)), np.ones((3, 4)))
    with pytest.raises(ValueError, match="numeric"):
        welch_t_test(np.array(["a", "b"]), np.ones(3))


def _spread_ok(x):
    """Constant with a variance numpy computes as 0, or a spread well above rounding noise whose
    variance's square does not underflow in scipy's Welch-Satterthwaite df (spread > 1e-70;
    where scipy is reliable). A constant sample whose mean rounds (five copies of 6.19e16: the
    mean is 8 off) gets a variance of 80 from scipy, and a t several times too small."""
    lo, hi = x.min(), x.max()
    if lo == hi:
        return np.var(x, ddof=1) == 0
    return (hi - lo) > 1e-6 * max(abs(lo), abs(hi)) and hi - lo > 1e-70


sample = hnp.arrays(np.float64, st.integers(2, 8),
                    elements=st.floats(-1e75, 1e75, allow_nan=False, allow_infinity=False))


@settings(max_examples=150, deadline=None)
@given(sample, sample)
@example(np.array([1.0, 1.0]), np.array([2.22507386e-313, 0.0]))  # t overflows: inf, p = 0
@example(np.full(5, 6.191088506196436e16), np.array([0.0, 1.0]))  # scipy's mean rounds (above)
def test_property_matches_scipy_where_defined(a, b):
    t, p = welch_t_test(a, b)
    assert 0.0 <= p <= 1.0
    assert not np.isnan(t)
    both_constant = a.min() == a.max() and b.min() == b.max()
    if both_constant:
        if a[0] == b[0]:
            assert t == 0.0 and p == 1.0
        else:
            assert np.isinf(t) and p == 0.0
        return
    # |t| <= 11 |mean_a - mean_b| / (largest range) for n <= 8 (a range d gives a variance of at
    # least d^2 / (2 (n - 1))), so t is finite unless that bound leaves float64; beyond it t may
    # overflow to +-inf, as documented (e.g. a = [1, 1], b = [2e-313, 0]: t ~ 1e313).
    spread = max(np.ptp(a), np.ptp(b))
    if abs(a.mean() - b.mean()) / 1e300 < spread:
        assert np.isfinite(t)
    elif np.isinf(t):
        assert p == 0.0
    if _spread_ok(a) and _spread_ok(b):
        t_ref, p_ref = scipy_welch(a, b)
        assert abs(p - p_ref) <= P_ATOL
        assert abs(t - t_ref) <= T_RTOL * abs(t_ref) + 1e-12


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(np.float64, st.tuples(st.integers(2, 6), st.integers(1, 4)),
                  elements=st.floats(-1e100, 1e100, allow_nan=False, allow_infinity=False)),
       hnp.arrays(np.float64, st.tuples(st.integers(2, 6), st.integers(1, 4)),
                  elements=st.floats(-1e100, 1e100, allow_nan=False, allow_infinity=False)))
def test_property_large_values_terminate_and_stay_defined(a, b):
    if a.shape[1] != b.shape[1]:
        b = np.resize(b, (b.shape[0], a.shape[1]))
    t, p = welch_t_test(a, b)
    assert t.shape == p.shape == (a.shape[1],)
    assert not np.isnan(t).any() and not np.isnan(p).any()
    assert ((p >= 0) & (p <= 1)).all()
    # infinite t only in the documented cases (both variances zero with different means, or
    # |t| beyond float64), always with p = 0; equal constant samples give t = 0, p = 1
    assert (p[np.isinf(t)] == 0).all()
    const_equal = (a.min(0) == a.max(0)) & (b.min(0) == b.max(0)) & (a[0] == b[0])
    assert (t[const_equal] == 0).all() and (p[const_equal] == 1).all()
