"""Wrap surfaces as OpenSim 4.6 computes them (``OpenSim/Simulation/Wrap/``), one path segment at a time.

Each ``wrap_*`` function takes the segment's end points p1, p2 expressed in the wrap object's own
frame (m; the surface's centre at the origin, a cylinder's axis along z) and returns a
:class:`Wrap`: the return code (``NO_WRAP``, ``INSIDE``, ``WRAPPED``, ``MANDATORY``), the tangent
points r1, r2 (in the wrap frame), the length over the surface and the surface points. The
arithmetic follows OpenSim's step by step — including its quirks (a sphere's far-side wrap has a
negative length; a cylinder constrained to a quadrant whose two end points both lie outside it
still wraps) — so that the lengths agree to rounding. Vectors are plain float triples: these are
scalar kernels called per frame (``model/wrapping.py``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

NO_WRAP, INSIDE, WRAPPED, MANDATORY = 0, 1, 2, 3   # WrapObject::WrapAction order (noWrap, insideRadius, wrapped, mandatoryWrap)
EPS = 2.220446049250313e-16       # SimTK::Eps
ROUNDOFF_ERROR = 2e-13            # SimmMacros.h
LINE_EPSILON = 1e-5               # WrapMath.cpp
NAN = float("nan")
_NAN3 = (NAN, NAN, NAN)


@dataclass
class Wrap:
    """The result of wrapping one segment (OpenSim's WrapResult), in the wrap object's frame."""
    code: int
    r1: tuple = (NAN, NAN, NAN)
    r2: tuple = (NAN, NAN, NAN)
    length: float = 0.0
    points: list = field(default_factory=list)


# ---------------------------------------------------------------------- vector helpers (WrapMath)
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _mul(a, s):
    return (a[0] * s, a[1] * s, a[2] * s)


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def _normalize(a):
    """WrapMath::NormalizeOrZero: (unit vector or zero, magnitude)."""
    m = _norm(a)
    if m >= EPS:
        s = 1.0 / m
        return (a[0] * s, a[1] * s, a[2] * s), m
    return (0.0, 0.0, 0.0), m


def _unit(a):
    """SimTK::UnitVec3(v): v / |v| (NaN for a zero vector, as SimTK)."""
    m = _norm(a)
    if m == 0.0:
        return (NAN, NAN, NAN)
    return (a[0] / m, a[1] / m, a[2] / m)


def _dist2(a, b):
    d = _sub(a, b)
    return _dot(d, d)


def _div(a: float, b: float) -> float:
    """a / b with C's IEEE results for b = 0 (±inf, or NaN for 0/0)."""
    if b == 0.0:
        if a == 0.0 or a != a:
            return NAN
        return math.copysign(math.inf, a) * math.copysign(1.0, b)
    return a / b


def _dsign(a):
    return 1 if a >= 0.0 else -1


def _acos(x):
    return math.acos(x) if -1.0 <= x <= 1.0 else NAN


def _asin(x):
    return math.asin(x) if -1.0 <= x <= 1.0 else NAN


def _sqrt(x):
    return math.sqrt(x) if x >= 0.0 else NAN


def _det3(r0, r1, r2):
    return (r0[0] * (r1[1] * r2[2] - r1[2] * r2[1]) - r0[1] * (r1[0] * r2[2] - r1[2] * r2[0])
            + r0[2] * (r1[0] * r2[1] - r1[1] * r2[0]))


def intersect_lines(p1, p2, p3, p4):
    """WrapMath::IntersectLines: the closest points of lines p1p2 and p3p4 and their parameters
    (pInt1, s, pInt2, t); s = t = NaN for parallel lines (the points are then left as given)."""
    vec1, mag1 = _normalize(_sub(p2, p1))
    vec2, mag2 = _normalize(_sub(p4, p3))
    cp = _cross(vec1, vec2)
    denom = _dot(cp, cp)
    if abs(denom) <= ROUNDOFF_ERROR:   # parallel: OpenSim leaves the points unset
        return _NAN3, NAN, _NAN3, NAN
    row0 = _sub(p3, p1)
    t = _det3(row0, vec1, cp) / denom
    pInt2 = _add(p3, _mul(vec2, t))
    s = _det3(row0, vec2, cp) / denom
    pInt1 = _add(p1, _mul(vec1, s))
    return pInt1, _div(s, mag1), pInt2, _div(t, mag2)


def intersect_line_seg_plane(pt1, pt2, plane, d):
    """WrapMath::IntersectLineSegPlane: the intersection point or None."""
    vec = _sub(pt2, pt1)
    dotprod = _dot(vec, plane)
    if abs(dotprod) < LINE_EPSILON:
        return None
    t = _div(-d - plane[0] * pt1[0] - plane[1] * pt1[1] - plane[2] * pt1[2], dotprod)
    if t < -LINE_EPSILON or t > 1.0 + LINE_EPSILON:
        return None
    return _add(pt1, _mul(vec, t))


def closest_point_on_line(pt, line_pt, line):
    """WrapMath::GetClosestPointOnLineToPoint: (closest point, t). (Inlined: the operations of
    ``_normalize``, ``_dot``, ``_mul`` and ``_add`` in their order — a hot path of the cylinder.)"""
    ax, ay, az = pt[0] - line_pt[0], pt[1] - line_pt[1], pt[2] - line_pt[2]
    mag = math.sqrt(ax * ax + ay * ay + az * az)
    if mag >= EPS:
        s = 1.0 / mag
        ax, ay, az = ax * s, ay * s, az * s
    else:
        ax = ay = az = 0.0
    bx, by, bz = line
    mag2 = math.sqrt(bx * bx + by * by + bz * bz)
    if mag2 >= EPS:
        s = 1.0 / mag2
        bx, by, bz = bx * s, by * s, bz * s
    else:
        bx = by = bz = 0.0
    t = (ax * bx + ay * by + az * bz) * mag
    return (line_pt[0] + bx * t, line_pt[1] + by * t, line_pt[2] + bz * t), _div(t, mag2)


def dist2_point_to_line(point, line_pt, line):
    """WrapMath::CalcDistanceSquaredPointToLine."""
    p = _sub(line_pt, point)
    n = _mul(line, 1.0 / _norm(line))
    q = _sub(p, _mul(n, _dot(p, n)))
    return _dot(q, q)


# ---------------------------------------------------------------------- cylinder
_P0, _DN = (0.0, 0.0, -1.0), (0.0, 0.0, 1.0)
_MAX_ITER = 100
_TANGENCY = 0.1 * math.pi / 180.0


def wrap_cylinder(p1, p2, radius: float, length: float, wrap_sign: int, wrap_axis: int,
                  single_wrap: bool, display: bool = False) -> Wrap:
    """WrapCylinder::wrapLine (``display``: as with the visualizer on, many surface points)."""
    r_sq = radius * radius
    if dist2_point_to_line(p1, _P0, _DN) < r_sq or dist2_point_to_line(p2, _P0, _DN) < r_sq:
        return Wrap(INSIDE)
    constrained = wrap_sign != 0
    far_side = long_wrap = False
    code = WRAPPED
    near12, t12, near00, _ = intersect_lines(p1, p2, (0.0, 0.0, -0.5 * length), (0.0, 0.0, 0.5 * length))
    hit = _dist2(near12, near00) < r_sq and 0.0 < t12 < 1.0
    if not constrained:
        if hit:
            code = MANDATORY
        else:
            return Wrap(NO_WRAP)
    p11, _ = closest_point_on_line(p1, _P0, _DN)
    p22, _ = closest_point_on_line(p2, _P0, _DN)

    def tangents(p, pc):
        vv, pdist = _normalize(_sub(p, pc))
        sin_t = _div(radius, pdist)
        dist = radius * sin_t
        pp = _add(pc, _mul(vv, dist))
        dist = _sqrt(r_sq - dist * dist)
        uu = _cross(_DN, vv)
        return _add(pp, _mul(uu, dist)), _sub(pp, _mul(uu, dist)), pdist

    r1a, r1b, p11_dist = tangents(p1, p11)
    r2a, r2b, p22_dist = tangents(p2, p22)
    if constrained:
        ax, sg = wrap_axis, wrap_sign
        if _dsign(p1[ax]) == sg or _dsign(p2[ax]) == sg:
            if hit:
                code = MANDATORY
            elif _dsign(p1[ax]) != _dsign(p2[ax]) and _dsign(near12[ax]) != sg:
                code = WRAPPED
            else:
                return Wrap(NO_WRAP)
        r1am, r1bm = _sub(r1a, p11), _sub(r1b, p11)
        r2am, r2bm = _sub(r2a, p22), _sub(r2b, p22)
        alpha = _acos(_dot(r1am, r2bm) / (_norm(r1am) * _norm(r2bm)))
        beta = _acos(_dot(r1bm, r2am) / (_norm(r1bm) * _norm(r2am)))
        s1a, s1b = _dsign(r1a[ax]) == sg, _dsign(r1b[ax]) == sg
        if s1a and s1b:
            if _dsign(r2a[ax]) == sg:
                r1, r2, far_side = r1b, r2a, not (alpha > beta)
            else:
                r1, r2, far_side = r1a, r2b, alpha > beta
        elif s1a:
            r1, r2, far_side = r1a, r2b, alpha > beta
        elif s1b:
            r1, r2, far_side = r1b, r2a, not (alpha > beta)
        else:
            if _dsign(r2a[ax]) == sg:
                r1, r2, far_side = r1b, r2a, not (alpha > beta)
            elif _dsign(r2b[ax]) == sg:
                r1, r2, far_side = r1a, r2b, alpha > beta
            elif alpha > beta:
                r1, r2, far_side = r1a, r2b, True
            else:
                r1, r2, far_side = r1b, r2a, True
        sum_musc = _add(_sub(r1, p1), _sub(r2, p2))
        sum_r = _add(_sub(r1, p11), _sub(r2, p22))
        if _dot(sum_r, sum_musc) < 0.0:
            long_wrap = True
    else:
        r1am, _ = _normalize(_sub(r1a, p11))
        r1bm, _ = _normalize(_sub(r1b, p11))
        r2am, _ = _normalize(_sub(r2a, p22))
        r2bm, _ = _normalize(_sub(r2b, p22))
        d1, d2, d3, d4 = _dot(r1am, r2am), _dot(r1am, r2bm), _dot(r1bm, r2am), _dot(r1bm, r2bm)
        if d1 > d2 and d1 > d3 and d1 > d4:
            r1, r2 = r1a, r2a
        elif d2 > d3 and d2 > d4:
            r1, r2 = r1a, r2b
        elif d3 > d4:
            r1, r2 = r1b, r2a
        else:
            r1, r2 = r1b, r2b
    # the plane through p1, p2 and the apex, to slide the tangent points along the axis
    t = _div(p11_dist, p11_dist + p22_dist)
    mpt = _add(p1, _mul(_sub(p2, p1), t))
    axispt, _ = closest_point_on_line(mpt, _P0, _DN)
    l1, _ = _normalize(_sub(p1, axispt))
    l2, _ = _normalize(_sub(p2, axispt))
    pn, _ = _normalize(_unit(_cross(l1, l2)))
    vert1, _ = _normalize(_cross(_DN, pn))
    vert2, _ = _normalize(_cross(pn, _DN))
    apex1 = _add(axispt, _mul(vert1, radius))
    apex2 = _add(axispt, _mul(vert2, radius))
    dist1, dist2 = _dist2(mpt, apex1), _dist2(mpt, apex2)
    if far_side:
        apex = apex2 if dist1 < dist2 else apex1
    else:
        apex = apex1 if dist1 < dist2 else apex2
    uu, _ = _normalize(_sub(p1, apex))
    vv, _ = _normalize(_sub(p2, apex))
    pn = _unit(_cross(uu, vv))
    d = -p1[0] * pn[0] - p1[1] * pn[1] - p1[2] * pn[2]
    r1p = intersect_line_seg_plane(_sub(r1, _mul(_DN, 10.0)), _add(r1, _mul(_DN, 10.0)), pn, d)
    r2p = intersect_line_seg_plane(_sub(r2, _mul(_DN, 10.0)), _add(r2, _mul(_DN, 10.0)), pn, d)
    if r1p is not None:
        c, _ = closest_point_on_line(r1p, p11, p22)
        if _dist2(c, p22) < _dist2(p11, p22):
            r1 = r1p
    if r2p is not None:
        c, _ = closest_point_on_line(r2p, p11, p22)
        if _dist2(c, p11) < _dist2(p22, p11):
            r2 = r2p
    half = length / 2.0
    if (r1[2] < -half or r1[2] > half) and (r2[2] < -half or r2[2] > half):
        return Wrap(NO_WRAP)
    r1, r2, wlen, pts = _spiral(p1, p2, r1, r2, radius, long_wrap, single_wrap, display)
    return Wrap(code, r1, r2, wlen, pts)


def _rot_z(v, ang):
    c, s = math.cos(ang), math.sin(ang)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


def _spiral(p1, p2, r1, r2, radius, far_side, single_wrap, display):
    """WrapCylinder::_make_spiral_path: the helix from r1 to r2; with several wrap objects on the
    path (or the visualizer on) the tangent points slide along the axis until the lines from p1
    and p2 meet the helix within 0.1° (up to 100 restarts)."""
    sense = -1.0 if far_side else 1.0
    iterations = 0
    while True:
        r1a, _ = closest_point_on_line(r1, _P0, _DN)
        r2a, _ = closest_point_on_line(r2, _P0, _DN)
        axial = _dot(_sub(r2a, r1a), _DN)
        uu, vv = _sub(r1, r1a), _sub(r2, r2a)
        theta = math.atan2(_dot(_cross(uu, vv), _DN), _dot(uu, vv))
        if far_side:
            theta = 2.0 * math.pi - theta
        x, y = radius * theta, axial
        wlen = math.sqrt(x * x + y * y)

        def point(t, r1=r1, theta=theta, axial=axial):
            q = _rot_z(r1, sense * t * theta)
            return (q[0], q[1], q[2] + t * axial)
        # (OpenSim's lambda captures r1 by reference: after r1 is adjusted, the r2 check below
        # rotates the adjusted r1 with the old angle and pitch)

        if not display and single_wrap:
            return r1, r2, wlen, [point(0.0), point(1.0)]
        n = int(wlen / 0.002)
        n = max(n, 1)
        pts = []
        restart = False
        for i in range(n):
            t = i / n
            w = point(t)
            if i == 1 and iterations < _MAX_ITER and not single_wrap:
                r1n, adj1 = _adjust_tangent(p1, r1, w)
                r2n, adj2 = _adjust_tangent(p2, r2, point(1.0 - t, r1=r1n))
                if adj1 or adj2:
                    r1, r2 = r1n, r2n
                    iterations += 1
                    restart = True
                    break
            pts.append(w)
        if not restart:
            return r1, r2, wlen, pts


def _adjust_tangent(pt1, r1, w1):
    """WrapCylinder::_adjust_tangent_point. (The two angles inlined: ``_normalize`` and the dot
    product with the axis (0, 0, 1) in their order of operations.)"""
    ax, ay, az = r1[0] - pt1[0], r1[1] - pt1[1], r1[2] - pt1[2]
    m = math.sqrt(ax * ax + ay * ay + az * az)
    if m >= EPS:
        s = 1.0 / m
        ax, ay, az = ax * s, ay * s, az * s
    else:
        ax = ay = az = 0.0
    bx, by, bz = w1[0] - r1[0], w1[1] - r1[1], w1[2] - r1[2]
    m = math.sqrt(bx * bx + by * by + bz * bz)
    if m >= EPS:
        s = 1.0 / m
        bx, by, bz = bx * s, by * s, bz * s
    else:
        bx = by = bz = 0.0
    alpha = _acos(ax * 0.0 + ay * 0.0 + az * 1.0)
    omega = _acos(bx * 0.0 + by * 0.0 + bz * 1.0)
    if abs(alpha - omega) > _TANGENCY:
        p1a, _ = closest_point_on_line(pt1, r1, _DN)
        w1a, _ = closest_point_on_line(w1, r1, _DN)
        _, _, inter, _ = intersect_lines(pt1, w1, p1a, w1a)
        return _add(r1, _mul(_sub(inter, r1), 1.5)), True
    return r1, False


# ---------------------------------------------------------------------- sphere
def wrap_sphere(p1, p2, radius: float, wrap_sign: int, wrap_axis: int, previous=None) -> Wrap:
    """WrapSphere::wrapLine. ``previous`` is the (r1, r2) OpenSim keeps from the last wrap, used
    only when p1, p2 and the centre are collinear."""
    origin = (0.0, 0.0, 0.0)
    p1m, p2m = p1, p2
    ri = _sub(p1, p2)
    mp = _mul(p2, -1.0)
    if _norm(p1m) < radius or _norm(p2m) < radius:
        return Wrap(INSIDE)
    a = _dot(ri, ri)
    b = -2.0 * _dot(mp, ri)
    c = _dot(mp, mp) - radius * radius
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return Wrap(NO_WRAP)
    l1 = _div(-b + math.sqrt(disc), 2.0 * a)
    l2 = _div(-b - math.sqrt(disc), 2.0 * a)
    if not (0.0 < l1 < 1.0) or not (0.0 < l2 < 1.0):
        return Wrap(NO_WRAP)
    if l1 < l2:
        return Wrap(NO_WRAP)
    code = WRAPPED
    far_side = False
    p1p2, _ = _normalize(_sub(p1, p2))
    np2, _ = _normalize(p2m)
    hp2 = _cross(p1p2, np2)
    r1, r2 = previous if previous is not None else ((NAN, NAN, NAN), (NAN, NAN, NAN))
    if _norm(hp2) >= 0.00001:
        n, _ = _normalize(hp2)

        def tangents(p, pm):
            y, _ = _normalize(_sub(origin, p))
            z = _cross(n, y)
            a1 = _asin(radius / _norm(pm))
            k = _norm(pm) * math.cos(a1)
            ca, sa = math.cos(a1), math.sin(a1)
            ra = _add(p, _mul(_sub(_mul(y, ca), _mul(z, sa)), k))
            rb = _add(p, _mul(_add(_mul(y, ca), _mul(z, sa)), k))
            return ra, rb

        r1a, r1b = tangents(p1, p1m)
        r2a, r2b = tangents(p2, p2m)
        r1am, _ = _normalize(r1a)
        r1bm, _ = _normalize(r1b)
        r2am, _ = _normalize(r2a)
        r2bm, _ = _normalize(r2b)
        j1, j2, j3, j4 = _dot(r1am, r2am), _dot(r1am, r2bm), _dot(r1bm, r2am), _dot(r1bm, r2bm)
        if j1 > j2 and j1 > j3 and j1 > j4:
            r1, r2, r11, r22 = r1a, r2a, r1b, r2b
        elif j2 > j3 and j2 > j4:
            r1, r2, r11, r22 = r1a, r2b, r1b, r2a
        elif j3 > j4:
            r1, r2, r11, r22 = r1b, r2a, r1a, r2b
        else:
            r1, r2, r11, r22 = r1b, r2b, r1a, r2a
        if wrap_sign != 0:
            ax, sg = wrap_axis, wrap_sign
            if _dsign(p1[ax]) == sg or _dsign(p2[ax]) == sg:
                mm, tt = closest_point_on_line(origin, p1, p1p2)
                tt = -tt
                if _dist2(origin, mm) < radius * radius and 0.0 < tt < 1.0:
                    code = MANDATORY
                elif _dsign(p1[ax]) != _dsign(p2[ax]) and _dsign(mm[ax]) != sg:
                    code = WRAPPED
                else:
                    return Wrap(NO_WRAP)
            if _dsign(p1[ax]) != sg or _dsign(p2[ax]) != sg:
                wrapaxis = tuple(float(sg) if i == ax else 0.0 for i in range(3))
                sm, _ = _normalize(_add(_sub(origin, p1), _sub(origin, p2)))
                if _dot(r1am, sm) > _dot(r1bm, sm):
                    r1, r11 = r1a, r1b
                else:
                    r1, r11 = r1b, r1a
                if _dot(r2am, sm) > _dot(r2bm, sm):
                    r2, r22 = r2a, r2b
                else:
                    r2, r22 = r2b, r2a
                sm, _ = _normalize(_add(_sub(r1, p1), _sub(r2, p2)))
                if _dot(sm, wrapaxis) < 0.0:
                    r1, r2 = r11, r22
                sum_musc = _add(_sub(r1, p1), _sub(r2, p2))
                sum_r = _add(r1, r2)
                if _dot(sum_r, sum_musc) < 0.0:
                    far_side = True
    r1n, _ = _normalize(r1)
    r2n, _ = _normalize(r2)
    angle = _acos(_dot(r1n, r2n))
    if far_side:
        angle = -(2 * math.pi - angle)
    wlen = radius * angle
    return Wrap(code, r1, r2, wlen, [r1, r2])
