"""OpenSim's Function classes (the ones kinematics needs), vectorised over NumPy arrays.

Every function has ``value(x)`` and ``derivative(x)`` (first derivative d/dx). Both accept a scalar or
an array of any shape and return float64 of the same shape (a NumPy scalar for a scalar input).
Multi-argument use (CoordinateCouplerConstraint with several independent coordinates) goes through
``value_n(X)`` / ``gradient_n(X)`` with ``X`` of shape ``(..., nargs)``.

The arithmetic follows OpenSim 4.6 / Simbody operation by operation (incl. the bisection path on
knots, the 2e-13 end snap, NaN handling and signed zeros), so ``SimmSpline``,
``PiecewiseLinearFunction``, ``PiecewiseConstantFunction``, ``LinearFunction``, ``PolynomialFunction``,
``StepFunction``, ``Constant`` and ``MultiplierFunction`` give the same bits as OpenSim (tested);
``Sine`` up to libm rounding (bit-equal here); ``GCVSpline`` to ~1e-13 relative when interpolating
(error variance 0) and, for the smoothing / GCV fits (error variance ≠ 0), to the precision with
which GCVSPL's own search fixes the smoothing parameter (docs/formats.md).

``read_function(element)`` builds a function from an lxml element, in either the wrapped
(``<function><LinearFunction>...``) or the unwrapped (``<LinearFunction name="function">``) form;
``read_function_property(owner, name)`` finds a function-valued property of an object element the
way OpenSim does. Writing is not provided (models are saved by editing their original XML).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from os import PathLike
from typing import Any, Callable, Union

import numpy as np

from ..errors import ReadError

__all__ = [
    "Function", "Constant", "LinearFunction", "PolynomialFunction", "SimmSpline", "GCVSpline",
    "PiecewiseLinearFunction", "PiecewiseConstantFunction", "MultiplierFunction", "Sine",
    "StepFunction", "MultivariatePolynomialFunction", "read_function", "read_function_property", "FUNCTION_TAGS",
    "simm_spline_coefficients", "gcvspl_smooth",
    "TINY", "ROUNDOFF",
]

ArrayLike = Union[float, int, np.ndarray, "list[Any]", "tuple[Any, ...]"]

TINY = 1e-7
"""SIMM's TINY_NUMBER: lower bound for knot spacings in SimmSpline / PiecewiseLinearFunction."""
ROUNDOFF = 2e-13
"""SIMM's ROUNDOFF_ERROR: |x - x_end| <= ROUNDOFF snaps to the end knot."""


def _arr(x: ArrayLike) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _out(v: np.ndarray) -> np.ndarray:
    """0-d arrays become NumPy scalars (shape ()), everything else stays an ndarray."""
    v = np.asarray(v, dtype=np.float64)
    return v[()] if v.ndim == 0 else v


def _frozen_array(values: Any) -> np.ndarray:
    a = np.array(values, dtype=np.float64).reshape(-1)
    a.flags.writeable = False
    return a


class Function:
    """Tiny common base: multi-argument helpers and motion-type helpers.

    Subclasses implement ``value`` and ``derivative`` for one argument. ``kind`` is the XML tag the
    function was read from (e.g. ``natCubicSpline``), or the class name.
    """

    kind: str
    nargs: int = 1

    def value(self, x: ArrayLike) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def derivative(self, x: ArrayLike) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, x: ArrayLike) -> np.ndarray:
        return self.value(x)

    def value_n(self, X: ArrayLike) -> np.ndarray:
        """f(X[..., 0]) for a one-argument function (OpenSim reads only x[0]); shape X.shape[:-1]."""
        X = _arr(X)
        if X.ndim == 0 or X.shape[-1] < 1:
            raise ValueError(f"{self.kind}: value_n needs X of shape (..., n) with n >= 1, got {X.shape}")
        return self.value(X[..., 0])

    def gradient_n(self, X: ArrayLike) -> np.ndarray:
        """∂f/∂X, shape X.shape: df/dx in column 0, zeros elsewhere (a one-argument function)."""
        X = _arr(X)
        if X.ndim == 0 or X.shape[-1] < 1:
            raise ValueError(f"{self.kind}: gradient_n needs X of shape (..., n) with n >= 1, got {X.shape}")
        g = np.zeros(X.shape)
        g[..., 0] = self.derivative(X[..., 0])
        return g

    @property
    def linear_slope(self) -> float | None:
        """Slope of a one-argument LinearFunction, None for every other function (§3.2 motion type)."""
        return None

    def is_linear_unit_slope(self) -> bool:
        """True for a one-argument LinearFunction with slope exactly +1 or -1 (pure rotation/translation)."""
        s = self.linear_slope
        return s is not None and (s == 1.0 or s == -1.0)


# --------------------------------------------------------------------------------------------------
# Constant, LinearFunction, PolynomialFunction
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Constant(Function):
    """f(x) = constant (XML ``<value>``); f' = 0. (SimTK::Function::Constant.)"""

    constant: float = 0.0
    kind: str = "Constant"

    def __post_init__(self) -> None:
        object.__setattr__(self, "constant", float(self.constant))

    def value(self, x: ArrayLike) -> np.ndarray:
        return _out(np.full(np.shape(x), self.constant))

    def derivative(self, x: ArrayLike) -> np.ndarray:
        return _out(np.zeros(np.shape(x)))

    def value_n(self, X: ArrayLike) -> np.ndarray:
        """The constant, shape X.shape[:-1] (a Constant takes any number of arguments, also none)."""
        X = _arr(X)
        return _out(np.full(X.shape[:-1] if X.ndim else (), self.constant))

    def gradient_n(self, X: ArrayLike) -> np.ndarray:
        return _out(np.zeros(np.shape(X)))


@dataclass(frozen=True, eq=False)
class LinearFunction(Function):
    """f(x_0..x_{n-1}) = Σ c_i x_i + c_n  (SimTK::Function::Linear; 1 argument: c0·x + c1).

    ``coefficients`` = (c_0, …, c_{n-1}, c_n): slopes first, constant last; nargs = len − 1.
    """

    coefficients: tuple[float, ...] = (1.0, 0.0)
    kind: str = "LinearFunction"

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in np.asarray(self.coefficients, dtype=np.float64).reshape(-1))
        if len(c) < 1:
            raise ValueError("LinearFunction needs at least one coefficient")
        object.__setattr__(self, "coefficients", c)

    @classmethod
    def from_slope_intercept(cls, slope: float, intercept: float = 0.0) -> "LinearFunction":
        """OpenSim's ``LinearFunction(slope, intercept)``."""
        return cls((slope, intercept))

    @property
    def nargs(self) -> int:  # type: ignore[override]
        return len(self.coefficients) - 1

    @property
    def linear_slope(self) -> float | None:
        return self.coefficients[0] if self.nargs == 1 else None

    def _check1(self) -> None:
        if self.nargs != 1:
            raise ValueError(f"{self.kind} has {self.nargs} arguments; use value_n/gradient_n")

    def value(self, x: ArrayLike) -> np.ndarray:
        self._check1()
        a = _arr(x)
        c0, c1 = self.coefficients
        return _out((0.0 + a * c0) + c1)   # Simbody: value = 0; value += x*c0; value += c1

    def derivative(self, x: ArrayLike) -> np.ndarray:
        self._check1()
        return _out(np.full(np.shape(x), self.coefficients[0]))

    def value_n(self, X: ArrayLike) -> np.ndarray:
        X = _arr(X)
        n = self.nargs
        if (X.shape[-1] if X.ndim else 0) != n:
            raise ValueError(f"{self.kind} takes {n} arguments, X has shape {X.shape}")
        v = np.zeros(X.shape[:-1])
        for i in range(n):
            v = v + X[..., i] * self.coefficients[i]
        return _out(v + self.coefficients[n])

    def gradient_n(self, X: ArrayLike) -> np.ndarray:
        X = _arr(X)
        n = self.nargs
        if (X.shape[-1] if X.ndim else 0) != n:
            raise ValueError(f"{self.kind} takes {n} arguments, X has shape {X.shape}")
        return _out(np.broadcast_to(np.asarray(self.coefficients[:n]), X.shape).copy())


@dataclass(frozen=True, eq=False)
class PolynomialFunction(Function):
    """f(x) = c_0 x^(n−1) + … + c_(n−1) — **decreasing** powers, Horner (SimTK::Function::Polynomial)."""

    coefficients: tuple[float, ...] = (1.0,)
    kind: str = "PolynomialFunction"

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in np.asarray(self.coefficients, dtype=np.float64).reshape(-1))
        object.__setattr__(self, "coefficients", c)

    def value(self, x: ArrayLike) -> np.ndarray:
        a = _arr(x)
        v = np.zeros(a.shape)
        for c in self.coefficients:
            v = v * a + c
        return _out(v)

    def derivative(self, x: ArrayLike) -> np.ndarray:
        """f'(x) = Σ_i c_i·(p−i) x^(p−i−1), p = n−1, by Horner as Simbody does."""
        a = _arr(x)
        p = len(self.coefficients) - 1
        v = np.zeros(a.shape)
        for i in range(p):
            v = v * a + self.coefficients[i] * float(p - i)
        return _out(v)


# --------------------------------------------------------------------------------------------------
# Knot search shared by SimmSpline / PiecewiseLinear / PiecewiseConstant
# --------------------------------------------------------------------------------------------------

def _bisect_scalar(x: "np.ndarray | tuple[float, ...]", a: float) -> int:
    """OpenSim's bisection: i=0, j=n; k=(i+j)//2; a<x_k → j=k; a>x_(k+1) → i=k; else stop."""
    n = len(x)
    i, j = 0, n
    while True:
        k = (i + j) // 2
        if a < x[k]:
            j = k
        elif k + 1 < n and a > x[k + 1]:
            i = k
        else:
            return k


class _KnotSearch:
    """Vectorised equivalent of ``_bisect_scalar`` for points strictly inside [x_0, x_(n−1)].

    Off the knots the bracketing segment is unique (searchsorted); on a knot the bisection path
    decides between the two adjacent segments, so those answers are precomputed per knot. NaN
    compares false everywhere and stops at the first probe, k = n//2, as in OpenSim.
    """

    def __init__(self, x: np.ndarray):
        self.x = x
        n = len(x)
        self.n = n
        self.at_knot = np.array([_bisect_scalar(x, float(v)) for v in x], dtype=np.intp)

    def __call__(self, a: np.ndarray) -> np.ndarray:
        x, n = self.x, self.n
        m = np.searchsorted(x, a, side="right") - 1          # last knot <= a
        m = np.clip(m, 0, n - 1)
        k = np.where(x[m] == a, self.at_knot[m], np.minimum(m, max(n - 2, 0)))
        return np.where(np.isnan(a), n // 2, k)


def _ends_slope(a: np.ndarray, X: np.ndarray, b: np.ndarray, v: np.ndarray) -> np.ndarray:
    """End slopes in OpenSim's test order: a < x_0, a > x_(n−1), |a − x_0| ≤ 2e-13, |a − x_(n−1)| ≤ 2e-13."""
    with np.errstate(invalid="ignore"):
        v = np.where(np.abs(a - X[-1]) <= ROUNDOFF, b[-1], v)
        v = np.where(np.abs(a - X[0]) <= ROUNDOFF, b[0], v)
        v = np.where(a > X[-1], b[-1], v)
        return np.where(a < X[0], b[0], v)


def _check_xy(x: np.ndarray, y: np.ndarray, cls: str, min_n: int, strict: bool = False) -> None:
    if x.shape != y.shape:
        raise ValueError(f"{cls}: x has {x.size} values but y has {y.size}")
    if x.size < min_n:
        raise ValueError(f"{cls} needs at least {min_n} points, got {x.size}")
    d = np.diff(x)
    if strict and np.any(~(d > 0)):
        raise ValueError(f"{cls}: x must be strictly increasing")
    if not strict and np.any(~(d >= 0)):
        raise ValueError(f"{cls}: x must be non-decreasing")


# --------------------------------------------------------------------------------------------------
# SimmSpline
# --------------------------------------------------------------------------------------------------

def simm_spline_coefficients(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """b, c, d of OpenSim's ``SimmSpline::calcCoefficients`` (FMM end conditions), literally ported.

    The cubic on segment k is y_k + dx·(b_k + dx·(c_k + dx·d_k)), dx = a − x_k. Spacings and the
    divided-difference denominators are floored at TINY = 1e-7 (operation order kept for bit equality).
    """
    xs = [float(v) for v in x]
    ys = [float(v) for v in y]
    n = len(xs)
    b = [0.0] * n
    c = [0.0] * n
    d = [0.0] * n
    MAX = lambda p, q: q if p < q else p  # noqa: E731  (SimmMacros: MAX(a,b) = std::max(a, b))
    if n < 2:
        raise ValueError("SimmSpline needs at least 2 points")
    if n == 2:
        t = MAX(TINY, xs[1] - xs[0])
        b[0] = b[1] = (ys[1] - ys[0]) / t
        return np.array(b), np.array(c), np.array(d)
    nm1, nm2 = n - 1, n - 2
    # tridiagonal system: b = diagonal, d = off-diagonal, c = right-hand side
    d[0] = MAX(TINY, xs[1] - xs[0])
    c[1] = (ys[1] - ys[0]) / d[0]
    for i in range(1, nm1):
        d[i] = MAX(TINY, xs[i + 1] - xs[i])
        b[i] = 2.0 * (d[i - 1] + d[i])
        c[i + 1] = (ys[i + 1] - ys[i]) / d[i]
        c[i] = c[i + 1] - c[i]
    # end conditions: third derivatives at the ends from divided differences
    b[0] = -d[0]
    b[nm1] = -d[nm2]
    c[0] = 0.0
    c[nm1] = 0.0
    if n > 3:
        d31 = MAX(TINY, xs[3] - xs[1])
        d20 = MAX(TINY, xs[2] - xs[0])
        d1 = MAX(TINY, xs[nm1] - xs[n - 3])
        d2 = MAX(TINY, xs[nm2] - xs[n - 4])
        d30 = MAX(TINY, xs[3] - xs[0])
        d3 = MAX(TINY, xs[nm1] - xs[n - 4])
        c[0] = c[2] / d31 - c[1] / d20
        c[nm1] = c[nm2] / d1 - c[n - 3] / d2
        c[0] = c[0] * d[0] * d[0] / d30
        c[nm1] = -c[nm1] * d[nm2] * d[nm2] / d3
    # forward elimination
    for i in range(1, n):
        t = d[i - 1] / b[i - 1]
        b[i] -= t * d[i - 1]
        c[i] -= t * c[i - 1]
    # back substitution
    c[nm1] /= b[nm1]
    for j in range(nm1):
        i = nm2 - j
        c[i] = (c[i] - d[i] * c[i + 1]) / b[i]
    # polynomial coefficients
    b[nm1] = (ys[nm1] - ys[nm2]) / d[nm2] + d[nm2] * (c[nm2] + 2.0 * c[nm1])
    for i in range(nm1):
        b[i] = (ys[i + 1] - ys[i]) / d[i] - d[i] * (c[i + 1] + 2.0 * c[i])
        d[i] = (c[i + 1] - c[i]) / d[i]
        c[i] *= 3.0
    c[nm1] *= 3.0
    d[nm1] = d[nm2]
    return np.array(b), np.array(c), np.array(d)


@dataclass(frozen=True, eq=False)
class SimmSpline(Function):
    """OpenSim's SimmSpline (= ``NaturalCubicSpline``, ``natCubicSpline``): FMM interpolating cubic.

    Inside: y_k + dx(b_k + dx(c_k + dx d_k)), k by OpenSim's bisection (on an interior knot the
    bisection path picks the segment). Within 2e-13 of an end knot: y_end (slope b_end). Outside:
    linear, y_end + (a − x_end)·b_end. n = 2: the straight line; n = 3: the parabola.
    """

    x: np.ndarray
    y: np.ndarray
    kind: str = "SimmSpline"
    b: np.ndarray = field(init=False, repr=False)
    c: np.ndarray = field(init=False, repr=False)
    d: np.ndarray = field(init=False, repr=False)
    _search: _KnotSearch = field(init=False, repr=False)
    _py: tuple = field(init=False, repr=False)

    def __post_init__(self) -> None:
        x = _frozen_array(self.x)
        y = _frozen_array(self.y)
        _check_xy(x, y, "SimmSpline", 2)
        b, c, d = simm_spline_coefficients(x, y)
        for name, v in (("x", x), ("y", y), ("b", b), ("c", c), ("d", d)):
            v.flags.writeable = False
            object.__setattr__(self, name, v)
        object.__setattr__(self, "_search", _KnotSearch(x))
        object.__setattr__(self, "_py", tuple(tuple(map(float, v)) for v in (x, y, b, c, d)))

    def _scalar(self, a: float, order: int) -> np.float64:
        """Plain-Python path for one point (same operations, hence the same bits; ~10x faster)."""
        x, y, b, c, d = self._py
        n = len(x)
        if a < x[0] or a > x[n - 1]:
            e = 0 if a < x[0] else n - 1
            return np.float64((y[e] + (a - x[e]) * b[e], b[e], 0.0)[order])
        for e in (0, n - 1):
            if abs(a - x[e]) <= ROUNDOFF:
                return np.float64((y[e], b[e], 2.0 * c[e])[order])
        k = 0 if n < 3 else _bisect_scalar(x, a)
        dx = a - x[k]
        if order == 0:
            return np.float64(y[k] + dx * (b[k] + dx * (c[k] + dx * d[k])))
        if order == 1:
            return np.float64(b[k] + dx * (2.0 * c[k] + 3.0 * dx * d[k]))
        return np.float64(2.0 * c[k] + 6.0 * dx * d[k])

    def _segment(self, a: np.ndarray) -> np.ndarray:
        if len(self.x) < 3:
            return np.zeros(a.shape, dtype=np.intp)
        return self._search(a)

    def value(self, x: ArrayLike) -> np.ndarray:
        if np.ndim(x) == 0:
            return self._scalar(float(x), 0)
        a = _arr(x)
        X, Y, b, c, d = self.x, self.y, self.b, self.c, self.d
        with np.errstate(all="ignore"):
            k = self._segment(a)
            dx = a - X[k]
            v = Y[k] + dx * (b[k] + dx * (c[k] + dx * d[k]))
            v = np.where(np.abs(a - X[-1]) <= ROUNDOFF, Y[-1], v)
            v = np.where(np.abs(a - X[0]) <= ROUNDOFF, Y[0], v)
            v = np.where(a > X[-1], Y[-1] + (a - X[-1]) * b[-1], v)
            v = np.where(a < X[0], Y[0] + (a - X[0]) * b[0], v)
        return _out(v)

    def derivative(self, x: ArrayLike) -> np.ndarray:
        if np.ndim(x) == 0:
            return self._scalar(float(x), 1)
        a = _arr(x)
        X, b, c, d = self.x, self.b, self.c, self.d
        with np.errstate(all="ignore"):
            k = self._segment(a)
            dx = a - X[k]
            v = b[k] + dx * (2.0 * c[k] + 3.0 * dx * d[k])
        return _out(_ends_slope(a, X, b, v))

    def value_and_derivative(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(value(x), derivative(x)) with one knot search; identical to the two calls."""
        a = _arr(x)
        X, Y, b, c, d = self.x, self.y, self.b, self.c, self.d
        with np.errstate(all="ignore"):
            k = self._segment(a)
            dx = a - X[k]
            bk, ck, dk = b[k], c[k], d[k]
            v = Y[k] + dx * (bk + dx * (ck + dx * dk))
            dv = bk + dx * (2.0 * ck + 3.0 * dx * dk)
            at_hi = np.abs(a - X[-1]) <= ROUNDOFF
            at_lo = np.abs(a - X[0]) <= ROUNDOFF
            hi, lo = a > X[-1], a < X[0]
            v = np.where(at_hi, Y[-1], v)
            v = np.where(at_lo, Y[0], v)
            v = np.where(hi, Y[-1] + (a - X[-1]) * b[-1], v)
            v = np.where(lo, Y[0] + (a - X[0]) * b[0], v)
            dv = np.where(hi | at_hi, b[-1], dv)
            dv = np.where(lo | at_lo, b[0], dv)
        return _out(v), _out(dv)

    def second_derivative(self, x: ArrayLike) -> np.ndarray:
        """2c_k + 6dx·d_k inside, 2c_end at the end knots, 0 outside."""
        if np.ndim(x) == 0:
            return self._scalar(float(x), 2)
        a = _arr(x)
        X, c, d = self.x, self.c, self.d
        with np.errstate(all="ignore"):
            k = self._segment(a)
            v = 2.0 * c[k] + 6.0 * (a - X[k]) * d[k]
            v = np.where(np.abs(a - X[-1]) <= ROUNDOFF, 2.0 * c[-1], v)
            v = np.where(np.abs(a - X[0]) <= ROUNDOFF, 2.0 * c[0], v)
            v = np.where((a > X[-1]) | (a < X[0]), 0.0, v)
        return _out(v)


# --------------------------------------------------------------------------------------------------
# GCVSpline
# --------------------------------------------------------------------------------------------------

_GCV_EPS = 1e-15
"""GCVSPL's bound on p·el: the smoothing parameter is clamped to [eps/el, 1/(eps·el)]."""
_GCV_GOLDEN = 1.618033983
"""The golden ratio as GCVSPL's search writes it (the constant decides the search points)."""
_GCV_P_MAX_FLAG = 999999999999999.88
"""GCVSPL stops doubling p once the clamped p reaches this value."""
_GCV_REL_TOL = 1e-6
"""GCVSPL's search ends when (r2 − r1)/(r1 + r2) <= this."""


def _divided_difference_weights(t: np.ndarray) -> np.ndarray:
    """w_i = 1 / Π_{l≠i}(t_i − t_l): the weights of the divided difference [t_0, …, t_q]g = Σ w_i g(t_i)."""
    d = t[:, None] - t[None, :]
    np.fill_diagonal(d, 1.0)
    return 1.0 / np.prod(d, axis=1)


def _gcvspl_matrices(x: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Woltring's GCVSPL system for knots ``x`` and half order ``m`` (degree 2m − 1), as dense arrays.

    The natural spline is s(t) = Σ_j c_j B_j(t) with one basis function per knot: B_j has the knots
    x_(j−m) … x_(j+m); interior ones (m ≤ j < n−m, 0-based) are the sum-to-one B-splines
    (x_(j+m) − x_(j−m))·[x_(j−m), …, x_(j+m)](· − t)_+^(2m−1); near the ends the missing knots lie at
    infinity: B_j = [x_0, …, x_(j+m)](· − t)_+^(2m−1) at the left end and
    ±[x_(j−m), …, x_(n−1)](t − ·)_+^(2m−1) (sign making it positive) at the right end, so that every
    B_j is a degree ≤ m−1 polynomial outside [x_0, x_(n−1)].

    Returns ``(B, WE, el)``: B[i, j] = B_j(x_i); WE[i, j] = (−1)^m·(jump of B_j^(2m−1) at x_i), so the
    smoothing spline for parameter p solves (B + p·WE) c = y (unit weights); and GCVSPL's scale
    el = Σ|WE| / Σ|B| from which its search for p starts (p_0 = 1/el).
    """
    n = len(x)
    q = 2 * m - 1
    sign_m = -1.0 if m % 2 else 1.0
    fq = sign_m * math.factorial(q)
    B = np.zeros((n, n))
    WE = np.zeros((n, n))
    for j in range(n):
        lo, hi = max(0, j - m), min(n - 1, j + m)
        xs = x[lo:hi + 1]
        w = _divided_difference_weights(xs)
        rows = np.arange(max(0, j - m + 1), min(n, j + m))      # B_j(x_i) ≠ 0 only for |i − j| < m
        if j >= n - m:                                            # right end
            sgn = -1.0 if (j - (n - m)) % 2 == 0 else 1.0
            WE[lo:hi + 1, j] = sgn * fq * w
            B[rows, j] = sgn * (np.clip(x[rows, None] - xs[None, :], 0.0, None) ** q) @ w
        elif j < m:                                               # left end
            WE[lo:hi + 1, j] = fq * w
            B[rows, j] = (np.clip(xs[None, :] - x[rows, None], 0.0, None) ** q) @ w
        else:                                                     # interior: sum-to-one B-spline
            width = x[j + m] - x[j - m]
            WE[lo:hi + 1, j] = fq * width * w
            B[rows, j] = width * (np.clip(xs[None, :] - x[rows, None], 0.0, None) ** q) @ w
    if m == 1:
        B = np.eye(n)                                             # hat functions: exactly 1 at their knot
    el = float(np.abs(WE).sum() / np.abs(B).sum())
    return B, WE, el


def gcvspl_smooth(x: ArrayLike, y: ArrayLike, half_order: int, error_variance: float) -> tuple[np.ndarray, float]:
    """The values at the knots of the GCVSPL smoothing spline OpenSim's ``GCVSpline`` fits.

    OpenSim 4.6 builds a GCVSpline with Simbody's ``SplineFitter``: unit weights (the ``weights``
    property is not used), ``fitFromErrorVariance`` (GCVSPL mode 3, criterion: the estimated true mean
    squared error RSS/n − σ² + 2σ²·tr(H)/n with σ² = ``error_variance``) for error_variance ≥ 0 and
    ``fitFromGCV`` (mode 2, criterion: generalised cross-validation (RSS/n)/(tr(I − H)/n)²) for a
    negative one. The smoothing spline for parameter p minimises Σ(y_i − s(x_i))² + p∫(s^(m))²dt over
    the natural splines of degree 2m − 1; p is chosen by GCVSPL's search (halve / double from 1/el until
    the criterion is bracketed, then golden section until the bracket is 1e-6 relative), reproduced
    step by step, since the result depends on where that search stops.

    Returns ``(s, p)``: s(x_i) (the spline is the natural interpolant of these values) and the
    smoothing parameter used.
    """
    from scipy.linalg import lu_factor, lu_solve

    x = np.asarray(x, float)
    y = np.asarray(y, float)
    n = len(x)
    B, WE, el = _gcvspl_matrices(x, int(half_order))
    ev = float(error_variance)
    gcv = ev < 0.0

    def fit(p: float) -> tuple[float, float, np.ndarray, float]:
        """(criterion, p as GCVSPL reports it (0 / the upper clamp when clamped), coefficients, p used)."""
        dp, p_rep = p, p
        if p * el < _GCV_EPS:
            dp, p_rep = _GCV_EPS / el, 0.0
        if p * el * _GCV_EPS > 1.0:
            dp = 1.0 / (el * _GCV_EPS)
            p_rep = dp
        lu = lu_factor(B + dp * WE)
        c = lu_solve(lu, y)
        trn = float(np.trace(lu_solve(lu, WE))) * dp / n          # tr(I − H)/n
        r = B @ c - y
        esn = float(r @ r) / n                                    # RSS/n
        crit = esn / trn / trn if gcv else esn - ev * (2.0 * trn - 1.0)
        return crit, p_rep, c, dp

    def result(p: float) -> tuple[np.ndarray, float]:
        _, _, c, dp = fit(p)
        return B @ c, dp

    r1 = 1.0 / el
    r2 = 2.0 * r1
    g2 = fit(r2)[0]
    while True:                                   # halve p while the criterion decreases
        g1, p_rep, _, _ = fit(r1)
        if g1 > g2:
            break
        if p_rep <= 0.0:
            return result(r1)
        r2, g2 = r1, g1
        r1 /= 2.0
    r3 = 2.0 * r2
    while True:                                   # double p while the criterion decreases
        g3, p_rep, _, _ = fit(r3)
        if g3 > g2:
            break
        if p_rep >= _GCV_P_MAX_FLAG:
            return result(r1)
        if p_rep != r3:
            # p is held at its upper clamp 1/(el·eps) < 1e15: GCVSPL (OpenSim 4.6) doubles forever
            raise ValueError("GCVSpline: the smoothing criterion keeps decreasing up to GCVSPL's largest smoothing "
                             f"parameter ({p_rep:.6g}); OpenSim 4.6's fit never ends for these data (error_variance "
                             f"{ev:g} is too large for them)")
        r2, g2 = r3, g3
        r3 *= 2.0
    r2 = r3                                       # golden section on [r1, r2]
    alpha = (r2 - r1) / _GCV_GOLDEN
    r4 = r1 + alpha
    r3 = r2 - alpha
    g3 = fit(r3)[0]
    g4 = fit(r4)[0]
    while True:
        if g3 <= g4:
            r2 = r4
            err = (r2 - r1) / (r1 + r2)
            if err * err + 1.0 == 1.0 or err <= _GCV_REL_TOL:
                break
            r4, g4 = r3, g3
            alpha /= _GCV_GOLDEN
            r3 = r2 - alpha
            g3 = fit(r3)[0]
        else:
            r1 = r3
            err = (r2 - r1) / (r1 + r2)
            if err * err + 1.0 == 1.0 or err <= _GCV_REL_TOL:
                break
            r3, g3 = r4, g4
            alpha /= _GCV_GOLDEN
            r4 = r1 + alpha
            g4 = fit(r4)[0]
    return result((r1 + r2) / 2.0)


@dataclass(frozen=True, eq=False)
class GCVSpline(Function):
    """Woltring's GCVSPL spline of degree 2m − 1 (m = ``half_order``), as OpenSim 4.6 fits it.

    With error_variance 0 (OpenSim's default and what IK uses) GCVSPL gives the natural interpolating
    spline: derivatives m … 2m−2 vanish at both ends; built with scipy ``make_interp_spline``.
    With error_variance σ² > 0 it is the smoothing spline whose parameter minimises the estimated
    true mean squared error for noise variance σ²; with error_variance < 0 the one minimising the
    generalised cross-validation criterion (see ``gcvspl_smooth``). A smoothing spline is again a
    natural spline with knots at ``x``, so it is built as the natural interpolant of its own values
    s(x_i) (``knot_values``). Outside [x_0, x_(n−1)) it continues as the degree-(m−1) Taylor
    polynomial at the end knot (GCVSPL treats x = x_(n−1) itself as outside, which matters only for
    f' when m = 1). The ``weights`` property of the XML is ignored, as in OpenSim.
    """

    x: np.ndarray
    y: np.ndarray
    half_order: int = 3
    error_variance: float = 0.0
    kind: str = "GCVSpline"
    knot_values: np.ndarray = field(init=False, repr=False)
    smoothing_parameter: float = field(init=False, repr=False)
    _spl: Any = field(init=False, repr=False)
    _dspl: Any = field(init=False, repr=False)
    _ends: tuple = field(init=False, repr=False)

    def __post_init__(self) -> None:
        from scipy.interpolate import make_interp_spline

        m = int(self.half_order)
        if m != self.half_order or not 1 <= m <= 4:
            raise ValueError(f"GCVSpline: half_order must be 1, 2, 3 or 4 (degree 1, 3, 5, 7), got {self.half_order}")
        ev = float(self.error_variance)
        if not math.isfinite(ev):
            raise ValueError(f"GCVSpline: error_variance must be a finite number, got {self.error_variance}")
        x = _frozen_array(self.x)
        y = _frozen_array(self.y)
        _check_xy(x, y, "GCVSpline", 2 * m, strict=True)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "half_order", m)
        object.__setattr__(self, "error_variance", ev)
        if ev == 0.0:
            s, p = y, 0.0
        else:
            s, p = gcvspl_smooth(x, y, m, ev)
            s = _frozen_array(s)
        object.__setattr__(self, "knot_values", s)
        object.__setattr__(self, "smoothing_parameter", float(p))
        k = 2 * m - 1
        bc = [(j, 0.0) for j in range(m, 2 * m - 1)] or None
        spl = make_interp_spline(x, s, k=k, bc_type=(bc, bc) if bc else None)
        object.__setattr__(self, "_spl", spl)
        object.__setattr__(self, "_dspl", spl.derivative(1) if k >= 1 else None)
        # Taylor coefficients f^(j)(x_end)/j!, j = 0..m-1, at both ends
        ends = []
        for xe in (x[0], x[-1]):
            ends.append(np.array([float(spl(xe, nu=j)) / math.factorial(j) for j in range(m)]))
        object.__setattr__(self, "_ends", tuple(ends))

    @property
    def degree(self) -> int:
        return 2 * self.half_order - 1

    @staticmethod
    def _taylor(coef: np.ndarray, h: np.ndarray) -> np.ndarray:
        v = np.zeros(h.shape)
        for cj in coef[::-1]:
            v = v * h + cj
        return v

    @staticmethod
    def _dtaylor(coef: np.ndarray, h: np.ndarray) -> np.ndarray:
        v = np.zeros(h.shape)
        for j in range(len(coef) - 1, 0, -1):
            v = v * h + j * coef[j]
        return v

    def _eval(self, x: ArrayLike, inner: Callable, outer: Callable) -> np.ndarray:
        a = _arr(x)
        lo, hi = self.x[0], self.x[-1]
        with np.errstate(all="ignore"):
            v = inner(np.clip(a, lo, hi))
            v = np.where(a < lo, outer(self._ends[0], a - lo), v)
            v = np.where(a >= hi, outer(self._ends[1], a - hi), v)    # GCVSPL's search: t >= x_n is "right"
            v = np.where(np.isnan(a), np.nan, v)
        return _out(v)

    def value(self, x: ArrayLike) -> np.ndarray:
        return self._eval(x, self._spl, self._taylor)

    def derivative(self, x: ArrayLike) -> np.ndarray:
        return self._eval(x, self._dspl, self._dtaylor)


# --------------------------------------------------------------------------------------------------
# Piecewise linear / constant
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class PiecewiseLinearFunction(Function):
    """Linear interpolation y_k + (a − x_k)·b_k, b_k = (y_(k+1) − y_k)/max(TINY, x_(k+1) − x_k).

    Extrapolates **linearly** with the first/last segment slope (unlike np.interp, which clamps);
    snaps to y_end within 2e-13 of an end; on an interior knot OpenSim's bisection picks the segment.
    """

    x: np.ndarray
    y: np.ndarray
    kind: str = "PiecewiseLinearFunction"
    b: np.ndarray = field(init=False, repr=False)
    _search: _KnotSearch = field(init=False, repr=False)

    def __post_init__(self) -> None:
        x = _frozen_array(self.x)
        y = _frozen_array(self.y)
        _check_xy(x, y, "PiecewiseLinearFunction", 1)
        n = len(x)
        b = [0.0] * n
        for i in range(n - 1):
            rng = float(x[i + 1] - x[i])
            rng = rng if TINY < rng else TINY              # std::max(TINY, range)
            b[i] = (float(y[i + 1]) - float(y[i])) / rng
        if n > 1:
            b[n - 1] = b[n - 2]
        bb = np.array(b)
        bb.flags.writeable = False
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "b", bb)
        object.__setattr__(self, "_search", _KnotSearch(x))

    def value(self, x: ArrayLike) -> np.ndarray:
        a = _arr(x)
        X, Y, b = self.x, self.y, self.b
        with np.errstate(all="ignore"):
            k = self._search(a)
            v = Y[k] + (a - X[k]) * b[k]
            v = np.where(np.abs(a - X[-1]) <= ROUNDOFF, Y[-1], v)
            v = np.where(np.abs(a - X[0]) <= ROUNDOFF, Y[0], v)
            v = np.where(a > X[-1], Y[-1] + (a - X[-1]) * b[-1], v)
            v = np.where(a < X[0], Y[0] + (a - X[0]) * b[0], v)
        return _out(v)

    def derivative(self, x: ArrayLike) -> np.ndarray:
        a = _arr(x)
        X, b = self.x, self.b
        with np.errstate(all="ignore"):
            v = b[self._search(a)]
        return _out(_ends_slope(a, X, b, v))


@dataclass(frozen=True, eq=False)
class PiecewiseConstantFunction(Function):
    """y_k on x_k < a < x_(k+1); y_0 for a ≤ x_0 (+2e-13), y_(n−1) for a ≥ x_(n−1) (−2e-13); f' = 0.

    Exactly on an interior knot OpenSim's bisection path decides: knots 0..4, y = 10i give
    f(1) = 10, f(2) = 20, f(3) = 20. NaN gives y_(n//2) (the first bisection probe), as in OpenSim.
    """

    x: np.ndarray
    y: np.ndarray
    kind: str = "PiecewiseConstantFunction"
    _search: _KnotSearch = field(init=False, repr=False)

    def __post_init__(self) -> None:
        x = _frozen_array(self.x)
        y = _frozen_array(self.y)
        _check_xy(x, y, "PiecewiseConstantFunction", 1)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "_search", _KnotSearch(x))

    def value(self, x: ArrayLike) -> np.ndarray:
        a = _arr(x)
        X, Y = self.x, self.y
        with np.errstate(all="ignore"):
            v = Y[self._search(a)]
            v = np.where((a > X[-1]) | (np.abs(a - X[-1]) <= ROUNDOFF), Y[-1], v)
            v = np.where((a < X[0]) | (np.abs(a - X[0]) <= ROUNDOFF), Y[0], v)
        return _out(v)

    def derivative(self, x: ArrayLike) -> np.ndarray:
        return _out(np.zeros(np.shape(x)))


# --------------------------------------------------------------------------------------------------
# MultiplierFunction, Sine, StepFunction
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class MultiplierFunction(Function):
    """f(x) = inner(x)·scale; f' = inner'(x)·scale (OpenSim scales models this way)."""

    function: Function
    scale: float = 1.0
    kind: str = "MultiplierFunction"

    def __post_init__(self) -> None:
        object.__setattr__(self, "scale", float(self.scale))

    @property
    def nargs(self) -> int:  # type: ignore[override]
        return self.function.nargs

    def value(self, x: ArrayLike) -> np.ndarray:
        return _out(_arr(self.function.value(x)) * self.scale)

    def value_and_derivative(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(value(x), derivative(x)), sharing the inner function's work when it can."""
        if hasattr(self.function, "value_and_derivative"):
            v, d = self.function.value_and_derivative(x)
            return _out(_arr(v) * self.scale), _out(_arr(d) * self.scale)
        return self.value(x), self.derivative(x)

    def derivative(self, x: ArrayLike) -> np.ndarray:
        return _out(_arr(self.function.derivative(x)) * self.scale)

    def value_n(self, X: ArrayLike) -> np.ndarray:
        return _out(_arr(self.function.value_n(X)) * self.scale)

    def gradient_n(self, X: ArrayLike) -> np.ndarray:
        return _out(_arr(self.function.gradient_n(X)) * self.scale)


@dataclass(frozen=True, eq=False)
class Sine(Function):
    """f(x) = A·sin(ωx + φ) + o; f' = A·ω·sin(ωx + φ + π/2) (OpenSim's formula, n = 1)."""

    amplitude: float = 1.0
    omega: float = 1.0
    phase: float = 0.0
    offset: float = 0.0
    kind: str = "Sine"

    def __post_init__(self) -> None:
        for f in ("amplitude", "omega", "phase", "offset"):
            object.__setattr__(self, f, float(getattr(self, f)))

    def value(self, x: ArrayLike) -> np.ndarray:
        a = _arr(x)
        return _out(self.amplitude * np.sin(self.omega * a + self.phase) + self.offset)

    def derivative(self, x: ArrayLike) -> np.ndarray:
        a = _arr(x)
        return _out(self.amplitude * self.omega * np.sin(self.omega * a + self.phase + math.pi / 2))


@dataclass(frozen=True, eq=False)
class StepFunction(Function):
    """Quintic smoothstep from y0 = ``start_value`` to y1 = ``end_value`` over [t0, t1].

    u = (x − t0)/(t1 − t0) clamped to [0, 1], s(u) = 10u³ − 15u⁴ + 6u⁵, f = y0 + s(u)(y1 − y0);
    f = y0 for (x − t0)·sign(t1 − t0) ≤ 0, y1 for (x − t1)·sign(t1 − t0) ≥ 0 (SimTK::Function::Step);
    f' = s'(u)/(t1 − t0)·(y1 − y0), s'(u) = 30(u(u − 1))². t0 == t1 is rejected (Simbody does too).
    """

    transition_start_time: float = 0.99
    transition_end_time: float = 1.01
    start_value: float = 0.0
    end_value: float = 1.0
    kind: str = "StepFunction"

    def __post_init__(self) -> None:
        for f in ("transition_start_time", "transition_end_time", "start_value", "end_value"):
            object.__setattr__(self, f, float(getattr(self, f)))
        if self.transition_start_time == self.transition_end_time:
            raise ValueError(f"StepFunction: zero-length transition (both ends {self.transition_start_time})")

    def _parts(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """u clamped, masks (at/before start, at/after end), 1/(t1 − t0)."""
        x0, x1 = self.transition_start_time, self.transition_end_time
        ooxr = 1.0 / (x1 - x0)
        sign = float(np.sign(ooxr))
        before = (a - x0) * sign <= 0
        after = (a - x1) * sign >= 0
        u = np.clip((a - x0) * ooxr, 0.0, 1.0)
        return u, before, after, ooxr

    def value(self, x: ArrayLike) -> np.ndarray:
        y0, y1 = self.start_value, self.end_value
        with np.errstate(all="ignore"):
            u, before, after, _ = self._parts(_arr(x))
            s = u * u * u * (10 + u * (6 * u - 15))          # Simbody stepUp
            v = y0 + (0.0 + 1.0 * s) * (y1 - y0)              # y0 + stepAny(0, 1, ...)·(y1 − y0)
            v = np.where(after, y1, v)
            v = np.where(before, y0, v)
        return _out(v)

    def derivative(self, x: ArrayLike) -> np.ndarray:
        with np.errstate(all="ignore"):
            u, before, after, ooxr = self._parts(_arr(x))
            xxm1 = u * (u - 1)
            v = (1.0 * ooxr * (30 * xxm1 * xxm1)) * (self.end_value - self.start_value)
            v = np.where(before | after, 0.0 * self.start_value, v)    # Simbody's m_zero = 0·y0 (may be −0)
        return _out(v)


# --------------------------------------------------------------------------------------------------
# MultivariatePolynomialFunction
# --------------------------------------------------------------------------------------------------

def _mvp_exponents(dimension: int, order: int) -> np.ndarray:
    """(n_terms, dimension) exponents in OpenSim's coefficient order
    (``MultivariatePolynomial::generateCombinations``: the first variable's exponent varies
    slowest, each from 0 up to what the order leaves)."""
    out: list[list[int]] = []

    def rec(cur: list[int], total: int) -> None:
        if len(cur) == dimension:
            out.append(list(cur))
            return
        for i in range(order - total + 1):
            rec(cur + [i], total + i)

    rec([], 0)
    return np.array(out, dtype=int).reshape(len(out), dimension)


@dataclass(frozen=True, eq=False)
class MultivariatePolynomialFunction(Function):
    """f(x_0..x_{d-1}) = Σ_k c_k Π_j x_j^{e_kj} over every monomial of total degree ≤ ``order``
    (OpenSim 4.5+; the k-th coefficient belongs to the k-th exponent tuple of
    :func:`_mvp_exponents`). OpenSim evaluates a Horner scheme of the same polynomial, so values
    agree to round-off. Takes ``dimension`` arguments (value_n/gradient_n)."""

    coefficients: tuple[float, ...] = ()
    dimension: int = 1
    order: int = 0
    kind: str = "MultivariatePolynomialFunction"

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in np.asarray(self.coefficients, dtype=np.float64).reshape(-1))
        object.__setattr__(self, "coefficients", c)
        if self.dimension < 1 or self.order < 0:
            raise ValueError(f"{self.kind}: dimension must be >= 1 and order >= 0, got {self.dimension}, "
                             f"{self.order}")
        e = _mvp_exponents(self.dimension, self.order)
        if len(c) != len(e):
            raise ValueError(f"{self.kind}: dimension {self.dimension} and order {self.order} need {len(e)} "
                             f"coefficients, got {len(c)}")
        object.__setattr__(self, "_exp", e)

    @property
    def nargs(self) -> int:  # type: ignore[override]
        return self.dimension

    def _X(self, X: ArrayLike) -> np.ndarray:
        X = _arr(X)
        if (X.shape[-1] if X.ndim else 0) != self.dimension:
            raise ValueError(f"{self.kind} takes {self.dimension} arguments, X has shape {X.shape}")
        return X

    def value_n(self, X: ArrayLike) -> np.ndarray:
        X = self._X(X)
        e = self._exp                                                     # (K, d)
        terms = np.prod(X[..., None, :] ** e, axis=-1)                    # (..., K)
        return _out(terms @ np.asarray(self.coefficients))

    def gradient_n(self, X: ArrayLike) -> np.ndarray:
        X = self._X(X)
        e = self._exp
        c = np.asarray(self.coefficients)
        g = np.empty(X.shape)
        for j in range(self.dimension):
            ej = e.copy()
            ej[:, j] = np.maximum(e[:, j] - 1, 0)
            terms = e[:, j] * np.prod(X[..., None, :] ** ej, axis=-1)
            g[..., j] = terms @ c
        return _out(g)

    def value(self, x: ArrayLike) -> np.ndarray:
        if self.dimension != 1:
            raise ValueError(f"{self.kind} has {self.dimension} arguments; use value_n/gradient_n")
        a = _arr(x)
        return self.value_n(a[..., None])

    def derivative(self, x: ArrayLike) -> np.ndarray:
        if self.dimension != 1:
            raise ValueError(f"{self.kind} has {self.dimension} arguments; use value_n/gradient_n")
        a = _arr(x)
        return _out(np.asarray(self.gradient_n(a[..., None]))[..., 0])


# --------------------------------------------------------------------------------------------------
# XML reading
# --------------------------------------------------------------------------------------------------

_SPLINE_TAGS = ("SimmSpline", "NaturalCubicSpline", "natCubicSpline")
FUNCTION_TAGS: tuple[str, ...] = (
    "Constant", "LinearFunction", "PolynomialFunction", *_SPLINE_TAGS, "GCVSpline",
    "PiecewiseLinearFunction", "PiecewiseConstantFunction", "MultiplierFunction", "Sine", "StepFunction",
    "MultivariatePolynomialFunction",
)
"""XML tags read_function understands (``NaturalCubicSpline`` and ``natCubicSpline`` are SimmSplines)."""

_NUMBER = re.compile(r"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|inf|infinity|nan)", re.IGNORECASE)


def _is_element(node: Any) -> bool:
    return isinstance(node.tag, str)


def _children(el: Any) -> list:
    return [c for c in el if _is_element(c)]


def _el_path(el: Any) -> str:
    parts = []
    while el is not None:
        name = el.get("name")
        parts.append(f"{el.tag}[{name}]" if name else el.tag)
        el = el.getparent()
    return "/" + "/".join(reversed(parts))


def _err(msg: str, el: Any, path: str | PathLike | None) -> ReadError:
    return ReadError(msg, path=path, line=getattr(el, "sourceline", None), element=_el_path(el))


def _numbers(el: Any, path: Any) -> list[float]:
    vals = []
    for tok in (el.text or "").split():
        if not _NUMBER.fullmatch(tok):
            raise _err(f"malformed number {tok!r} in <{el.tag}>", el, path)
        vals.append(float(tok))
    return vals


def _prop(fel: Any, name: str) -> Any:
    for c in fel:
        if _is_element(c) and c.tag == name:
            return c
    return None


def _array(fel: Any, name: str, path: Any, default: list[float] | None = None) -> list[float]:
    p = _prop(fel, name)
    if p is None:
        if default is None:
            raise _err(f"<{fel.tag}> has no <{name}>", fel, path)
        return list(default)
    return _numbers(p, path)


def _scalar(fel: Any, name: str, path: Any, default: float) -> float:
    p = _prop(fel, name)
    if p is None:
        return default
    v = _numbers(p, path)
    if len(v) != 1:
        raise _err(f"<{name}> must hold exactly one number, got {len(v)}", p, path)
    return v[0]


def _xy(fel: Any, path: Any, min_n: int) -> tuple[list[float], list[float]]:
    x = _array(fel, "x", path, [])
    y = _array(fel, "y", path, [])
    if len(x) != len(y):
        raise _err(f"<{fel.tag}>: <x> has {len(x)} values but <y> has {len(y)}", fel, path)
    if len(x) < min_n:
        raise _err(f"<{fel.tag}> needs at least {min_n} points, got {len(x)}", fel, path)
    return x, y


def _build(fel: Any, path: Any) -> Function:
    tag = fel.tag
    if fel.get("file"):
        raise _err(f"<{tag} file=...>: functions stored in separate files are not supported", fel, path)
    if tag == "Constant":
        return Constant(_scalar(fel, "value", path, 0.0), kind=tag)
    if tag == "LinearFunction":
        c = _array(fel, "coefficients", path, [1.0, 0.0])
        if not c:
            raise _err("<LinearFunction> has no coefficients", fel, path)
        return LinearFunction(tuple(c), kind=tag)
    if tag == "MultivariatePolynomialFunction":
        d = _scalar(fel, "dimension", path, 0.0)
        o = _scalar(fel, "order", path, 0.0)
        if d != int(d) or o != int(o):
            raise _err(f"<{tag}>: dimension and order must be integers, got {d:g}, {o:g}", fel, path)
        return MultivariatePolynomialFunction(tuple(_array(fel, "coefficients", path, [])), int(d), int(o), kind=tag)
    if tag == "PolynomialFunction":
        return PolynomialFunction(tuple(_array(fel, "coefficients", path, [1.0])), kind=tag)
    if tag in _SPLINE_TAGS:
        x, y = _xy(fel, path, 2)
        return SimmSpline(np.array(x), np.array(y), kind=tag)
    if tag == "GCVSpline":
        m = _scalar(fel, "half_order", path, 0.0)
        var = _scalar(fel, "error_variance", path, 0.0)
        if m != int(m) or not 1 <= m <= 4:
            raise _err(f"<GCVSpline>: half_order must be 1..4, got {m:g}", fel, path)
        x, y = _xy(fel, path, int(2 * m))
        return GCVSpline(np.array(x), np.array(y), int(m), var, kind=tag)
    if tag == "PiecewiseLinearFunction":
        x, y = _xy(fel, path, 1)
        return PiecewiseLinearFunction(np.array(x), np.array(y), kind=tag)
    if tag == "PiecewiseConstantFunction":
        x, y = _xy(fel, path, 1)
        return PiecewiseConstantFunction(np.array(x), np.array(y), kind=tag)
    if tag == "MultiplierFunction":
        # a deprecated-style property: OpenSim reads only the wrapped <function><F>..</F></function>
        # form; an unwrapped <F name="function"> is ignored and evaluation then fails.
        wrapper = _prop(fel, "function")
        inner = None if wrapper is None else read_function(wrapper, path)
        if inner is None:
            raise _err("<MultiplierFunction> has no inner function; OpenSim needs the wrapped form "
                       "<function><SimmSpline>...</SimmSpline></function>", fel, path)
        return MultiplierFunction(inner, _scalar(fel, "scale", path, 1.0), kind=tag)
    if tag == "Sine":
        return Sine(_scalar(fel, "amplitude", path, 1.0), _scalar(fel, "omega", path, 1.0),
                    _scalar(fel, "phase", path, 0.0), _scalar(fel, "offset", path, 0.0), kind=tag)
    if tag == "StepFunction":
        return StepFunction(_scalar(fel, "transition_start_time", path, 0.99),
                            _scalar(fel, "transition_end_time", path, 1.01),
                            _scalar(fel, "start_value", path, 0.0), _scalar(fel, "end_value", path, 1.0),
                            kind=tag)
    raise _unknown(fel, path)


def _unknown(el: Any, path: Any) -> ReadError:
    return _err(f"unsupported function type <{el.tag}>; supported: {', '.join(FUNCTION_TAGS)}", el, path)


def read_function(element: Any, path: str | PathLike | None = None) -> Function | None:
    """Build the function held by ``element`` (an lxml element).

    ``element`` is either a function element itself (``<LinearFunction name="function">``, any tag in
    FUNCTION_TAGS) or a wrapper/property element holding exactly one function element
    (``<function>``, ``<coupled_coordinates_function>``, …). An empty wrapper gives None.
    ``kind`` keeps the XML tag. Missing properties take OpenSim's defaults. A MultiplierFunction's inner
    function must be wrapped in ``<function>`` (OpenSim ignores an unwrapped one and then fails).
    Raises ReadError (with ``path``, line and element path) for unknown tags, malformed numbers,
    x/y length mismatch, too few points, unsorted x, or an unsupported GCVSpline.
    """
    if element.tag in FUNCTION_TAGS:
        try:
            return _build(element, path)
        except ValueError as exc:
            if isinstance(exc, ReadError):
                raise
            raise _err(str(exc), element, path) from None
    kids = _children(element)
    if not kids:
        if (element.text or "").strip():
            raise _err(f"<{element.tag}> holds text {element.text.strip()[:40]!r}, expected a function element",
                       element, path)
        return None
    if element.get("name") is not None:
        raise _unknown(element, path)     # an unwrapped function of a type we do not know
    if len(kids) > 1:
        raise _err(f"<{element.tag}> holds {len(kids)} elements ({', '.join(k.tag for k in kids)}); "
                   "expected exactly one function", element, path)
    if kids[0].tag not in FUNCTION_TAGS:
        raise _unknown(kids[0], path)
    return read_function(kids[0], path)


def read_function_property(owner: Any, name: str, path: str | PathLike | None = None) -> Function | None:
    """The function-valued property ``name`` of the object element ``owner``, found as OpenSim does.

    1. the first child ``<name>`` (wrapped form; empty → None);
    2. else the first child whose ``name`` attribute is ``name`` (unwrapped; must be a function tag);
    3. else the first child function element without a ``name`` attribute;
    4. else None (property absent).
    """
    kids = _children(owner)
    for c in kids:
        if c.tag == name:
            return read_function(c, path)
    for c in kids:
        if c.get("name") == name:
            if c.tag not in FUNCTION_TAGS:
                raise _unknown(c, path)
            return read_function(c, path)
    for c in kids:
        if not c.get("name") and c.tag in FUNCTION_TAGS:
            return read_function(c, path)
    return None
