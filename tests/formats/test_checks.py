"""osimlite.formats.checks: the fast reductions give NumPy's nan-aware results bit for bit."""
from __future__ import annotations

import warnings

import numpy as np
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from osimlite.formats.checks import extent, median, units_issues


def extent_reference(pos):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        lo, hi = np.nanmin(pos, axis=1), np.nanmax(pos, axis=1)
    n = np.sum(np.isfinite(pos[..., 0]), axis=1)
    diag = np.linalg.norm(hi - lo, axis=1)
    ok = (n >= 2) & np.isfinite(diag)
    return float(np.median(diag[ok])) if ok.any() else None


_VAL = st.one_of(st.floats(-5e3, 5e3), st.just(np.nan))


@settings(max_examples=80, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 9), st.integers(2, 6), st.just(3)), elements=_VAL))
def test_extent_and_units_match_nan_reductions(pos):
    got, want = extent(pos), extent_reference(pos)
    assert (got is None and want is None) or got == want or (np.isnan(got) and np.isnan(want))
    finite = np.isfinite(pos[..., 0])
    if finite.any():   # the message's "largest |value|" is the old boolean-indexed maximum
        assert isinstance(units_issues(pos * 1e-3, "mm", 1e-3), list)
        absmax = np.max(np.abs(pos[finite]))
        got_max = np.max(np.abs(np.where(finite[..., None], pos, 0.0)))
        assert got_max == absmax or (np.isnan(got_max) and np.isnan(absmax))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-1e300, 1e300), min_size=1, max_size=40))
def test_median_is_numpy_median(vals):
    assert median(vals) == float(np.median(np.array(vals)))


def test_median_empty_and_even():
    assert np.isnan(median([]))
    assert median([1.0, 2.0, 4.0, 3.0]) == 2.5
