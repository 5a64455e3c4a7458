"""osimlite.formats.fixed.format_rows: byte-identical to C's '%16.8f' (Python's ``%``), row by row."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from osimlite.formats.fixed import format_rows


def reference(values: np.ndarray) -> bytes:
    fmt = "\t".join(["%16.8f"] * values.shape[1]) + "\n"
    return "".join(fmt % tuple(row) for row in values.tolist()).encode("ascii")


# exact ties of x·1e8 (k/512 = k·195312.5e-8), values that round across a digit or to -0,
# the table's edge (|x| ~ 1e4) and what it leaves to '%' (NaN, inf, large)
SPECIAL = [1 / 512, -1 / 512, 3 / 512, 5 / 512, 2.5e-8, 1.5e-8, 0.5e-8, -0.5e-8, 1e-9, -1e-9, 0.0, -0.0,
           0.999999995, -0.999999995, 9.999999995, 99.99999999999, 9999.99999999, 9999.999999995, 10000.0,
           -9999.99999999, 1e-300, 5e-324, 123456.789, -2.5, 0.125, 1e15, np.nan, np.inf, -np.inf,
           np.nextafter(1 / 512, 1), np.nextafter(1 / 512, 0), np.nextafter(-1 / 512, 0), 1234.56785, 0.1, 0.7]


def test_special_values():
    v = np.array(SPECIAL, dtype=float)
    for shape in ((1, v.size), (v.size, 1), (5, 7)):
        x = v[: shape[0] * shape[1]].reshape(shape)
        assert format_rows(x) == reference(x)
    ok = np.array([[0.1, -2.0], [1 / 512, 3.0]])
    assert format_rows(ok) == reference(ok)


def test_random_gait_like_tables():
    rng = np.random.default_rng(7)
    x = rng.normal(size=(300, 60)) * 10.0 ** rng.integers(-10, 4, size=(300, 60))
    x[::7, 3] = rng.integers(-4000, 4000, size=x[::7, 3].shape) / 512   # exact ties
    assert format_rows(x) == reference(x)
    x[5, 5] = np.nan
    x[9, 0] = 2e6
    assert format_rows(x) == reference(x)


def test_empty_and_shape():
    assert format_rows(np.zeros((0, 3))) == b""
    with pytest.raises(ValueError):
        format_rows(np.zeros(3))


_FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.floats(-1e4, 1e4), st.floats(-1.0, 1.0), st.floats(-1e-6, 1e-6),
                    st.integers(-5_120_000, 5_120_000).map(lambda k: k / 512),       # exact ties
                    st.integers(-10 ** 12, 10 ** 12).map(lambda k: k / 1e8))       # 8-decimal values


@settings(max_examples=200, deadline=None)
@given(st.lists(_FLOATS, min_size=1, max_size=60), st.integers(1, 6))
def test_matches_percent_formatting(vals, cols):
    n = len(vals) // cols * cols or cols
    x = np.resize(np.array(vals, dtype=float), n).reshape(-1, cols)
    assert format_rows(x) == reference(x)
