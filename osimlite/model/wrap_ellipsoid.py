"""WrapEllipsoid as OpenSim 4.6 computes it (``WrapEllipsoid::wrapLine`` and its helpers).

OpenSim normalises the ellipsoid (factor 3 / Σ radii), finds the line's two intersections with
it, picks a point c1 on the surface by the PathWrap's method (``hybrid`` blends the closest point
along the best-aligned axis with a "fan" of 298 closest points along the chord; ``midpoint``: the
point closest to the chord's midpoint; ``axial``: along the best axis), slides each tangent point
within the plane through p1, p2 and c1 until the line from its end point is tangent (a damped
Gauss–Newton iteration, ``calcTangentPoint``) and measures the surface path as a polyline of up
to 499 points in that plane (``CalcDistanceOnEllipsoid``), going round the far side when the near
one bends backwards. Each step is reproduced in the same order of operations (the fan and the
polyline vectorised with NumPy, summed in sequence), so the iterations stop where OpenSim's do.
"""
from __future__ import annotations

import math

import numpy as np

from .wrap import (INSIDE, MANDATORY, NAN, NO_WRAP, ROUNDOFF_ERROR, Wrap, _add, _cross, _div, _dot, _dsign, _mul,
                   _norm, _normalize, _sub)

TOL_1 = 1e-4
TINY = 1e-8
MU_BLEND_MIN = 0.7073
MU_BLEND_MAX = 0.9
NUM_FAN_SAMPLES = 300
SV_BOUNDARY_BLEND = 0.3
_NAN3 = (NAN, NAN, NAN)


def _sqrt(x: float) -> float:
    return math.sqrt(x) if x >= 0.0 else NAN


def _acos(x: float) -> float:
    return math.acos(x) if -1.0 <= x <= 1.0 else NAN


def _equal0(x: float) -> bool:
    return abs(0.0 - x) <= ROUNDOFF_ERROR


def closest_point_to_ellipse(a, b, u, v):
    """WrapEllipsoid::closestPointToEllipse: (x, y) on the ellipse (x/a)² + (y/b)² = 1 nearest (u, v)."""
    a2, b2 = a * a, b * b
    a2u2, b2v2 = a2 * u * u, b2 * v * v
    near_x, near_y = _equal0(u), _equal0(v)
    if near_x and near_y:
        if a < b:
            return (-a if u < 0.0 else a), v
        return u, (-b if v < 0.0 else b)
    if near_x:
        if a >= b or abs(v) >= b - a2 / b:
            return u, (b if v >= 0 else -b)
        y = b2 * v / (b2 - a2)
        ydb = y / b
        return a * math.sqrt(abs(1 - ydb * ydb)), y
    if near_y:
        if b >= a or abs(u) >= a - b2 / a:
            return (a if u >= 0 else -a), v
        x = a2 * u / (a2 - b2)
        xda = x / a
        return x, b * math.sqrt(abs(1 - xda * xda))
    if (u / a) * (u / a) + (v / b) * (v / b) < 1.0:
        t = 0.0
    else:
        t = max(a, b) * math.sqrt(u * u + v * v)
    P = Q = 0.0
    for _ in range(64):
        P = t + a2
        P2 = P * P
        Q = t + b2
        Q2 = Q * Q
        f = P2 * Q2 - a2u2 * Q2 - b2v2 * P2
        if abs(f) < 1e-09:
            break
        fp = 2.0 * (P * Q * (P + Q) - a2u2 * Q - b2v2 * P)
        t -= f / fp
    return a2 * u / P, b2 * v / Q


def find_closest_point(a, b, c, uvw, keep, dims, axis: int = -1):
    """WrapEllipsoid::findClosestPoint: the point of the ellipsoid with radii a, b, c nearest
    ``uvw``; ``keep`` is returned where OpenSim leaves its output unchanged (no convergence in 64
    Newton steps). ``dims`` are the wrap object's own (unnormalised) radii, which OpenSim uses to
    choose the cross-section when a coordinate is zero."""
    u, v, w = uvw
    if axis < 0:
        best = math.inf
        for i in range(3):
            if _equal0(uvw[i]):
                s = sum(dims[j] for j in range(3) if j != i)
                if best > s:
                    axis, best = i, s
    if axis == 0:
        y, z = closest_point_to_ellipse(b, c, v, w)
        return (u, y, z)
    if axis == 1:
        z, x = closest_point_to_ellipse(c, a, w, u)
        return (x, v, z)
    if axis == 2:
        x, y = closest_point_to_ellipse(a, b, u, v)
        return (x, y, w)
    a2, b2, c2 = a * a, b * b, c * c
    a2u2, b2v2, c2w2 = a2 * u * u, b2 * v * v, c2 * w * w
    if (u / a) * (u / a) + (v / b) * (v / b) + (w / c) * (w / c) < 1.0:
        t = 0.0
    else:
        t = max(a, b, c) * math.sqrt(u * u + v * v + w * w)
    for _ in range(64):
        P = t + a2
        P2 = P * P
        Q = t + b2
        Q2 = Q * Q
        R = t + c2
        R2 = R * R
        f = P2 * Q2 * R2 - a2u2 * Q2 * R2 - b2v2 * P2 * R2 - c2w2 * P2 * Q2
        if abs(f) < 1e-09:
            return (a2 * u / P, b2 * v / Q, c2 * w / R)
        PQ, PR, QR, PQR = P * Q, P * R, Q * R, P * Q * R
        fp = 2.0 * (PQR * (QR + PR + PQ) - a2u2 * QR * (Q + R) - b2v2 * PR * (P + R) - c2w2 * PQ * (P + Q))
        t -= f / fp
    return keep


def _closest_points_general(a, b, c, U):
    """find_closest_point's general case for many points U (n, 3) at once; (X (n, 3), converged)."""
    a2, b2, c2 = a * a, b * b, c * c
    u, v, w = U[:, 0], U[:, 1], U[:, 2]
    a2u2, b2v2, c2w2 = a2 * u * u, b2 * v * v, c2 * w * w
    inside = (u / a) * (u / a) + (v / b) * (v / b) + (w / c) * (w / c) < 1.0
    t = np.where(inside, 0.0, max(a, b, c) * np.sqrt(u * u + v * v + w * w))
    X = np.full(U.shape, np.nan)
    done = np.zeros(len(U), dtype=bool)
    with np.errstate(all="ignore"):
        for _ in range(64):
            P = t + a2
            P2 = P * P
            Q = t + b2
            Q2 = Q * Q
            R = t + c2
            R2 = R * R
            f = P2 * Q2 * R2 - a2u2 * Q2 * R2 - b2v2 * P2 * R2 - c2w2 * P2 * Q2
            new = (np.abs(f) < 1e-09) & ~done
            if new.any():
                X[new, 0] = a2 * u[new] / P[new]
                X[new, 1] = b2 * v[new] / Q[new]
                X[new, 2] = c2 * w[new] / R[new]
                done |= new
                if done.all():
                    break
            PQ, PR, QR, PQR = P * Q, P * R, Q * R, P * Q * R
            fp = 2.0 * (PQR * (QR + PR + PQ) - a2u2 * QR * (Q + R) - b2v2 * PR * (P + R) - c2w2 * PQ * (P + Q))
            t = np.where(done, t, t - f / fp)
    return X, done


def _fan(a, r1, r1r2, start, dims):
    """The normalised sum of the directions from 298 chord points to their closest surface points
    (the hybrid method's fan); ``start`` is t_c1[0] before the loop (kept by a failed search)."""
    n = NUM_FAN_SAMPLES
    tt = np.arange(1, n - 1) / n
    S = np.asarray(r1)[None, :] + tt[:, None] * np.asarray(r1r2)[None, :]
    special = np.any(np.abs(0.0 - S) <= ROUNDOFF_ERROR, axis=1)
    C, ok = _closest_points_general(a[0], a[1], a[2], S)
    prev = tuple(start)
    rows = []
    for k in range(len(S)):        # OpenSim's sequence: a failed search keeps the previous point
        if special[k]:
            prev = find_closest_point(a[0], a[1], a[2], tuple(S[k]), prev, dims)
        elif ok[k]:
            prev = (float(C[k, 0]), float(C[k, 1]), float(C[k, 2]))
        rows.append(prev)
    C = np.array(rows)
    V = C - S
    mag = np.sqrt(V[:, 0] * V[:, 0] + V[:, 1] * V[:, 1] + V[:, 2] * V[:, 2])
    with np.errstate(all="ignore"):
        V = np.where((mag >= np.finfo(float).eps)[:, None], V * (1.0 / mag)[:, None], 0.0)
    vs = np.cumsum(V, axis=0)[-1]           # summed in order, as OpenSim's loop
    vsum, _ = _normalize((float(vs[0]), float(vs[1]), float(vs[2])))
    return vsum, tuple(C[-1])


def _tangent_point(p1e, r1, p1, m, a, vs, vs4):
    """WrapEllipsoid::calcTangentPoint (normalised units): r1 moved within the plane (vs, vs4)
    until the line p1 → r1 is tangent to the ellipsoid."""
    if abs(p1e) < 0.0001:
        return tuple(p1)
    r1 = list(r1)
    a2 = [a[0] * a[0], a[1] * a[1], a[2] * a[2]]

    def resid(r1, d1):
        nr1 = [2.0 * (r1[i] - m[i]) / a2[i] for i in range(3)]
        e0 = _dot(vs, r1) + vs4
        e1 = -1.0
        for i in range(3):
            q = (r1[i] - m[i]) / a[i]
            e1 += q * q
        e2 = _dot(nr1, r1) + d1
        e3 = _dot(nr1, p1) + d1
        return [e0, e1, e2, e3], e0 * e0 + e1 * e1 + e2 * e2 + e3 * e3

    nr1 = [2.0 * (r1[i] - m[i]) / a2[i] for i in range(3)]
    d1 = -_dot(nr1, r1)
    ee, ssq = resid(r1, d1)
    ssqo = ssq
    alpha = 0.01
    nit = 0
    while ssq > TINY and nit < 50:
        nit += 1
        D = np.zeros((4, 4))
        for i in range(3):
            D[i, 0] = vs[i]
            D[i, 1] = 2.0 * (r1[i] - m[i]) / a2[i]
            D[i, 2] = 2.0 * (2.0 * r1[i] - m[i]) / a2[i]
            D[i, 3] = 2.0 * p1[i] / a2[i]
        D[3, 2] = 1.0
        D[3, 3] = 1.0
        p1r1, _ = _normalize(_sub(p1, r1))
        p1m, _ = _normalize(_sub(p1, m))
        pcos = _dot(p1r1, p1m)
        dd = 1.0 - pcos ** 100 if pcos > 0.1 else 1.0
        v = [0.0] * 4
        for i in range(4):
            for j in range(4):
                v[i] -= D[i, j] * ee[j]
        D2 = np.zeros((4, 4))
        for i in range(4):
            for j in range(4):
                s = 0.0
                for k in range(4):
                    s += D[i, k] * D[j, k]
                D2[i, j] = s
        diag = [D2[i, i] for i in range(4)]
        vt = [0.0] * 4
        nit2 = 0
        while ssq >= ssqo and nit2 < 1000:
            for i in range(4):
                D2[i, i] = diag[i] * (1.0 + alpha)
            inv = np.linalg.inv(D2).tolist()
            for i in range(4):
                s = 0.0
                for j in range(4):
                    s += dd * inv[i][j] * v[j] / 16.0
                vt[i] = s
            for i in range(3):
                r1[i] += vt[i]
            d1 += vt[3]
            ssqo = ssq
            ee, ssq = resid(r1, d1)
            alpha *= 4.0
            nit2 += 1
        alpha /= 8.0
        fakt = 0.5
        nit2 = 0
        while ssq <= ssqo and nit2 < 1000:
            fakt *= 2.0
            for i in range(3):
                r1[i] += vt[i] * fakt
            d1 += vt[3] * fakt
            ssqo = ssq
            ee, ssq = resid(r1, d1)
            nit2 += 1
        for i in range(3):
            r1[i] -= vt[i] * fakt
        d1 -= vt[3] * fakt
        ee, ssq = resid(r1, d1)
        ssqo = ssq
    return tuple(r1)


def _distance_on_ellipsoid(r1, r2, m, a, vs, vs4, far_side, factor):
    """WrapEllipsoid::CalcDistanceOnEllipsoid: (surface points, length) in normalised units."""
    dr = _sub(r1, r2)
    ln = _norm(dr) / factor
    if ln < 0.001:
        return [r1, r2], ln * factor
    nseg = int(ln / 0.001)
    if nseg <= 0:
        return [], ln
    nseg = min(nseg, 499)
    n_int = nseg - 1
    imax = 0
    for i in (1, 2):
        if abs(vs[i]) > abs(vs[imax]):
            imax = i
    u = [0.0, 0.0, 0.0]
    u[imax] = 1.0
    mu = _div(-_dot(vs, m) - vs4, _dot(vs, u))
    a0 = (m[0] + mu * u[0], m[1] + mu * u[1], m[2] + mu * u[2])
    ar1, _ = _normalize(_sub(r1, a0))
    ar2, _ = _normalize(_sub(r2, a0))
    phi0 = _acos(_dot(ar1, ar2))
    dphi = -(2 * math.pi - phi0) / nseg if far_side else phi0 / nseg
    vsz, _ = _normalize(_cross(ar1, ar2))
    vsy = _cross(vsz, ar1)
    phi = (np.arange(n_int) + 1) * dphi
    cph, sph = np.cos(phi), np.sin(phi)
    R0 = np.array([ar1, vsy, vsz]).T                       # columns ar1, vsy, vsz
    # r_j = r0[j][0]·cos φ + r0[j][1]·sin φ + r0[j][2]·0, summed in that order
    r = R0[None, :, 0] * cph[:, None] + R0[None, :, 1] * sph[:, None] + R0[None, :, 2] * 0.0
    A = np.asarray(a, float)
    f1 = r / A
    f2 = (np.asarray(a0) - np.asarray(m)) / A
    aa = f1[:, 0] * f1[:, 0] + f1[:, 1] * f1[:, 1] + f1[:, 2] * f1[:, 2]
    bb = 2.0 * (f1[:, 0] * f2[0] + f1[:, 1] * f2[1] + f1[:, 2] * f2[2])
    cc = (f2[0] * f2[0] + f2[1] * f2[1] + f2[2] * f2[2]) - 1.0
    with np.errstate(all="ignore"):
        mu3 = (-bb + np.sqrt(bb * bb - 4.0 * aa * cc)) / (2.0 * aa)
    S = np.asarray(a0)[None, :] + mu3[:, None] * r
    P = np.vstack([np.asarray(r1)[None], S, np.asarray(r2)[None]])
    dv = P[1:] - P[:-1]
    seg = np.sqrt(dv[:, 0] * dv[:, 0] + dv[:, 1] * dv[:, 1] + dv[:, 2] * dv[:, 2])
    length = float(np.cumsum(seg)[-1])
    return [tuple(x) for x in P], length


def wrap_ellipsoid(p1, p2, dims, wrap_sign: int, wrap_axis: int, method: str) -> Wrap:
    """WrapEllipsoid::wrapLine: p1, p2 in the wrap frame (m), ``dims`` the radii (m)."""
    dims = tuple(float(d) for d in dims)
    factor = 3.0 / (dims[0] + dims[1] + dims[2])
    p1 = _mul(p1, factor)
    p2 = _mul(p2, factor)
    m = (0.0 * factor, 0.0 * factor, 0.0 * factor)
    a = _mul(dims, factor)
    p1e = -1.0
    p2e = -1.0
    for i in range(3):
        q1, q2 = (p1[i] - m[i]) / a[i], (p2[i] - m[i]) / a[i]
        p1e += q1 * q1
        p2e += q2 * q2
    if p1e < -0.0001 or p2e < -0.0001:
        return Wrap(INSIDE)
    p1p2 = _sub(p1, p2)
    p1m, _ = _normalize(_sub(p1, m))
    p2m, _ = _normalize(_sub(p2, m))
    ppm = _dot(p1m, p2m) - 1.0
    if abs(ppm) < 0.0001:
        return Wrap(NO_WRAP)
    f1 = tuple(p1p2[i] / a[i] for i in range(3))
    f2 = tuple((p2[i] - m[i]) / a[i] for i in range(3))
    aa = _dot(f1, f1)
    bb = 2.0 * _dot(f1, f2)
    cc = _dot(f2, f2) - 1.0
    disc = bb * bb - 4.0 * aa * cc
    if disc < 0.0 or aa == 0.0:
        return Wrap(NO_WRAP)
    l1 = (-bb + math.sqrt(disc)) / (2.0 * aa)
    l2 = (-bb - math.sqrt(disc)) / (2.0 * aa)
    if not (0.0 < l1 < 1.0) or not (0.0 < l2 < 1.0):
        return Wrap(NO_WRAP)
    r1 = _add(p2, _mul(p1p2, l1))
    r2 = _add(p2, _mul(p1p2, l2))
    r1r2 = _sub(r2, r1)
    mu, _ = _normalize(p1p2)
    mu = [abs(x) for x in mu]
    t = [_div(m[i] - r1[i], r1r2[i]) for i in range(3)]
    t_sv = [list(_add(r1, _mul(r1r2, t[i]))) for i in range(3)]
    t_c1 = [list(find_closest_point(a[0], a[1], a[2], tuple(t_sv[i]), _NAN3, dims, axis=i)) for i in range(3)]
    best = 0
    for i in (1, 2):
        if mu[i] > mu[best]:
            best = i
    c1, sv = _NAN3, _NAN3
    fan_weight = -math.inf
    if method in ("hybrid", "axial", "unassigned"):
        hybrid = method != "axial"
        if hybrid and mu[best] > MU_BLEND_MIN:
            s = 1.0
            if t[best] < 0.0 or t[best] > 1.0:
                s = 0.0
            elif t[best] < SV_BOUNDARY_BLEND:
                s = t[best] / SV_BOUNDARY_BLEND
            elif t[best] > 1.0 - SV_BOUNDARY_BLEND:
                s = (1.0 - t[best]) / SV_BOUNDARY_BLEND
            if s < 1.0:
                mu[best] = MU_BLEND_MIN + s * (mu[best] - MU_BLEND_MIN)
        if not hybrid or mu[best] > MU_BLEND_MIN:
            c1, sv = tuple(t_c1[best]), tuple(t_sv[best])
        if hybrid and mu[best] < MU_BLEND_MAX:
            mid = _add(r1, _mul(r1r2, 0.5))
            vsum, last_c1 = _fan(a, r1, r1r2, tuple(t_c1[0]), dims)
            t_c1[0] = list(last_c1)
            t_c1[0] = list(_add(mid, vsum))
            if mu[best] <= MU_BLEND_MIN:
                c1 = find_closest_point(a[0], a[1], a[2], tuple(t_c1[0]), c1, dims)
                sv = mid
                fan_weight = 1.0
            else:
                tt = (mu[best] - MU_BLEND_MIN) / (MU_BLEND_MAX - MU_BLEND_MIN)
                omt = 1.0 - tt
                t_c1[1] = list(find_closest_point(a[0], a[1], a[2], tuple(t_c1[0]), tuple(t_c1[1]), dims))
                t_c1[2] = [tt * c1[i] + omt * t_c1[1][i] for i in range(3)]
                sv = tuple(tt * sv[i] + omt * mid[i] for i in range(3))
                c1 = find_closest_point(a[0], a[1], a[2], tuple(t_c1[2]), c1, dims)
                fan_weight = omt
    else:   # midpoint
        sv = _add(r1, _mul(_sub(r2, r1), 0.5))
        c1 = find_closest_point(a[0], a[1], a[2], sv, c1, dims)
    use_c1 = True
    if method == "axial":
        use_c1 = 0.0 < t[best] < 1.0
    if use_c1:
        r1 = r2 = c1
    if wrap_sign != 0:
        dist = c1[wrap_axis] - m[wrap_axis]
        if _dsign(dist) != wrap_sign:
            orig = c1
            c1 = list(c1)
            c1[wrap_axis] = -c1[wrap_axis]
            r1 = r2 = tuple(c1)
            if abs(fan_weight - (-math.inf)) <= ROUNDOFF_ERROR:   # never true (NaN), as in OpenSim
                fan_weight = 1.0 - (mu[best] - MU_BLEND_MIN) / (MU_BLEND_MAX - MU_BLEND_MIN)
            if fan_weight > 1.0:
                fan_weight = 1.0
            if fan_weight > 0.0:
                bis = (orig[wrap_axis] + c1[wrap_axis]) / 2.0
                c1[wrap_axis] = c1[wrap_axis] + fan_weight * (bis - c1[wrap_axis])
                c1 = list(find_closest_point(a[0], a[1], a[2], tuple(c1), tuple(c1), dims))
            c1 = tuple(c1)
    p1c1 = _sub(p1, c1)
    vs, _ = _normalize(_cross(p1p2, p1c1))
    vs4 = -_dot(vs, c1)
    r1 = _tangent_point(p1e, r1, p1, m, a, vs, vs4)
    r2 = _tangent_point(p2e, r2, p2, m, a, vs, vs4)
    far_side = False
    while True:
        pts, length = _distance_on_ellipsoid(r1, r2, m, a, vs, vs4, far_side, factor)
        if wrap_sign != 0 and len(pts) > 2 and not far_side:
            w1, w2 = pts[1], pts[-2]
            r1p1, _ = _normalize(_sub(p1, r1))
            r1w1, _ = _normalize(_sub(w1, r1))
            r2p2, _ = _normalize(_sub(p2, r2))
            r2w2, _ = _normalize(_sub(w2, r2))
            if _dot(r1p1, r1w1) > 0.0 or _dot(r2p2, r2w2) > 0.0:
                far_side = True
                continue
        break
    inv = 1.0 / factor
    return Wrap(MANDATORY, tuple(x / factor for x in r1), tuple(x / factor for x in r2), length / factor,
                [tuple(x * inv for x in p) for p in pts])
