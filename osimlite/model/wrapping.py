"""Paths over wrap objects: OpenSim 4.6's ``GeometryPath::applyWrapObjects``, frame by frame.

For each frame the path's active points are taken in order; each PathWrap (in PathWrapSet order)
removes its previous wrap points, then tries every segment in its ``range`` (between the first and
last active points of that range, skipping a segment between two wrap points of one object): the
first *mandatory* wrap is taken, otherwise the *wrapped* segment that lengthens the path least;
the two tangent points are inserted. With two or more PathWraps this is repeated (up to 8 times)
until the length changes by less than 0.5 mm, and when the first object did not wrap and the
second found a point inside it the two are swapped after the first pass. The length sums the
straight segments and, between the two points of one wrap object, the length over its surface.

Moment arms follow ``GeometryPath::produceForces``: the tangent points are points fixed on the
wrap object's body, forces act along straight segments between points of different bodies.
"""
from __future__ import annotations

import math

import numpy as np

from .kinematics import rotation_xyz
from .wrap import INSIDE, MANDATORY, NO_WRAP, WRAPPED, wrap_cylinder, wrap_sphere

SUPPORTED = ("WrapCylinder", "WrapSphere", "WrapEllipsoid", "WrapTorus")
_QUADRANTS = {"-x": (0, -1), "x": (0, 1), "+x": (0, 1), "-y": (1, -1), "y": (1, 1), "+y": (1, 1),
              "-z": (2, -1), "z": (2, 1), "+z": (2, 1)}


def quadrant(text: str) -> tuple[int, int] | None:
    """(wrap axis, wrap sign) of a quadrant string as WrapObject::extendFinalizeFromProperties reads
    it ((0, 0) for all); None if OpenSim refuses it."""
    t = text.strip()
    if t in ("all", "ALL", "All", "Unassigned", ""):
        return (0, 0)
    k = t.lower() if t[-1:] in "XYZ" else t
    return _QUADRANTS.get(k)


class _CompiledWrap:
    """One PathWrap with its wrap object placed in its base body: R, p give the wrap frame in the
    body (x_body = R·x_wrap + p)."""

    def __init__(self, pw, wo, kin, nb):
        from .kinematics import GROUND
        self.pw, self.wo = pw, wo
        b, Rf, pf = kin.frame_in_base(wo.frame)
        self.body = nb if b == GROUND else b
        self.R = Rf @ rotation_xyz(np.asarray(wo.rotation, float))
        self.p = pf + Rf @ np.asarray(wo.translation, float)
        self.axis, self.sign = quadrant(wo.quadrant) or (0, 0)
        self.active = wo.active
        self.kind = wo.kind
        self.params = wo.params
        self.method = pw.method

    def wrap(self, p1, p2, single: bool):
        """The wrap of the segment p1 → p2 (in the wrap frame)."""
        if self.kind == "WrapCylinder":
            return wrap_cylinder(p1, p2, self.params.get("radius", 1.0), self.params.get("length", 1.0), self.sign,
                                 self.axis, single)
        if self.kind == "WrapSphere":
            return wrap_sphere(p1, p2, self.params.get("radius", 0.05), self.sign, self.axis)
        if self.kind == "WrapTorus":
            from .wrap_torus import wrap_torus
            return wrap_torus(p1, p2, self.params.get("inner_radius", 0.01), self.params.get("outer_radius", 0.05),
                              self.sign, self.axis, single)
        from .wrap_ellipsoid import wrap_ellipsoid
        return wrap_ellipsoid(p1, p2, self.params.get("dimensions", (-1.0, -1.0, -1.0)), self.sign, self.axis, self.method)


class _Item:
    """A point of the current path: a path point (``point`` its index) or a wrap point (``wrap``
    its PathWrap index, ``which`` 1 or 2, ``wlen`` the surface length ending at it). ``x`` is its
    ground position, ``xs`` the one OpenSim uses for lengths and directions (see :func:`wrap_path`)."""
    __slots__ = ("body", "x", "xs", "point", "wrap", "which", "wlen")

    def __init__(self, body, x, point=-1, wrap=-1, which=0, wlen=0.0):
        self.body, self.x, self.point, self.wrap, self.which, self.wlen = body, x, point, wrap, which, wlen
        self.xs = x


def _length(items, gx=None) -> float:
    """GeometryPath::calcLengthAfterPathComputation (positions ``gx(item)``, default ``item.xs``)."""
    L = 0.0
    for a, b in zip(items, items[1:]):
        if a.wrap >= 0 and b.wrap >= 0 and a.wrap == b.wrap:
            L += b.wlen
        else:
            pa, pb = (a.xs, b.xs) if gx is None else (gx(a), gx(b))
            d = (pa[0] - pb[0], pa[1] - pb[1], pa[2] - pb[2])
            L += math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    return L


def _dist(a, b) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


def wrap_path(items: list, all_points_active: list[bool], n_pathpoints: int, wraps: list[_CompiledWrap],
              Rg: np.ndarray, pg: np.ndarray, point_slot: dict) -> list:
    """The current path (GeometryPath::applyWrapObjects) of one frame. ``items`` are the active
    path points in order; ``all_points_active[k]`` whether PathPointSet point k is active;
    ``point_slot[k]`` the global index of PathPointSet point k; Rg, pg the base bodies' poses in
    ground (ground last).

    OpenSim 4.6 caches each point's location in ground (``Point::getLocationInGround``, a
    Position-stage cache variable) the first time it is asked for in a pose, and moving a wrap point
    (``PathWrapPoint::setLocation``) does not invalidate it: with several wrap objects, the passes
    after the first measure straight segments — and the moment arm's force directions — from where
    each wrap point was when first measured. The wrap computations themselves use the current
    locations. Reproduced here: each returned item's ``xs`` is that first-measured position."""
    nw = len(wraps)
    if nw < 1:
        return items
    single = nw == 1
    order = list(range(nw))
    result = [NO_WRAP] * nw
    max_it = 1 if nw < 2 else 8
    last = math.inf
    # ground -> wrap frame of each wrap object, this frame
    to_wrap = []
    for w in wraps:
        R_GW = Rg[w.body] @ w.R
        o_GW = pg[w.body] + Rg[w.body] @ w.p
        to_wrap.append((R_GW, o_GW))

    def in_wrap(k, x):
        R, o = to_wrap[k]
        v = R.T @ (np.asarray(x) - o)
        return (float(v[0]), float(v[1]), float(v[2]))

    def to_ground(k, r):
        R, o = to_wrap[k]
        v = R @ np.asarray(r) + o
        return (float(v[0]), float(v[1]), float(v[2]))

    seen: dict = {}

    def gx(it):
        if it.wrap < 0:
            return it.x
        return seen.setdefault((it.wrap, it.which), it.x)

    for kk in range(max_it):
        for i in range(nw):
            result[i] = NO_WRAP
            k = order[i]
            w = wraps[k]
            items = [it for it in items if it.wrap != k]
            if not w.active:
                continue
            r0, r1 = w.pw.range
            start_k = r0 - 1 if r0 >= 1 else 0
            end_k = r1 - 1 if r1 >= 1 else n_pathpoints - 1
            jf = next((j for j in range(start_k, end_k + 1) if j < n_pathpoints and all_points_active[j]), None)
            jr = next((j for j in range(end_k, start_k - 1, -1) if 0 <= j < n_pathpoints and all_points_active[j]),
                      None)
            if jf is None or jr is None:
                return items
            gs, ge = point_slot[jf], point_slot[jr]
            start = end = -1
            for j, it in enumerate(items):
                if it.point == gs:
                    start = j
                if it.point == ge:
                    end = j
            if start < 0 or end < 0:
                return items
            best, best_at, min_change = None, -1, math.inf
            for a in range(start, end):
                A, B = items[a], items[a + 1]
                if A.wrap >= 0 and B.wrap >= 0 and A.wrap == B.wrap:
                    continue
                res = w.wrap(in_wrap(k, A.x), in_wrap(k, B.x), single)
                result[i] = res.code
                if res.code == MANDATORY:
                    best, best_at = res, a + 1
                    break
                if res.code == WRAPPED:
                    g1, g2 = to_ground(k, res.r1), to_ground(k, res.r2)
                    xa, xb = gx(A), gx(B)
                    change = _dist(xa, g1) + res.length + _dist(xb, g2) - _dist(xa, xb)
                    if change < min_change:
                        best, best_at, min_change = res, a + 1, change
            if best is not None and best.points:
                items.insert(best_at, _Item(w.body, to_ground(k, best.r1), wrap=k, which=1))
                items.insert(best_at + 1, _Item(w.body, to_ground(k, best.r2), wrap=k, which=2, wlen=best.length))
        length = _length(items, gx)
        if abs(length - last) < 0.0005:
            break
        last = length
        if kk == 0 and nw > 1 and result[0] == NO_WRAP and result[1] == INSIDE:
            order[0], order[1] = 1, 0
            items = [it for it in items if it.wrap != 0]
    for it in items:
        it.xs = gx(it)
    return items


__all__ = ["SUPPORTED", "quadrant", "wrap_path", "INSIDE", "MANDATORY", "NO_WRAP", "WRAPPED"]
