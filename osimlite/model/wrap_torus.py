"""WrapTorus as OpenSim 4.6 computes it (``OpenSim/Simulation/Wrap/WrapTorus.cpp``), one segment at a time.

OpenSim wraps a segment p1 → p2 (in the torus frame: ring in the z = 0 plane round the z axis,
ring radius ``outer_radius``, tube radius ``inner_radius``) in two steps:

1. ``findClosestPoint``: a point of the line p1p2 near the ring circle, found as a zero of
   OpenSim's residual g(u) along the line x(u) = p + u·n (|n| = 1) by OpenSim's MINPACK
   ``lmdif`` (a Levenberg–Marquardt least-squares solver; here one residual g and one unknown u:
   forward-difference derivative with the fixed step 1e-5, ``ftol = xtol = 1e-4``, step bound
   factor 0.2 and OpenSim's change that an initial step bound ≤ 1e-4 becomes the factor itself),
   started at u = 0 once from p1 towards p2 and once from p2 towards p1. The better of the two —
   the nearer to the circle, or, with a quadrant, the one on its side (none there: no wrap) — is
   projected radially onto the circle. OpenSim's g has a factor 2 too many in its last term:
   g(u) = 2 x·n − 4R (x_xy·n_xy)/|x_xy| is d/du |x(u) − C_2R|², the stationarity condition of the
   distance to a circle of radius **2R**, not R (reproduced: it decides where the cylinder goes).
2. A cylinder of radius ``inner_radius`` and length 10000, quadrant ``+x``, is put at that circle
   point with its x axis towards the torus axis and its own axis along the circle's tangent, and
   ``WrapCylinder::wrapLine`` wraps the segment over it (the inside of the ring).

OpenSim's stopping tolerance is loose (``xtol = 1e-4`` relative to |u|), so its circle point is not
the exact stationary point, and where the line has several (a line through the ring) which one it
reaches depends on the start. This module therefore follows ``lmdif`` step by step for the one
unknown — every operation in OpenSim's order — so that the iteration stops where OpenSim's does;
the result then depends on the start and the stop exactly as OpenSim's does. (Written from what
MINPACK's algorithm computes, specialised to one residual and one unknown; not a copy.)

Also as OpenSim: the torus never reports ``mandatoryWrap`` or ``insideRadius`` (its wrapLine
returns ``wrapped`` whatever the cylinder found; when the cylinder did not wrap, the result has no
points and NaN tangent points, so the segment can never be the best one), and the cylinder frame's
rotation is made through a quaternion (``SimTK::Rotation(Mat33)``).
"""
from __future__ import annotations

import math

from .wrap import MANDATORY, NAN, NO_WRAP, WRAPPED, Wrap, _cross, _div, _dsign, _normalize, wrap_cylinder

CYL_LENGTH = 10000.0
_MACHEP = 1.2e-16            # Lmdif.cpp
_DWARF = 1.0e-38
_RDWARF, _RGIANT = 3.834e-20, 1.304e19
_FD_STEP = 1e-5              # OpenSim's fdjac2: a fixed forward-difference step
FTOL = XTOL = 1e-4           # WrapTorus::findClosestPoint
_FACTOR, _MAXFEV = 0.2, 500


def _sqrt(x: float) -> float:
    return math.sqrt(x) if x >= 0.0 else NAN


def _enorm(x: float) -> float:
    """MINPACK's enorm of one component (its three ranges: small, intermediate, large)."""
    a = abs(x)
    if _RDWARF < a < _RGIANT:
        return math.sqrt(a * a)
    return a            # the small and large branches give |x| (and NaN for NaN)


def _dmax(a: float, b: float) -> float:
    return a if a >= b else b


def _dmin(a: float, b: float) -> float:
    return a if a <= b else b


def _qrsolv(r: float, d: float, qtb: float) -> tuple[float, float]:
    """MINPACK qrsolv for n = 1: the solution x of [r; d]·x ≈ [qtb; 0] by a Givens rotation, and
    the rotated diagonal s."""
    w = qtb
    if d != 0.0:
        if abs(r) < abs(d):
            cotan = r / d
            sin = 0.5 / math.sqrt(0.25 + 0.25 * cotan * cotan)
            cos = sin * cotan
        else:
            tan = d / r
            cos = 0.5 / math.sqrt(0.25 + 0.25 * tan * tan)
            sin = cos * tan
        s = cos * r + sin * d
        w = cos * w + sin * 0.0
    else:
        s = r
    if s == 0.0:
        return 0.0, s
    return w / s, s


def _lmpar(r: float, diag: float, qtb: float, delta: float, par: float) -> tuple[float, float]:
    """MINPACK lmpar for n = 1: the Levenberg–Marquardt parameter for the step bound ``delta`` and
    the (not yet negated) step."""
    nonsingular = r != 0.0
    x = qtb / r if nonsingular else 0.0
    wa2 = diag * x
    dxnorm = _enorm(wa2)
    fp = dxnorm - delta
    if fp <= 0.1 * delta:
        return 0.0, x                        # the Gauss-Newton step is inside the bound
    parl = 0.0
    if nonsingular:
        t = _enorm((diag * (wa2 / dxnorm)) / r)
        parl = ((fp / delta) / t) / t
    gnorm = _enorm((0.0 + r * qtb) / diag)
    paru = gnorm / delta
    if paru == 0.0:
        paru = _DWARF / _dmin(delta, 0.1)
    par = _dmin(_dmax(par, parl), paru)
    if par == 0.0:
        par = gnorm / dxnorm
    it = 0
    while True:
        it += 1
        if par == 0.0:
            par = _dmax(_DWARF, 0.001 * paru)
        x, sdiag = _qrsolv(r, math.sqrt(par) * diag, qtb)
        wa2 = diag * x
        dxnorm = _enorm(wa2)
        prev, fp = fp, dxnorm - delta
        if abs(fp) <= 0.1 * delta or (parl == 0.0 and fp <= prev and prev < 0.0) or it == 10:
            return par, x
        t = _enorm((diag * (wa2 / dxnorm)) / sdiag)
        parc = ((fp / delta) / t) / t
        if fp > 0.0:
            parl = _dmax(parl, par)
        if fp < 0.0:
            paru = _dmin(paru, par)
        par = _dmax(parl, par + parc)


def lmdif1(fcn, x: float = 0.0, ftol: float = FTOL, xtol: float = XTOL, gtol: float = 0.0,
           maxfev: int = _MAXFEV, factor: float = _FACTOR) -> tuple[float, int, int]:
    """OpenSim's ``lmdif_C`` for one residual ``fcn(x)`` of one unknown, from ``x``: (x, info, nfev)
    where ``info`` is MINPACK's termination code (1 relative reduction ≤ ftol, 2 step bound ≤
    xtol·|x|, 3 both, 4 zero gradient, 5 maxfev evaluations, 6–8 machine-precision limits).

    OpenSim's changes to MINPACK are kept: the Jacobian is a forward difference with the fixed step
    1e-5 and is not counted in ``nfev``; an initial step bound |factor·|diag·x|| ≤ 1e-4 is replaced
    by ``factor``."""
    fvec = fcn(x)
    nfev = 1
    fnorm = _enorm(fvec)
    par = 0.0
    it = 1
    diag = delta = xnorm = 0.0
    while True:                                   # outer loop: a new Jacobian
        fjac = (fcn(x + _FD_STEP) - fvec) / _FD_STEP
        # qrfac (Householder on the 1×1 Jacobian)
        acnorm = _enorm(fjac)
        ajnorm = _enorm(fjac)
        if ajnorm != 0.0:
            if fjac < 0.0:
                ajnorm = -ajnorm
            fjac = fjac / ajnorm + 1.0
        rdiag = -ajnorm
        if it == 1:
            diag = acnorm if acnorm != 0.0 else 1.0
            xnorm = _enorm(diag * x)
            delta = factor * xnorm
            if abs(delta) <= 1e-4:
                delta = factor
        # qtf = Qᵀ f
        qtf = fvec
        if fjac != 0.0:
            qtf = qtf + fjac * (-(0.0 + fjac * qtf) / fjac)
        r = rdiag
        gnorm = 0.0
        if fnorm != 0.0 and acnorm != 0.0:
            gnorm = _dmax(gnorm, abs((0.0 + r * (qtf / fnorm)) / acnorm))
        if gnorm <= gtol:
            return x, 4, nfev
        diag = _dmax(diag, acnorm)
        while True:                               # inner loop: until a step succeeds
            par, step = _lmpar(r, diag, qtf, delta, par)
            p = -step
            xp = x + p
            pnorm = _enorm(diag * p)
            if it == 1:
                delta = _dmin(delta, pnorm)
            fp = fcn(xp)
            nfev += 1
            fnorm1 = _enorm(fp)
            actred = -1.0
            if 0.1 * fnorm1 < fnorm:
                t = fnorm1 / fnorm
                actred = 1.0 - t * t
            temp1 = _enorm(0.0 + r * p) / fnorm
            temp2 = (math.sqrt(par) * pnorm) / fnorm
            prered = temp1 * temp1 + (temp2 * temp2) / 0.5
            dirder = -(temp1 * temp1 + temp2 * temp2)
            ratio = actred / prered if prered != 0.0 else 0.0
            if ratio <= 0.25:
                t = 0.5 if actred >= 0.0 else 0.5 * dirder / (dirder + 0.5 * actred)
                if 0.1 * fnorm1 >= fnorm or t < 0.1:
                    t = 0.1
                delta = t * _dmin(delta, pnorm / 0.1)
                par = par / t
            elif par == 0.0 or ratio >= 0.75:
                delta = pnorm / 0.5
                par = 0.5 * par
            if ratio >= 1e-4:
                x = xp
                fvec = fp
                xnorm = _enorm(diag * x)
                fnorm = fnorm1
                it += 1
            reduced = abs(actred) <= ftol and prered <= ftol and 0.5 * ratio <= 1.0
            info = 1 if reduced else 0
            if delta <= xtol * xnorm:
                info = 3 if reduced else 2
            if info:
                return x, info, nfev
            if nfev >= maxfev:
                return x, 5, nfev
            if abs(actred) <= _MACHEP and prered <= _MACHEP and 0.5 * ratio <= 1.0:
                return x, 6, nfev
            if delta <= _MACHEP * xnorm:
                return x, 7, nfev
            if gnorm <= _MACHEP:
                return x, 8, nfev
            if ratio >= 1e-4:
                break


def circle_residual(p1, p2, radius: float):
    """WrapTorus::calcCircleResids at x = p1 + u·n (n the unit vector p1 → p2): as OpenSim writes it,
    g(u) = 2 x·n − 2·radius·(2 c4 u + 2 c3)/|x_xy|, which is d/du of the squared distance to the
    circle of radius 2·``radius`` round the z axis in z = 0 (the derivative for ``radius`` itself
    would have half the last term). Returns (g, n)."""
    dx, dy, dz = p2[0] - p1[0], p2[1] - p1[1], p2[2] - p1[2]
    mag = math.sqrt(dx * dx + dy * dy + dz * dz)
    nx, ny, nz = _div(dx, mag), _div(dy, mag), _div(dz, mag)
    c2 = 2.0 * (p1[0] * nx + p1[1] * ny + p1[2] * nz)
    c3 = p1[0] * nx + p1[1] * ny
    c4 = nx * nx + ny * ny
    c5 = p1[0] * p1[0] + p1[1] * p1[1]
    two_r = 2.0 * radius

    def g(u: float) -> float:
        s = _sqrt(u * u * c4 + 2.0 * c3 * u + c5)
        return c2 + 2.0 * u - _div(two_r * (2.0 * c4 * u + 2.0 * c3), s)
    return g, (nx, ny, nz)


def _line_point(p1, p2, radius: float):
    """One pass of findClosestPoint: lmdif from u = 0 at p1 towards p2; the line point and its
    distance to the circle."""
    g, n = circle_residual(p1, p2, radius)
    u, _, _ = lmdif1(g, 0.0)
    x, y, z = p1[0] + u * n[0], p1[1] + u * n[1], p1[2] + u * n[2]
    d = _sqrt(x * x + y * y + z * z + radius * radius - 2.0 * radius * math.sqrt(x * x + y * y))
    return (x, y, z), d


def closest_circle_point(radius: float, p1, p2, wrap_sign: int, wrap_axis: int):
    """WrapTorus::findClosestPoint: the point of the circle (radius ``radius`` round z, in z = 0)
    nearest to the line p1p2 as OpenSim's two lmdif passes find it, or None when a quadrant
    constraint rejects both passes."""
    a1, d1 = _line_point(p1, p2, radius)
    a2, d2 = _line_point(p2, p1, radius)
    if wrap_sign != 0:
        ok1, ok2 = _dsign(a1[wrap_axis]) == wrap_sign, _dsign(a2[wrap_axis]) == wrap_sign
        if ok1 and ok2:
            a = a1 if d1 < d2 else a2
        elif ok1:
            a = a1
        elif ok2:
            a = a2
        else:
            return None
    else:
        a = a1 if d1 < d2 else a2
    mag = math.sqrt(a[0] * a[0] + a[1] * a[1])
    return (_div(a[0] * radius, mag), _div(a[1] * radius, mag), 0.0)


def _rotation_from_rows(m):
    """SimTK::Rotation(Mat33) of a nearly orthogonal matrix (rows ``m``): through the quaternion
    (Spurrier's method, canonicalised) and back, as Simbody builds it."""
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr >= m[0][0] and tr >= m[1][1] and tr >= m[2][2]:
        q = [1 + tr, m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1]]
    elif m[0][0] >= m[1][1] and m[0][0] >= m[2][2]:
        q = [m[2][1] - m[1][2], 1 - (tr - 2 * m[0][0]), m[0][1] + m[1][0], m[0][2] + m[2][0]]
    elif m[1][1] >= m[2][2]:
        q = [m[0][2] - m[2][0], m[0][1] + m[1][0], 1 - (tr - 2 * m[1][1]), m[1][2] + m[2][1]]
    else:
        q = [m[1][0] - m[0][1], m[0][2] + m[2][0], m[1][2] + m[2][1], 1 - (tr - 2 * m[2][2])]
    scale = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0:
        scale = -scale
    q0, q1, q2, q3 = (v / scale for v in q)
    q00, q11, q22, q33 = q0 * q0, q1 * q1, q2 * q2, q3 * q3
    q01, q02, q03 = q0 * q1, q0 * q2, q0 * q3
    q12, q13, q23 = q1 * q2, q1 * q3, q2 * q3
    a, b = q00 - q11, q22 - q33
    return ((q00 + q11 - q22 - q33, 2 * (q12 - q03), 2 * (q13 + q02)),
            (2 * (q12 + q03), a + b, 2 * (q23 - q01)),
            (2 * (q13 - q02), 2 * (q23 + q01), a - b))


def _mv(R, v):
    return (R[0][0] * v[0] + R[0][1] * v[1] + R[0][2] * v[2],
            R[1][0] * v[0] + R[1][1] * v[1] + R[1][2] * v[2],
            R[2][0] * v[0] + R[2][1] * v[1] + R[2][2] * v[2])


def _mtv(R, v):
    return (R[0][0] * v[0] + R[1][0] * v[1] + R[2][0] * v[2],
            R[0][1] * v[0] + R[1][1] * v[1] + R[2][1] * v[2],
            R[0][2] * v[0] + R[1][2] * v[1] + R[2][2] * v[2])


def wrap_torus(p1, p2, inner_radius: float, outer_radius: float, wrap_sign: int, wrap_axis: int,
               single_wrap: bool) -> Wrap:
    """WrapTorus::wrapLine: the segment p1 → p2 (torus frame, m) over the inside of the ring."""
    c = closest_circle_point(outer_radius, p1, p2, wrap_sign, wrap_axis)
    if c is None:
        return Wrap(NO_WRAP)
    cp = (-c[0], -c[1], -c[2])
    cx, _ = _normalize(cp)
    cy = (0.0, 0.0, -1.0)
    cz = _cross(cx, cy)
    R = _rotation_from_rows((cx, cy, cz))
    o = _mv(R, cp)                               # the cylinder frame: x_cyl = R·x + o

    def to_cyl(v):
        w = _mv(R, v)
        return (o[0] + w[0], o[1] + w[1], o[2] + w[2])

    def from_cyl(v):
        return _mtv(R, (v[0] - o[0], v[1] - o[1], v[2] - o[2]))

    res = wrap_cylinder(to_cyl(p1), to_cyl(p2), inner_radius, CYL_LENGTH, 1, 0, single_wrap)
    if res.code in (WRAPPED, MANDATORY) and res.points:
        return Wrap(WRAPPED, from_cyl(res.r1), from_cyl(res.r2), res.length, [from_cyl(q) for q in res.points])
    # the cylinder did not wrap: OpenSim still answers "wrapped", with no points and the previous
    # wrap's tangent points scaled by a NaN factor
    return Wrap(WRAPPED, (NAN, NAN, NAN), (NAN, NAN, NAN), 0.0, [])


__all__ = ["wrap_torus", "closest_circle_point", "lmdif1", "circle_residual", "CYL_LENGTH", "FTOL", "XTOL"]
