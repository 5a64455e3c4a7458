"""Tests for osimlite.functions: OpenSim oracle (bit-exact SimmSpline), scalar reference ports,
finite-difference derivatives, and XML reading (wrapped/unwrapped forms, errors with line numbers)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from lxml import etree

from osimlite.errors import ReadError
from osimlite.model.functions import (FUNCTION_TAGS, Constant, GCVSpline, LinearFunction, MultiplierFunction, PiecewiseConstantFunction, PiecewiseLinearFunction, PolynomialFunction, SimmSpline, Sine, StepFunction, read_function, read_function_property)

from tests.conftest import SHARED, oracle, requires_shared
from tests.oracle_util import run_opensim

TINY, ROUNDOFF = 1e-7, 2e-13


# ------------------------------------------------------------------------------------------------
# straightforward scalar ports of OpenSim's C++ (the reference the vectorised code must match)
# ------------------------------------------------------------------------------------------------

def ref_bisect(x, a):
    i, j = 0, len(x)
    while True:
        k = (i + j) // 2
        if a < x[k]:
            j = k
        elif a > x[k + 1]:
            i = k
        else:
            return k


def ref_simm(f: SimmSpline, a: float, order: int) -> float:
    """SimmSpline::calcValue / calcDerivative, line by line."""
    x, y, b, c, d = (list(map(float, v)) for v in (f.x, f.y, f.b, f.c, f.d))
    n = len(x)
    if a < x[0]:
        return [y[0] + (a - x[0]) * b[0], b[0], 0.0][order]
    if a > x[n - 1]:
        return [y[n - 1] + (a - x[n - 1]) * b[n - 1], b[n - 1], 0.0][order]
    if abs(a - x[0]) <= ROUNDOFF:
        return [y[0], b[0], 2.0 * c[0]][order]
    if abs(a - x[n - 1]) <= ROUNDOFF:
        return [y[n - 1], b[n - 1], 2.0 * c[n - 1]][order]
    k = 0 if n < 3 else ref_bisect(x, a)
    dx = a - x[k]
    if order == 0:
        return y[k] + dx * (b[k] + dx * (c[k] + dx * d[k]))
    if order == 1:
        return b[k] + dx * (2.0 * c[k] + 3.0 * dx * d[k])
    return 2.0 * c[k] + 6.0 * dx * d[k]


def ref_pl(f: PiecewiseLinearFunction, a: float, order: int) -> float:
    x, y, b = (list(map(float, v)) for v in (f.x, f.y, f.b))
    n = len(x)
    if a < x[0]:
        return [y[0] + (a - x[0]) * b[0], b[0]][order]
    if a > x[n - 1]:
        return [y[n - 1] + (a - x[n - 1]) * b[n - 1], b[n - 1]][order]
    if abs(a - x[0]) <= ROUNDOFF:
        return [y[0], b[0]][order]
    if abs(a - x[n - 1]) <= ROUNDOFF:
        return [y[n - 1], b[n - 1]][order]
    k = ref_bisect(x, a)
    return [y[k] + (a - x[k]) * b[k], b[k]][order]


def ref_pc(f: PiecewiseConstantFunction, a: float) -> float:
    x, y = list(map(float, f.x)), list(map(float, f.y))
    n = len(x)
    if a < x[0] or abs(a - x[0]) <= ROUNDOFF:
        return y[0]
    if a > x[n - 1] or abs(a - x[n - 1]) <= ROUNDOFF:
        return y[n - 1]
    return y[ref_bisect(x, a)]


def same_bits(a, b) -> np.ndarray:
    """Elementwise: both NaN, or equal including the sign of zero."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return (np.isnan(a) & np.isnan(b)) | ((a == b) & (np.signbit(a) == np.signbit(b)))


def probe_points(x, rng=None, n_random=25) -> np.ndarray:
    """Knots, midpoints, ±1 ulp, the 2e-13 snap zone, random inside, ±50 % outside."""
    x = np.asarray(x, float)
    lo, hi = x[0], x[-1]
    span = max(hi - lo, 1e-3)
    rng = np.random.default_rng(0) if rng is None else rng
    pts = [x, (x[:-1] + x[1:]) / 2, np.nextafter(x, np.inf), np.nextafter(x, -np.inf),
           [lo - 1e-14, lo + 1e-14, hi - 1e-14, hi + 1e-14, lo + 2e-13, hi - 2e-13, lo + 3e-13, hi - 3e-13,
            lo - 0.5 * span, hi + 0.5 * span, lo - 0.1 * span, hi + 0.25 * span],
           rng.uniform(lo, hi, n_random)]
    return np.concatenate([np.ravel(p) for p in pts])


# ------------------------------------------------------------------------------------------------
# vectorised == scalar port (hypothesis)
# ------------------------------------------------------------------------------------------------

@st.composite
def knot_sets(draw, min_n=2, max_n=14):
    n = draw(st.integers(min_n, max_n))
    x0 = draw(st.floats(-10, 10, allow_nan=False))
    gaps = draw(st.lists(st.one_of(st.floats(1e-3, 3.0), st.sampled_from([0.0, 1e-9, 5e-8, 1e-7, 1e-13])),
                         min_size=n - 1, max_size=n - 1))
    x = np.concatenate([[x0], x0 + np.cumsum(gaps)]) if n > 1 else np.array([x0])
    x = np.maximum.accumulate(x)          # rounding in cumsum never makes x decrease
    y = np.array(draw(st.lists(st.floats(-5, 5, allow_nan=False), min_size=n, max_size=n)))
    return x, y


_hyp = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@_hyp
@given(knot_sets(), st.integers(0, 2**32 - 1))
def test_simmspline_vectorised_equals_scalar_port(xy, seed):
    x, y = xy
    f = SimmSpline(x, y)
    pts = np.concatenate([probe_points(x, np.random.default_rng(seed)), [np.nan, np.inf, -np.inf, -0.0, 0.0]])
    for order, fn in enumerate((f.value, f.derivative, f.second_derivative)):
        ref = np.array([ref_simm(f, float(a), order) for a in pts])
        got = fn(pts)
        assert got.shape == pts.shape and got.dtype == np.float64
        bad = ~same_bits(got, ref)
        assert not bad.any(), (order, pts[bad], got[bad], ref[bad])
        # shape handling: same bits for a 2-D array and for scalars (SimmSpline has a scalar fast path)
        assert same_bits(fn(pts[:12].reshape(3, 4)), ref[:12].reshape(3, 4)).all()
        scal = [fn(float(a)) for a in pts]
        assert all(np.shape(v) == () and isinstance(v, np.float64) for v in scal)
        assert same_bits(scal, ref).all()
        assert same_bits(fn(np.float64(pts[3])), ref[3]) and same_bits(fn(np.array(pts[3])), ref[3])


@_hyp
@given(knot_sets(min_n=1), st.integers(0, 2**32 - 1))
def test_piecewise_vectorised_equals_scalar_port(xy, seed):
    x, y = xy
    pl, pc = PiecewiseLinearFunction(x, y), PiecewiseConstantFunction(x, y)
    pts = np.concatenate([probe_points(x, np.random.default_rng(seed)), [np.inf, -np.inf]])
    for order, fn in enumerate((pl.value, pl.derivative)):
        ref = np.array([ref_pl(pl, float(a), order) for a in pts])
        assert same_bits(fn(pts), ref).all()
    assert same_bits(pc.value(pts), [ref_pc(pc, float(a)) for a in pts]).all()
    assert (pc.derivative(pts) == 0).all()


@_hyp
@given(knot_sets(min_n=4, max_n=4))
def test_simmspline_fmm_properties(xy):
    """n = 4: the single interpolating cubic; extrapolation is linear with the end slope."""
    x, y = xy
    if np.min(np.diff(x)) < 0.05:
        return
    f = SimmSpline(x, y)
    cubic = np.polyfit(x, y, 3)
    t = np.linspace(x[0], x[-1], 21)
    scale = 1 + np.abs(y).max()
    np.testing.assert_allclose(f.value(t), np.polyval(cubic, t), atol=1e-8 * scale * (1 + np.ptp(x) ** 3))
    np.testing.assert_allclose(f.value(x), y, atol=1e-9 * scale)
    out = x[-1] + np.array([0.5, 2.0])
    np.testing.assert_allclose(f.value(out), y[-1] + (out - x[-1]) * f.b[-1], rtol=0, atol=0)


def test_simmspline_known_cases():
    line = SimmSpline([0, 2], [1, 5])
    np.testing.assert_array_equal(line.value([-1, 0, 1, 2, 3]), [-1, 1, 3, 5, 7])
    np.testing.assert_array_equal(line.derivative([-1, 1, 3]), [2, 2, 2])
    para = SimmSpline([0, 1, 2], [0, 1, 4])           # n = 3 → the interpolating parabola x²
    np.testing.assert_allclose(para.value([0.5, 1.5]), [0.25, 2.25], atol=1e-15)
    np.testing.assert_allclose(para.derivative(2.0), 4.0, atol=1e-14)
    np.testing.assert_allclose(para.value(3.0), 4.0 + 4.0, atol=1e-14)      # linear extrapolation
    assert para.second_derivative(3.0) == 0.0


def test_piecewise_constant_knot_behaviour():
    f = PiecewiseConstantFunction(np.arange(5.0), 10 * np.arange(5.0))
    np.testing.assert_array_equal(f.value([-1, 0, 0.5, 1, 1.5, 2, 3, 3.5, 4, 9]), [0, 0, 0, 10, 10, 20, 20, 30, 40, 40])


def test_piecewise_linear_extrapolates():
    f = PiecewiseLinearFunction([0, 1, 3], [0, 2, 3])
    np.testing.assert_array_equal(f.value([-1, 0.5, 2, 5]), [-2, 1, 2.5, 4])
    np.testing.assert_array_equal(f.derivative([-1, 0.5, 2, 5]), [2, 2, 0.5, 0.5])


def test_simple_functions():
    assert LinearFunction.from_slope_intercept(2, 3).value(4) == 11
    assert LinearFunction((0.5, 0.1)).linear_slope == 0.5
    assert LinearFunction((1, 0)).is_linear_unit_slope() and LinearFunction((-1, 2)).is_linear_unit_slope()
    assert not LinearFunction((1, 0, 0)).is_linear_unit_slope() and LinearFunction((1, 0, 0)).linear_slope is None
    assert SimmSpline([0, 1], [0, 1]).linear_slope is None
    assert MultiplierFunction(LinearFunction((1, 0)), 1.0).linear_slope is None      # as OpenSim's dynamic_cast
    np.testing.assert_array_equal(PolynomialFunction((1, 2, 3)).value([0, 1, 2]), [3, 6, 11])
    np.testing.assert_array_equal(PolynomialFunction((1, 2, 3)).derivative([0, 1, 2]), [2, 4, 6])
    np.testing.assert_allclose(StepFunction(0, 1, 10, 20).value(0.25), 11.03515625)       # quintic, not cubic
    np.testing.assert_array_equal(StepFunction(0, 1, 10, 20).value([-1, 0, 1, 2]), [10, 10, 20, 20])
    np.testing.assert_array_equal(StepFunction(1, 0, 10, 20).value([-1, 0.0, 1.0, 2]), [20, 20, 10, 10])
    np.testing.assert_allclose(Sine(2, 3, 0.5, 1).value(0.2), 2 * math.sin(0.6 + 0.5) + 1, rtol=1e-15)
    assert Constant(3.5).value(np.zeros((2, 2))).shape == (2, 2)
    assert Constant(3.5).value(1.0) == 3.5 and Constant(3.5).value_n(np.zeros((4, 0))).shape == (4,)
    m = MultiplierFunction(SimmSpline([0, 1, 2], [0, 1, 0]), 2.0)
    np.testing.assert_array_equal(m.value([0.5, 3]), 2 * SimmSpline([0, 1, 2], [0, 1, 0]).value([0.5, 3]))
    with pytest.raises(ValueError):
        StepFunction(1, 1)
    with pytest.raises(ValueError):
        SimmSpline([0], [0])
    with pytest.raises(ValueError):
        SimmSpline([0, 2, 1], [0, 1, 2])
    with pytest.raises(ValueError):
        GCVSpline(np.arange(6.0), np.zeros(6), 3, error_variance=float("nan"))
    with pytest.raises(ValueError):
        GCVSpline(np.arange(5.0), np.zeros(5), 3)          # needs n >= 2m = 6
    with pytest.raises(ValueError):
        LinearFunction((1, 2, 3)).value(1.0)


def test_n_argument_form():
    f = LinearFunction((0.5, -2.0, 0.1))
    X = np.array([[1.0, 2.0], [0.0, -1.0], [3.0, 0.5]])
    np.testing.assert_array_equal(f.value_n(X), 0.5 * X[:, 0] - 2.0 * X[:, 1] + 0.1)
    np.testing.assert_array_equal(f.gradient_n(X), np.tile([0.5, -2.0], (3, 1)))
    assert f.value_n(np.zeros((2, 5, 2))).shape == (2, 5)
    m = MultiplierFunction(f, 3.0)
    assert m.nargs == 2
    np.testing.assert_array_equal(m.value_n(X), 3.0 * f.value_n(X))
    np.testing.assert_array_equal(m.gradient_n(X), 3.0 * f.gradient_n(X))
    s = SimmSpline([0, 1, 2, 3], [0, 1, 0, 1])
    np.testing.assert_array_equal(s.value_n(X[:, :1]), s.value(X[:, 0]))
    g = s.gradient_n(X)
    np.testing.assert_array_equal(g[:, 0], s.derivative(X[:, 0]))
    assert (g[:, 1] == 0).all()
    with pytest.raises(ValueError):
        f.value_n(X[:, :1])


# ------------------------------------------------------------------------------------------------
# derivatives vs central finite differences
# ------------------------------------------------------------------------------------------------

_gx = np.linspace(0.0, 3.0, 9)
FD_CASES = {
    "Constant": (Constant(2.5), np.array([-1.0, 0.3, 7.0])),
    "LinearFunction": (LinearFunction((1.7, -0.3)), np.array([-1.0, 0.3, 7.0])),
    "PolynomialFunction": (PolynomialFunction((0.3, -1.0, 2.0, 0.5)), np.linspace(-2, 2, 9)),
    "SimmSpline": (SimmSpline([0, 0.5, 1.3, 2.0, 3.1, 4.0], [0, 0.2, -0.4, 0.3, 0.35, 0.1]),
                   np.array([-1.0, 0.25, 0.9, 1.3 + 1e-3, 2.6, 3.5, 5.0])),
    "SimmSpline2": (SimmSpline([0, 1], [0, 2]), np.array([-1.0, 0.5, 2.0])),
    "GCVSpline3": (GCVSpline(_gx, np.sin(_gx), 2), np.array([-0.7, 0.2, 1.1, 2.9, 3.6])),
    "GCVSpline5": (GCVSpline(_gx, np.sin(_gx), 3), np.array([-0.7, 0.2, 1.1, 2.9, 3.6])),
    "GCVSpline7": (GCVSpline(_gx, np.sin(_gx), 4), np.array([-0.7, 0.2, 1.1, 2.9, 3.6])),
    "PiecewiseLinearFunction": (PiecewiseLinearFunction([0, 1, 3], [0, 2, 3]), np.array([-1.0, 0.5, 2.0, 5.0])),
    "PiecewiseConstantFunction": (PiecewiseConstantFunction([0, 1, 3], [0, 2, 3]), np.array([-1.0, 0.5, 2.0, 5.0])),
    "MultiplierFunction": (MultiplierFunction(SimmSpline([0, 1, 2, 3], [0, 1, 0, 2]), 1.3), np.array([-1.0, 0.4, 2.5, 4.0])),
    "Sine": (Sine(1.5, 2.0, 0.3, -1.0), np.linspace(-2, 2, 9)),
    "StepFunction": (StepFunction(0.2, 1.4, -1.0, 2.0), np.array([-1.0, 0.3, 0.8, 1.3, 2.0])),
}


@pytest.mark.parametrize("name", sorted(FD_CASES))
def test_derivative_matches_finite_differences(name):
    f, x = FD_CASES[name]
    h = 1e-6
    fd = (f.value(x + h) - f.value(x - h)) / (2 * h)
    np.testing.assert_allclose(f.derivative(x), fd, rtol=1e-6, atol=1e-7)
    assert f.derivative(x).shape == x.shape and f.value(x.reshape(-1, 1)).shape == (x.size, 1)


def test_gcvspline_is_natural_interpolant():
    x = np.array([0.0, 0.4, 1.1, 1.5, 2.7, 3.0, 3.8, 4.4, 5.0])
    y = np.cos(x) + 0.1 * x
    for m in (1, 2, 3, 4):
        f = GCVSpline(x, y, m)
        np.testing.assert_allclose(f.value(x), y, atol=1e-12)
        spl = f._spl
        for j in range(m, 2 * m - 1):              # natural end conditions
            np.testing.assert_allclose(spl([x[0], x[-1]], nu=j), 0.0, atol=1e-9)
        # outside: the degree m-1 Taylor polynomial; for m = 2 (cubic) that is linear
        if m == 2:
            np.testing.assert_allclose(f.value(x[-1] + 1.0), y[-1] + f.derivative(x[-1]), rtol=1e-12)
        if m == 1:
            assert f.value(-3.0) == y[0] and f.derivative(-3.0) == 0.0


# ------------------------------------------------------------------------------------------------
# XML reading
# ------------------------------------------------------------------------------------------------

def xml(text: str):
    return etree.fromstring(text.strip().encode())


def test_read_wrapped_and_unwrapped():
    wrapped = xml("<function><LinearFunction><coefficients> 1 0</coefficients></LinearFunction></function>")
    f = read_function(wrapped)
    assert isinstance(f, LinearFunction) and f.coefficients == (1.0, 0.0) and f.kind == "LinearFunction"
    un = read_function(xml('<LinearFunction name="function"><coefficients>-1 0.25</coefficients></LinearFunction>'))
    assert un.coefficients == (-1.0, 0.25) and un.is_linear_unit_slope()
    cc = read_function(xml("""<coupled_coordinates_function>
        <!-- a comment -->
        <LinearFunction name="function"><coefficients>0.5 0 1e-3</coefficients></LinearFunction>
        </coupled_coordinates_function>"""))
    assert cc.coefficients == (0.5, 0.0, 1e-3) and cc.nargs == 2


@pytest.mark.parametrize("tag", ["SimmSpline", "NaturalCubicSpline", "natCubicSpline"])
def test_read_spline_tags(tag):
    el = xml(f'<function><{tag} name="f"><x> 0 1 2.5e0 4</x>\n<y>0 -1 0.5 NaN</y></{tag}></function>')
    f = read_function(el)
    assert isinstance(f, SimmSpline) and f.kind == tag
    np.testing.assert_array_equal(f.x, [0, 1, 2.5, 4])
    assert np.isnan(f.y[-1])
    assert not f.x.flags.writeable


def test_read_all_types_and_defaults():
    doc = xml("""<Owner>
      <Constant name="a"><value>2.5</value></Constant>
      <PolynomialFunction name="b"><coefficients>1 2 3</coefficients></PolynomialFunction>
      <GCVSpline name="c"><half_order>2</half_order><error_variance>0</error_variance>
         <x>0 1 2 3</x><y>0 1 0 1</y><weights>1 1 1 1</weights><coefficients>0 0 0 0</coefficients></GCVSpline>
      <PiecewiseLinearFunction name="d"><x>0 1</x><y>1 3</y></PiecewiseLinearFunction>
      <PiecewiseConstantFunction name="e"><x>0 1</x><y>1 3</y></PiecewiseConstantFunction>
      <MultiplierFunction name="f"><function><Constant name="function"><value>1</value></Constant></function>
         <scale>1.25</scale></MultiplierFunction>
      <Sine name="g"><omega>2</omega></Sine>
      <StepFunction name="h"/>
      <Constant name="i"/>
      <LinearFunction name="j"/>
      <k><MultiplierFunction><function><MultiplierFunction><function><Constant><value>2</value></Constant>
         </function><scale>3</scale></MultiplierFunction></function><scale>0.5</scale></MultiplierFunction></k>
    </Owner>""")
    r = {n: read_function_property(doc, n) for n in "abcdefghijk"}
    assert r["a"].constant == 2.5 and r["i"].constant == 0.0
    assert r["b"].coefficients == (1, 2, 3)
    assert isinstance(r["c"], GCVSpline) and r["c"].degree == 3
    assert isinstance(r["d"], PiecewiseLinearFunction) and isinstance(r["e"], PiecewiseConstantFunction)
    assert r["f"].value(0.0) == 1.25
    assert (r["g"].amplitude, r["g"].omega, r["g"].phase, r["g"].offset) == (1, 2, 0, 0)
    assert (r["h"].transition_start_time, r["h"].transition_end_time, r["h"].start_value, r["h"].end_value) == (0.99, 1.01, 0, 1)
    assert r["j"].coefficients == (1.0, 0.0)
    assert r["k"].value(7.0) == 3.0
    assert read_function_property(doc, "missing") is None


def test_read_function_property_forms():
    own = xml('<TransformAxis name="r1"><coordinates>q</coordinates><axis>1 0 0</axis>'
              '<LinearFunction name="function"><coefficients>1 0</coefficients></LinearFunction></TransformAxis>')
    assert read_function_property(own, "function").coefficients == (1.0, 0.0)
    own3 = xml("<TransformAxis><function><Constant><value>0</value></Constant></function></TransformAxis>")
    assert read_function_property(own3, "function").constant == 0.0
    unnamed = xml("<TransformAxis><axis>1 0 0</axis><SimmSpline><x>0 1</x><y>0 1</y></SimmSpline></TransformAxis>")
    assert isinstance(read_function_property(unnamed, "function"), SimmSpline)
    empty = xml("<TransformAxis><function>\n  <!-- nothing -->\n</function></TransformAxis>")
    assert read_function_property(empty, "function") is None
    assert read_function(xml("<function/>")) is None


def _raises(text, *fragments, line=None, path="model.osim"):
    with pytest.raises(ReadError) as ei:
        read_function(xml(text), path=path)
    msg = str(ei.value)
    for frag in fragments:
        assert frag in msg, msg
    if line is not None:
        assert ei.value.line == line, msg
    assert ei.value.path == path and msg.startswith(path)
    return ei.value


def test_read_errors():
    e = _raises("<function>\n<FancySpline><x>0 1</x></FancySpline></function>", "FancySpline", "SimmSpline",
                "MultiplierFunction", line=2)
    assert "model.osim:2" in str(e)
    _raises('<FancySpline name="function">\n<a>1</a><b>2</b></FancySpline>', "FancySpline", "supported", line=1)
    _raises("<function><SimmSpline>\n<x>0 1 2</x>\n<y>0 1e 2</y></SimmSpline></function>", "malformed number", "'1e'",
            line=3)
    _raises("<function><SimmSpline><x>0 1 2</x><y>0 1_0 2</y></SimmSpline></function>", "'1_0'")
    _raises("<function>\n<SimmSpline><x>0 1 2</x><y>0 1</y></SimmSpline></function>", "3 values", "2", line=2)
    _raises("<function>\n\n<natCubicSpline><x>0</x><y>0</y></natCubicSpline></function>", "at least 2", line=3)
    _raises("<function><SimmSpline><x>0 2 1</x><y>0 1 0</y></SimmSpline></function>", "non-decreasing")
    _raises("<function><GCVSpline><half_order>3</half_order><error_variance>nan</error_variance>"
            "<x>0 1 2 3 4 5</x><y>0 1 0 1 0 1</y></GCVSpline></function>", "error_variance", "finite")
    _raises("<function><GCVSpline><half_order>5</half_order><x>0 1</x><y>0 1</y></GCVSpline></function>", "half_order")
    _raises("<function><GCVSpline><half_order>3</half_order><x>0 1 2</x><y>0 1 2</y></GCVSpline></function>",
            "at least 6")
    _raises("<function><Constant><value>1 2</value></Constant></function>", "exactly one number")
    _raises("<function><LinearFunction><coefficients></coefficients></LinearFunction></function>", "coefficients")
    _raises("<function><StepFunction><transition_start_time>1</transition_start_time>"
            "<transition_end_time>1</transition_end_time></StepFunction></function>", "zero-length")
    _raises("<function><Constant/><Constant/></function>", "exactly one function")
    _raises("<function>abc</function>", "abc")
    # MultiplierFunction: OpenSim reads only the wrapped inner function
    _raises('<MultiplierFunction name="function">\n<Constant name="function"><value>1</value></Constant>'
            "<scale>2</scale></MultiplierFunction>", "wrapped", line=1)
    _raises("<function><MultiplierFunction><function/><scale>2</scale></MultiplierFunction></function>", "no inner")
    # the element path is reported
    doc = xml('<Model name="m"><TransformAxis name="rotation1"><function><Foo/></function></TransformAxis></Model>')
    with pytest.raises(ReadError) as ei:
        read_function(doc[0][0])
    assert ei.value.element == "/Model[m]/TransformAxis[rotation1]/function/Foo"


def test_function_tags_listed():
    assert set(FUNCTION_TAGS) >= {"Constant", "LinearFunction", "PolynomialFunction", "SimmSpline",
                                  "NaturalCubicSpline", "natCubicSpline", "GCVSpline", "PiecewiseLinearFunction",
                                  "PiecewiseConstantFunction", "MultiplierFunction", "Sine", "StepFunction"}


def _shared_function_elements():
    out = []
    for p in sorted(SHARED.glob("**/*.osim")):
        tree = etree.parse(str(p))
        for el in tree.iter(*FUNCTION_TAGS):
            out.append((p, el))
    return out


@requires_shared
def test_every_function_in_shared_models_reads():
    elements = _shared_function_elements()
    assert len(elements) > 100
    for p, el in elements:
        f = read_function(el, path=p)
        assert f.kind == el.tag
        v = f.value(np.linspace(-1, 1, 5)) if f.nargs == 1 else f.value_n(np.zeros((5, f.nargs)))
        assert np.isfinite(v).all()


# ------------------------------------------------------------------------------------------------
# OpenSim oracle: every type, built from XML (the same text our reader parses) and via the API
# ------------------------------------------------------------------------------------------------

def _doc(fxml: str) -> str:
    return f'<?xml version="1.0" encoding="UTF-8" ?>\n<OpenSimDocument Version="40600">\n{fxml}\n</OpenSimDocument>\n'


def _fmt(v) -> str:
    return " ".join(repr(float(t)) for t in np.ravel(v))


def _oracle_cases():
    """(name, function XML, points, api) — api: a Python expression building the same function in OpenSim."""
    rng = np.random.default_rng(42)
    cases = []
    wide = np.concatenate([np.linspace(-3, 3, 13), rng.uniform(-4, 4, 10)])

    def add(name, fxml, pts, api=None, exact=True, tol=1e-12):
        cases.append(dict(name=name, xml=fxml, pts=[float(p) for p in pts], api=api, exact=exact, tol=tol))

    for n in (2, 3, 4, 5, 8, 13):
        x = np.sort(rng.uniform(-2, 2, n)) if n != 5 else np.array([0.0, 1.0, 1.0 + 1e-8, 1.0 + 2e-7, 3.0])
        y = rng.normal(size=n)
        pts = np.concatenate([probe_points(x, rng), [np.nan]])
        api = f"simm({x.tolist()!r}, {y.tolist()!r})"
        add(f"SimmSpline{n}", f'<SimmSpline name="f"><x>{_fmt(x)}</x><y>{_fmt(y)}</y></SimmSpline>', pts, api)
        add(f"natCubicSpline{n}", f'<natCubicSpline name="f"><x>{_fmt(x)}</x><y>{_fmt(y)}</y></natCubicSpline>', pts)
        add(f"PiecewiseLinear{n}", f'<PiecewiseLinearFunction name="f"><x>{_fmt(x)}</x><y>{_fmt(y)}</y>'
            '</PiecewiseLinearFunction>', pts, api.replace("simm(", "pl("))
        add(f"PiecewiseConstant{n}", f'<PiecewiseConstantFunction name="f"><x>{_fmt(x)}</x><y>{_fmt(y)}</y>'
            '</PiecewiseConstantFunction>', pts, api.replace("simm(", "pc("))
    add("PiecewiseConstant_0to4", '<PiecewiseConstantFunction name="f"><x>0 1 2 3 4</x><y>0 10 20 30 40</y>'
        '</PiecewiseConstantFunction>', np.concatenate([np.arange(-1, 6, 0.5), [np.nan]]))
    add("NaturalCubicSpline_dupknots", '<NaturalCubicSpline name="f"><x>0 1 1 2 3</x><y>0 1 2 1 0</y>'
        '</NaturalCubicSpline>', [-1, 0, 0.5, 1, 1.5, 2, 2.5, 3, 4])
    add("Constant", '<Constant name="f"><value>-1.25</value></Constant>', wide, "osim.Constant(-1.25)")
    add("Linear", '<LinearFunction name="f"><coefficients>0.7 -0.3</coefficients></LinearFunction>', wide,
        "osim.LinearFunction(0.7, -0.3)")
    add("Polynomial", '<PolynomialFunction name="f"><coefficients>0.3 -1.1 0.25 2 -0.5</coefficients>'
        '</PolynomialFunction>', wide, "osim.PolynomialFunction(osim.Vector([0.3, -1.1, 0.25, 2.0, -0.5]))")
    add("Sine", '<Sine name="f"><amplitude>1.5</amplitude><omega>2.2</omega><phase>0.3</phase><offset>-1</offset></Sine>',
        wide, "osim.Sine(1.5, 2.2, 0.3, -1.0)", exact=False)
    add("Step", '<StepFunction name="f"><transition_start_time>-0.5</transition_start_time><transition_end_time>1.5'
        '</transition_end_time><start_value>10</start_value><end_value>20</end_value></StepFunction>',
        np.concatenate([wide, [-0.5, 1.5, 0.0, 0.25]]), "osim.StepFunction(-0.5, 1.5, 10.0, 20.0)")
    add("StepReversed", '<StepFunction name="f"><transition_start_time>1</transition_start_time><transition_end_time>0'
        '</transition_end_time><start_value>-2</start_value><end_value>3</end_value></StepFunction>', wide)
    sx = np.array([0.0, 0.5, 1.2, 2.0, 2.4, 3.3])
    sy = np.array([0.1, -0.3, 0.4, 0.2, 0.9, 0.0])
    mult = (f'<MultiplierFunction name="f"><function><SimmSpline name="function"><x>{_fmt(sx)}</x><y>{_fmt(sy)}</y>'
            '</SimmSpline></function><scale>1.0245770378331935</scale></MultiplierFunction>')
    add("Multiplier", mult, probe_points(sx, rng),
        f"mult(simm({sx.tolist()!r}, {sy.tolist()!r}), 1.0245770378331935)")
    add("Multiplier3x", '<MultiplierFunction name="f"><function><Constant><value>0</value></Constant></function>'
        '<scale>1.2921697352511</scale></MultiplierFunction>', wide)
    gx = np.array([0.0, 0.3, 0.9, 1.2, 2.0, 2.2, 3.1, 3.5, 4.4, 5.0])
    gy = np.sin(gx) + 0.2 * gx
    for m in (1, 2, 3, 4):
        gpts = np.concatenate([probe_points(gx, rng), [gx[0] - 2.5, gx[-1] + 2.5]])
        add(f"GCVSpline_m{m}", f'<GCVSpline name="f"><half_order>{m}</half_order><error_variance>0</error_variance>'
            f'<x>{_fmt(gx)}</x><y>{_fmt(gy)}</y></GCVSpline>', gpts, exact=False, tol=1e-11)
    # smoothing (error_variance > 0: GCVSPL mode 3) and GCV (error_variance < 0: mode 2) fits, in the
    # well-conditioned range (docs/formats.md: measured ≤ 4.1e-12 here)
    noisy = gy + 0.05 * np.array([1, -1, 2, 0.5, -1.5, 1, -0.3, 0.2, 0.7, -0.9])
    hx = np.linspace(-1.0, 1.0, 21) + 0.02 * np.sin(np.arange(21.0))
    hy = hx ** 3 - 0.5 * hx + 0.02 * np.cos(7 * np.arange(21.0))
    smooth = [(gx, noisy, m, ev) for m in (1, 2, 3) for ev in (1e-4, 2.5e-3, 0.01, -1.0)]
    smooth += [(gx, noisy, 4, 1e-4), (gx, noisy, 4, 2.5e-3), (hx, hy, 3, 1e-4)]
    smooth += [(hx, hy, m, ev) for m in (1, 2) for ev in (1e-4, 2.5e-3, 0.01, -1.0)]
    for x, y, m, ev in smooth:
        gpts = np.concatenate([probe_points(x, rng, 10), [x[0] - 1.5, x[-1] + 1.5]])
        add(f"GCVSpline_m{m}_n{len(x)}_ev{ev:g}", f'<GCVSpline name="f"><half_order>{m}</half_order>'
            f'<error_variance>{ev!r}</error_variance><x>{_fmt(x)}</x><y>{_fmt(y)}</y></GCVSpline>', gpts,
            exact=False, tol=1e-11)
    # every distinct SimmSpline of the shared models, re-serialised verbatim
    if SHARED.is_dir():
        seen = set()
        for p, el in _shared_function_elements():
            if el.tag not in ("SimmSpline", "NaturalCubicSpline", "natCubicSpline"):
                continue
            key = (el.tag, el.findtext("x"), el.findtext("y"))
            if key in seen:
                continue
            seen.add(key)
            f = read_function(el)
            text = etree.tostring(el, with_tail=False).decode()
            add(f"shared:{p.name}:{el.sourceline}", text, probe_points(f.x, rng, 10))
    return cases


_ORACLE_SCRIPT = r"""
import os
cases = json.load(open(os.environ["CASES"]))
d0 = osim.StdVectorInt([0])
d1 = osim.StdVectorInt([1])

def _xy(cls, x, y):
    f = cls()
    for a, b in zip(x, y):
        f.addPoint(a, b)
    return f

simm = lambda x, y: _xy(osim.SimmSpline, x, y)
pl = lambda x, y: _xy(osim.PiecewiseLinearFunction, x, y)
pc = lambda x, y: _xy(osim.PiecewiseConstantFunction, x, y)

def mult(inner, scale):
    inner.thisown = False          # the MultiplierFunction adopts its inner function
    return osim.MultiplierFunction(inner, scale)

def ev(f, pts):
    out = []
    for p in pts:
        v = osim.Vector(1, p)
        out.append([f.calcValue(v), f.calcDerivative(d0, v)])
    return out

res = {}
for i, c in enumerate(cases):
    fn = os.path.join(os.environ["CASEDIR"], "f%d.xml" % i)
    f = osim.Function.safeDownCast(osim.OpenSimObject.makeObjectFromFile(fn))
    r = {"cls": f.getConcreteClassName(), "xml": ev(f, c["pts"])}
    if c["api"]:
        r["api"] = ev(eval(c["api"]), c["pts"])
    res[c["name"]] = r

# n-argument LinearFunction (CoordinateCouplerConstraint with two independent coordinates)
coef = osim.ArrayDouble()
for v in (0.5, -2.0, 0.1):
    coef.append(v)
lf = osim.LinearFunction(coef)
mf = mult(osim.LinearFunction(coef), 1.7)
nargs = []
for a, b in json.loads(os.environ["XN"]):
    v = osim.Vector(2, 0.0); v[0] = a; v[1] = b
    nargs.append([lf.calcValue(v), lf.calcDerivative(d0, v), lf.calcDerivative(d1, v),
                  mf.calcValue(v), mf.calcDerivative(d1, v)])
res["__nargs__"] = nargs
print(json.dumps(res))
"""


@oracle
def test_against_opensim(tmp_path, monkeypatch):
    cases = _oracle_cases()
    for i, c in enumerate(cases):
        (tmp_path / f"f{i}.xml").write_text(_doc(c["xml"]))
    (tmp_path / "cases.json").write_text(json.dumps(cases))
    XN = np.random.default_rng(7).uniform(-3, 3, (20, 2))
    monkeypatch.setenv("CASES", str(tmp_path / "cases.json"))
    monkeypatch.setenv("CASEDIR", str(tmp_path))
    monkeypatch.setenv("XN", json.dumps(XN.tolist()))
    res = run_opensim(_ORACLE_SCRIPT, timeout=120)

    n_shared = 0
    for c in cases:
        r = res[c["name"]]
        n_shared += c["name"].startswith("shared:")
        f = read_function(etree.fromstring(c["xml"].encode()))
        pts = np.array(c["pts"])
        mine = np.stack([f.value(pts), f.derivative(pts)], axis=-1)
        for src in ("xml", "api"):
            if src not in r:
                continue
            theirs = np.array(r[src], dtype=float)
            if c["exact"]:
                bad = ~same_bits(mine, theirs)
                assert not bad.any(), (c["name"], src, pts[bad.any(axis=1)], mine[bad.any(axis=1)],
                                       theirs[bad.any(axis=1)])
            else:
                scale = 1.0 + np.abs(theirs).max(axis=0)
                err = np.abs(mine - theirs) / scale
                assert np.nanmax(err) <= c["tol"], (c["name"], src, np.nanmax(err))
    assert n_shared >= (10 if SHARED.is_dir() else 0)

    nres = np.array(res["__nargs__"])
    f = LinearFunction((0.5, -2.0, 0.1))
    m = MultiplierFunction(f, 1.7)
    assert same_bits(f.value_n(XN), nres[:, 0]).all()
    assert same_bits(f.gradient_n(XN), nres[:, 1:3]).all()
    assert same_bits(m.value_n(XN), nres[:, 3]).all()
    assert same_bits(m.gradient_n(XN)[:, 1], nres[:, 4]).all()
