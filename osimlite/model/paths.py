"""Muscle and ligament paths (OpenSim's GeometryPath): lengths and moment arms over many frames.

A path is the polyline through its *active* path points, in PathPointSet order, with the
wrapping points of its PathWraps inserted (``model/wrap.py``). OpenSim 4.6's rules, as its source
computes them (``GeometryPath::computePath``, ``ConditionalPathPoint::isActive``,
``MovingPathPoint::getLocation``, ``GeometryPath::produceForces``, ``MomentArmSolver``):

* a PathPoint is fixed in its frame;
* a ConditionalPathPoint is active when its coordinate's value q satisfies
  range_min − 1e-5 ≤ q ≤ range_max + 1e-5 (a point with no coordinate is never active);
* a MovingPathPoint's location in its frame is (f_x(q_x), f_y(q_y), f_z(q_z)) with each q clamped
  to its coordinate's range (a component without a coordinate is f(0));
* length = Σ |x_{k+1} − x_k| over consecutive points of the current path (ground positions), m.

Moment arm (``computeMomentArm``): a unit tension is applied along the path, as point forces
between consecutive points on *different* bodies (a segment between two points on one body applies
no force, whatever its points do), plus, for a MovingPathPoint of such a segment, the generalized
force (R_GB·∂loc/∂q)·f on its x coordinate (∂loc/∂q at the unclamped value); the resulting
generalized forces g (= −∂L/∂q inside the ranges) are combined with the constraint coupling vector
C_i (the speeds after lighting u_i = 1 and projecting onto the velocity constraints, divided by
the new u_i) as r_i = C_i · g. For a model without constraints r_i = −∂L/∂q_i. With an enforced
CoordinateCouplerConstraint q_d = s·f(q_a): r_a = −(∂L/∂q_a + s f'(q_a) ∂L/∂q_d) (the total
derivative along the constraint) and r_d = −(∂L/∂q_d + ∂L/∂q_a / (s f'(q_a))).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelError

# Point kinds, as OpenSim 4.6 registers them (old names are aliases it renames on load)
POINT_KINDS = {"PathPoint": "PathPoint", "MusclePoint": "PathPoint",
               "ConditionalPathPoint": "ConditionalPathPoint", "MuscleViaPoint": "ConditionalPathPoint",
               "MovingPathPoint": "MovingPathPoint", "MovingMusclePoint": "MovingPathPoint"}
CONDITIONAL_TOL = 1e-5   # ConditionalPathPoint::isActive widens the range by this (rad or m)


@dataclass
class PathPoint:
    """One point of a path. ``frame`` is a frame path, ``location`` (m) is expressed in it.

    ``kind`` is 'PathPoint', 'ConditionalPathPoint' or 'MovingPathPoint'. A ConditionalPathPoint
    has ``coordinate`` (index into ``model.coordinates``, None if unconnected: never active) and
    ``range`` (rad or m). A MovingPathPoint has ``functions`` (f_x, f_y, f_z; None = Constant 0)
    and ``coordinates`` (an index per component, None = evaluated at 0); ``location`` is unused."""
    name: str
    kind: str
    frame: str
    location: np.ndarray
    coordinate: int | None = None
    range: tuple[float, float] | None = None
    functions: tuple = (None, None, None)
    coordinates: tuple = (None, None, None)
    line: int | None = None


@dataclass
class PathWrap:
    """A PathWrap: the wrap object named ``wrap_object``, ``method`` ('hybrid', 'midpoint',
    'axial'), ``range`` (1-based first and last path point considered; -1 = the path's end)."""
    wrap_object: str
    method: str = "hybrid"
    range: tuple[int, int] = (-1, -1)
    line: int | None = None


@dataclass
class WrapObject:
    """A wrap surface fixed in ``frame`` (a body or ground path): pose ``translation`` (m) and
    ``rotation`` (body-fixed XYZ, rad) in that frame; ``kind`` its class ('WrapCylinder', ...);
    ``quadrant`` as written ('all', '+x', '-y', ...); ``params`` the shape's numbers (m):
    radius, length, dimensions (ellipsoid radii), inner_radius, outer_radius."""
    name: str
    kind: str
    frame: str
    translation: np.ndarray
    rotation: np.ndarray
    active: bool = True
    quadrant: str = "all"
    params: dict = field(default_factory=dict)
    line: int | None = None


@dataclass
class GeometryPath:
    """The path of one path-carrying force: ``name`` and ``kind`` (XML class, e.g.
    'Thelen2003Muscle', 'Ligament') are the force's; ``line`` its line in the file.
    ``unsupported`` lists why osimlite cannot evaluate it (asking for its length then raises).
    ``in_forceset`` is False for a force held elsewhere (a ``<components>`` list): OpenSim's
    ForceSet, and so its MuscleAnalysis, does not have it."""
    name: str
    kind: str
    line: int | None
    points: list[PathPoint]
    wraps: list[PathWrap] = field(default_factory=list)
    unsupported: list[str] = field(default_factory=list)
    in_forceset: bool = True
    function: "FunctionPath | None" = None


@dataclass
class FunctionPath:
    """A FunctionBasedPath (OpenSim 4.5+): length = ``length(q[coordinates])`` (m); moment arms
    ``moment_arms[i](q[coordinates])`` when given, else −∂length/∂q_i, for the listed coordinates
    only (0 for every other one; OpenSim couples nothing: ``FunctionBasedPath::computeMomentArm``)."""
    coordinates: list[int]
    length: object
    moment_arms: list = field(default_factory=list)

    def evaluate(self, Q: np.ndarray, nc: int):
        """(L (T,), MA (T, nc)) at poses Q (T, nc)."""
        X = Q[:, self.coordinates]
        L = np.asarray(self.length.value_n(X), float).reshape(len(Q))
        MA = np.zeros((len(Q), nc))
        if self.moment_arms:
            for i, f in zip(self.coordinates, self.moment_arms):
                MA[:, i] = np.asarray(f.value_n(X), float).reshape(len(Q))
        else:
            g = np.asarray(self.length.gradient_n(X), float).reshape(len(Q), len(self.coordinates))
            for k, i in enumerate(self.coordinates):
                MA[:, i] = -g[:, k]
        return L, MA


@dataclass
class PathData:
    """What the reader gives a model: its paths (ForceSet order), wrap objects by name, and the
    enforced ConstantDistanceConstraints (name, frame1, location1, frame2, location2; locations in
    the sockets' frames) that the moment arms' coupling needs."""
    paths: list[GeometryPath]
    wrap_objects: dict[str, WrapObject] = field(default_factory=dict)
    distance_constraints: list = field(default_factory=list)


def _as2d(Q, nc: int) -> tuple[np.ndarray, bool]:
    Q = np.asarray(Q, dtype=float)
    single = Q.ndim == 1
    Q2 = Q[None, :] if single else Q
    if Q2.ndim != 2 or Q2.shape[1] != nc:
        raise ModelError(f"coordinates must have shape (n_coords,) or (T, n_coords) with n_coords = {nc}, "
                         f"got {Q.shape}")
    return Q2, single


class PathSet:
    """The compiled paths of a model: every point as (base body, offset) and the paths as a
    padded (n_paths, K) table of point slots, so that one set of array operations evaluates all
    paths at all frames. Built by :meth:`osimlite.Model.path_lengths` & co.; rebuilt when the
    model's kinematics are."""

    def __init__(self, model, kin):
        from .kinematics import GROUND
        self.model, self.kin = model, kin
        self.paths = list(model.paths)
        nb = kin.nb
        self.nc = nc = model.n_coordinates
        pts, slots = [], []
        for gp in self.paths:
            row = []
            for pt in gp.points:
                row.append(len(pts))
                pts.append(pt)
            slots.append(row)
        self.points = pts
        n = len(pts)
        self.body = np.full(n, nb, dtype=int)            # nb = ground
        self.R_off = np.tile(np.eye(3), (n, 1, 1))       # frame in base body
        self.p_off = np.zeros((n, 3))
        self.offset = np.zeros((n, 3))                   # fixed points: location in base body
        self.bad: dict[int, str] = {}
        for i, pt in enumerate(pts):
            try:
                b, R, p = kin.frame_in_base(pt.frame)
            except (ModelError, KeyError) as exc:
                self.bad[i] = f"path point {pt.name!r}: frame {pt.frame!r}: {exc}"
                continue
            self.body[i] = nb if b == GROUND else b
            self.R_off[i], self.p_off[i] = R, p
            self.offset[i] = p + R @ np.asarray(pt.location, float)
        K = max([len(r) for r in slots] + [1])
        self.K = K
        self.slot = np.zeros((len(self.paths), K), dtype=int)
        self.slot_used = np.zeros((len(self.paths), K), dtype=bool)
        for j, row in enumerate(slots):
            self.slot[j, :len(row)] = row
            self.slot_used[j, :len(row)] = True
        self.cond = [i for i, pt in enumerate(pts) if pt.kind == "ConditionalPathPoint"]
        self.cond_coord = np.array([-1 if pts[i].coordinate is None else pts[i].coordinate for i in self.cond], int)
        self.cond_lo = np.array([pts[i].range[0] for i in self.cond], float) - CONDITIONAL_TOL
        self.cond_hi = np.array([pts[i].range[1] for i in self.cond], float) + CONDITIONAL_TOL
        self.moving = [i for i, pt in enumerate(pts) if pt.kind == "MovingPathPoint"]
        rng = np.array([c.range for c in model.coordinates], float).reshape(-1, 2)
        self.coord_lo, self.coord_hi = rng[:, 0], rng[:, 1]
        # the body-coordinate mask of each slot's body (ground moves with nothing)
        mask = np.zeros((nb + 1, nc))
        mask[:nb] = kin.body_coord_mask
        self.slot_mask = mask[self.body[self.slot]]      # (n_paths, K, nc)
        self.slot_body = self.body[self.slot]
        self.mask = mask
        self.moving_pos = {i: m for m, i in enumerate(self.moving)}
        self._compile_wraps(model, kin, nb)
        # joints whose OpenSim speeds u are not q̇ (Simbody's Ball, Free, Ellipsoid mobilizers: the
        # angular velocity w_FM in F); the moment arm is taken along u (MomentArmSolver)
        cidx = {}
        for i, c in enumerate(model.coordinates):
            cidx.setdefault((c.joint, c.name), i)
        self.u_joints = []
        for j in model.joints:
            if j.kind == "ScapulothoracicJoint" and len(j.coordinates) == 4:
                cs = [cidx.get((j.name, n)) for n in j.coordinates]
                if None not in cs:
                    from .joints import mobility_for
                    self.u_joints.append(("scapulothoracic", j.parent_frame, j.child_frame, cs, mobility_for(j)))
                continue
            if j.kind in ("BallJoint", "FreeJoint", "EllipsoidJoint") and len(j.coordinates) >= 3:
                cs = [cidx.get((j.name, n)) for n in j.coordinates[:3]]
                if None not in cs:
                    radii = None if j.kind != "EllipsoidJoint" or j.radii is None else np.asarray(j.radii, float)
                    self.u_joints.append(("rotation", j.parent_frame, j.child_frame, cs, radii))

    def _compile_wraps(self, model, kin, nb) -> None:
        """Per path, its PathWraps placed on their bodies; ``wrapped`` lists the paths that have an
        active wrap object (evaluated frame by frame), ``wrap_bad`` why a path's wraps cannot be."""
        from .wrapping import SUPPORTED, _CompiledWrap, quadrant
        self.wraps: dict[int, list] = {}
        self.wrap_bad: dict[int, list[str]] = {}
        wos = model.wrap_objects
        for j, gp in enumerate(self.paths):
            if not gp.wraps:
                continue
            cw, bad = [], []
            for pw in gp.wraps:
                wo = wos.get(pw.wrap_object)
                if wo is None:
                    continue   # recorded by the reader in gp.unsupported
                if pw.method not in ("hybrid", "midpoint", "axial", "unassigned"):
                    bad.append(f"PathWrap at line {pw.line}: method {pw.method!r} is not hybrid, midpoint or axial")
                if quadrant(wo.quadrant) is None:
                    bad.append(f"wrap object {wo.name!r}: quadrant {wo.quadrant!r} is not one OpenSim reads")
                if wo.active and wo.kind not in SUPPORTED:
                    bad.append(f"wrap object {wo.name!r} is a {wo.kind}, which osimlite does not evaluate "
                               f"(supported: {', '.join(SUPPORTED)})")
                if wo.kind == "WrapTorus":
                    a, b = wo.params.get("inner_radius", 0.01), wo.params.get("outer_radius", 0.05)
                    if not 0.0 < a < b:
                        bad.append(f"WrapTorus {wo.name!r} (line {wo.line}): expected 0 < inner_radius < outer_radius, "
                                   f"got {a} and {b} (OpenSim refuses the model)")
                try:
                    cw.append(_CompiledWrap(pw, wo, kin, nb))
                except (ModelError, KeyError) as exc:
                    bad.append(f"wrap object {wo.name!r}: frame {wo.frame!r}: {exc}")
            self.wraps[j] = cw
            if bad:
                self.wrap_bad[j] = bad
        self.wrapped = [j for j, cw in self.wraps.items() if any(w.active for w in cw)]

    # ------------------------------------------------------------------ evaluation
    def check(self, errors: str = "raise") -> list[int]:
        """The indices of the paths that cannot be evaluated; with ``errors='raise'`` a ModelError
        naming the first (``'nan'``: their results are NaN)."""
        if errors not in ("raise", "nan"):
            raise ModelError(f"errors must be 'raise' or 'nan', got {errors!r}")
        bad = []
        for j, gp in enumerate(self.paths):
            reasons = list(gp.unsupported) + self.wrap_bad.get(j, [])
            reasons += [self.bad[self.slot[j, k]] for k in range(len(gp.points)) if self.slot[j, k] in self.bad]
            if reasons:
                if errors == "raise":
                    where = f"{self.model.path}: " if self.model.path else ""
                    raise ModelError(f"{where}path of {gp.kind} {gp.name!r} (line {gp.line}) cannot be evaluated: "
                                     + "; ".join(reasons))
                bad.append(j)
        return bad

    def _points(self, Q, R, p, derivs: bool):
        """Ground positions X (T, P, 3), activity A (T, P), and for moving points their
        ∂x/∂q_x in ground (T, m, 3) with the x coordinate of each."""
        T = Q.shape[0]
        Rg = np.concatenate([R, np.broadcast_to(np.eye(3), (T, 1, 3, 3))], axis=1)
        pg = np.concatenate([p, np.zeros((T, 1, 3))], axis=1)
        Rb = Rg[:, self.body]                              # (T, P, 3, 3)
        X = pg[:, self.body] + np.einsum("tpij,pj->tpi", Rb, self.offset)
        A = np.ones((T, len(self.points)), dtype=bool)
        if self.cond:
            qc = np.where(self.cond_coord >= 0, Q[:, np.maximum(self.cond_coord, 0)], np.nan)
            A[:, self.cond] = (qc >= self.cond_lo) & (qc <= self.cond_hi) & (self.cond_coord >= 0)
        dX = None
        if self.moving:
            dX = np.zeros((T, len(self.moving), 3))
            for m, i in enumerate(self.moving):
                pt = self.points[i]
                loc = np.zeros((T, 3))
                dloc = np.zeros((T, 3))
                for a in range(3):
                    f, c = pt.functions[a], pt.coordinates[a]
                    if f is None:
                        continue
                    if c is None:
                        loc[:, a] = float(np.asarray(f.value(0.0)))
                        continue
                    q = Q[:, c]
                    loc[:, a] = f.value(np.clip(q, self.coord_lo[c], self.coord_hi[c]))
                    if derivs:
                        dloc[:, a] = f.derivative(q)
                R_f = np.einsum("tij,jk->tik", Rb[:, i], self.R_off[i])
                X[:, i] = pg[:, self.body[i]] + Rb[:, i] @ self.p_off[i] + np.einsum("tij,tj->ti", R_f, loc)
                if derivs:
                    dX[:, m] = np.einsum("tij,tj->ti", R_f, dloc)
        return X, A, dX

    def _segments(self, X, A):
        """Per slot: the previous active slot ``prev`` (T, n, K) (-1 none), the segment vector
        d = x_k − x_prev (T, n, K, 3), its length and whether slot k ends a segment."""
        slot = self.slot
        As = A[:, slot] & self.slot_used                   # (T, n, K)
        Xs = X[:, slot]                                    # (T, n, K, 3)
        K = self.K
        idx = np.where(As, np.arange(K), -1)
        last = np.maximum.accumulate(idx, axis=-1)
        prev = np.concatenate([np.full(last.shape[:-1] + (1,), -1), last[..., :-1]], axis=-1)
        valid = As & (prev >= 0)
        pc = np.maximum(prev, 0)
        Xp = np.take_along_axis(Xs, pc[..., None], axis=2)
        d = Xs - Xp
        seg = np.sqrt(np.einsum("tnki,tnki->tnk", d, d))
        seg = np.where(valid, seg, 0.0)
        return prev, pc, valid, d, seg

    def lengths(self, Q, errors: str = "raise") -> np.ndarray:
        Q2, single = _as2d(Q, self.nc)
        bad = self.check(errors)
        R, p = self.kin.evaluate(Q2)
        X, A, _ = self._points(Q2, R, p, derivs=False)
        L = self._segments(X, A)[4].sum(axis=-1)
        if self.wrapped:
            Rg, pg = self._ground_ext(R, p)
            for j in self.wrapped:
                if j in bad:
                    continue
                for t in range(Q2.shape[0]):
                    L[t, j] = _path_length(self._current_path(j, t, X, A, Rg, pg))
        for j, gp in enumerate(self.paths):
            if gp.function is not None and j not in bad:
                L[:, j] = gp.function.evaluate(Q2, self.nc)[0]
        L[:, bad] = np.nan
        return L[0] if single else L

    @staticmethod
    def _ground_ext(R, p):
        T = R.shape[0]
        Rg = np.concatenate([R, np.broadcast_to(np.eye(3), (T, 1, 3, 3))], axis=1)
        pg = np.concatenate([p, np.zeros((T, 1, 3))], axis=1)
        return Rg, pg

    def _current_path(self, j, t, X, A, Rg, pg):
        """The wrapped path of path ``j`` at frame ``t`` (``model/wrapping.py``)."""
        from .wrapping import _Item, wrap_path
        n = len(self.paths[j].points)
        ids = self.slot[j, :n]
        act = A[t, ids]
        items = [_Item(int(self.body[i]), tuple(X[t, i]), point=int(i)) for i, a in zip(ids, act) if a]
        return wrap_path(items, list(act), n, self.wraps[j], Rg[t], pg[t], {k: int(i) for k, i in enumerate(ids)})

    def lengths_and_moment_arms(self, Q, errors: str = "raise") -> tuple[np.ndarray, np.ndarray]:
        Q2, single = _as2d(Q, self.nc)
        bad = self.check(errors)
        R, p, Xi = self.kin.evaluate(Q2, twists=True)
        if self.u_joints:
            Xi = self._speed_twists(Q2, Xi)
        X, A, dX = self._points(Q2, R, p, derivs=True)
        prev, pc, valid, d, seg = self._segments(X, A)
        L = seg.sum(axis=-1)
        T, n, K = seg.shape
        # unit force pulling each segment's end forward (+u) and its start back (−u), only
        # between points on different bodies (GeometryPath::produceForces)
        sb = self.slot_body
        other = np.take_along_axis(np.broadcast_to(sb, (T, n, K)), pc, axis=2) != sb
        act = valid & other
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.where(act[..., None], d / np.where(act, seg, 1.0)[..., None], 0.0)
        # force on slot k: +u as the end of its segment, −u as the start of the next one
        onehot = pc[..., None] == np.arange(K)                              # (T, n, K_end, K_start)
        F = u - np.einsum("tnjk,tnji->tnki", onehot, u, optimize=True)
        Xs = X[:, self.slot]
        Mo = np.cross(Xs, F)                               # moment about ground origin
        F6 = np.concatenate([Mo, F], axis=-1)              # (T, n, K, 6) matched with (ω; v0)
        G = np.einsum("tnks,nkc,tsc->tnc", F6, self.slot_mask, Xi, optimize=True)   # = ∂L/∂q
        if self.moving:
            self._moving_terms(G, F, dX)
        if self.wrapped:
            Rg, pg = self._ground_ext(R, p)
            for j in self.wrapped:
                if j in bad:
                    continue
                for t in range(T):
                    items = self._current_path(j, t, X, A, Rg, pg)
                    L[t, j] = _path_length(items)
                    G[t, j] = self._generalized_force(items, Xi[t], None if dX is None else dX[t])
        MA = -self._couple(Q2, G, R, p, Xi)
        for j, gp in enumerate(self.paths):
            if gp.function is not None and j not in bad:
                L[:, j], MA[:, j] = gp.function.evaluate(Q2, self.nc)
        L[:, bad] = np.nan
        MA[:, bad] = np.nan
        return (L[0], MA[0]) if single else (L, MA)

    def _moving_terms(self, G, F, dX):
        """Add (R_GB ∂loc/∂q)·f of each MovingPathPoint (f its slot's force) to its x coordinate
        (OpenSim attributes the whole ∂loc/∂q to x_coordinate, which must be y's and z's too)."""
        pos = {i: m for m, i in enumerate(self.moving)}
        for j, k in zip(*np.nonzero(self.slot_used)):
            m = pos.get(int(self.slot[j, k]))
            if m is None:
                continue
            c = self.points[self.slot[j, k]].coordinates[0]
            if c is not None:
                G[:, j, c] += np.einsum("ti,ti->t", dX[:, m], F[:, j, k])

    def _speed_twists(self, Q, Xi) -> np.ndarray:
        """Xi with the rotational columns of Ball and Free joints replaced by the twists of their
        speeds: a unit rotation about F's axis k through M's origin (ω = R_GF e_k, v0 = p_GM × ω); an
        EllipsoidJoint's origin p_FM = radii ∘ z_M also moves: v0 += R_GF (radii ∘ (e_k × z_M))."""
        Xi = Xi.copy()
        for kind, pf, cf, cs, radii in self.u_joints:
            if kind == "scapulothoracic":
                self._scapulothoracic_twists(Q, Xi, pf, cs, radii)   # (radii: its mobility object)
                continue
            XF = self.kin.frame_transform(pf, Q)
            XM = self.kin.frame_transform(cf, Q)
            pM = XM[:, :3, 3]
            RGF = XF[:, :3, :3]
            zM = np.einsum("tji,tj->ti", RGF, XM[:, :3, 2]) if radii is not None else None
            for k, c in enumerate(cs):
                w = RGF[:, :, k]
                Xi[:, :3, c] = w
                v = np.cross(pM, w)
                if radii is not None:
                    e = np.zeros(3)
                    e[k] = 1.0
                    v = v + np.einsum("tij,tj->ti", RGF, radii * np.cross(e, zM))
                Xi[:, 3:, c] = v
        return Xi

    def _scapulothoracic_twists(self, Q, Xi, pf, cs, mob) -> None:
        """A ScapulothoracicJoint's first three speeds are its Ellipsoid mobilizer's (the angular
        velocity in that mobilizer's F frame, the parent frame turned by Rz(π/2); its origin moves
        on the ellipsoid); the winging Pin's speed is q̇ (its twist is kept)."""
        from .joints import _rot_xyz, _rodrigues
        q = Q[:, cs]
        XF = self.kin.frame_transform(pf, Q)
        RGF, pGF = XF[:, :3, :3], XF[:, :3, 3]
        Rz = mob.Rz
        RE = _rot_xyz(q[:, :3])
        zE = RE[:, :, 2]
        RV = Rz @ RE @ Rz.T
        pV = (mob.radii * zE) @ Rz.T
        Rw = _rodrigues(mob.d, q[:, 3])
        pw = mob.o - Rw @ mob.o
        Rpw = np.einsum("tij,tj->ti", RV, pw)
        pFM = pV + Rpw
        pGM = pGF + np.einsum("tij,tj->ti", RGF, pFM)
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1.0
            W = np.broadcast_to(Rz @ e, (len(Q), 3))                          # in F
            D = (mob.radii * np.cross(e, zE)) @ Rz.T + np.cross(W, Rpw)
            wG = np.einsum("tij,tj->ti", RGF, W)
            Xi[:, :3, cs[k]] = wG
            Xi[:, 3:, cs[k]] = np.einsum("tij,tj->ti", RGF, D) + np.cross(pGM, wG)

    def _generalized_force(self, items, Xi_t, dX_t) -> np.ndarray:
        """∂L/∂q of one frame's current path: unit forces along the straight segments between
        points of different bodies, mapped through the coordinate twists ``Xi_t`` (6, nc); a
        MovingPathPoint adds (R ∂loc/∂q)·f on its x coordinate."""
        m = len(items)
        Xp = np.array([it.x for it in items])       # where the forces act
        Xd = np.array([it.xs for it in items])      # what OpenSim measures directions from (wrapping.py)
        bodies = np.array([it.body for it in items])
        F = np.zeros((m, 3))
        for a in range(m - 1):
            A, B = items[a], items[a + 1]
            if A.body == B.body:
                continue
            d = Xd[a + 1] - Xd[a]
            u = d / np.sqrt(d @ d)
            F[a + 1] += u
            F[a] -= u
        F6 = np.concatenate([np.cross(Xp, F), F], axis=1)          # (m, 6)
        g = np.einsum("ms,mc,sc->c", F6, self.mask[bodies], Xi_t)
        if dX_t is not None:
            for a, it in enumerate(items):
                mpos = self.moving_pos.get(it.point) if it.point >= 0 else None
                if mpos is not None:
                    c = self.points[it.point].coordinates[0]
                    if c is not None:
                        g[c] += dX_t[mpos] @ F[a]
        return g

    def _couple(self, Q, G, R, p, Xi) -> np.ndarray:
        """C · G per coordinate (MomentArmSolver): the identity unless enforced constraints tie
        coordinates together (see :func:`coupling_vectors`)."""
        known = {d[0] for d in self.model._paths().distance_constraints}
        skipped = [u for u in self.model.unsupported
                   if u.affects_kinematics and u.element.startswith("/constraintset") and u.name not in known]
        if skipped and not getattr(self, "_warned", False):
            import warnings
            self._warned = True
            warnings.warn(f"model {self.model.name!r}: moment arms ignore {', '.join(f'{u.kind} {u.name!r}' for u in skipped)}"
                          " (a constraint type osimlite does not evaluate); OpenSim's computeMomentArm follows it",
                          UserWarning, stacklevel=4)
        rows = constraint_rows(self.model, self.kin, Q, R, p, Xi)
        if rows is None:
            return G
        idx, C = coupling_vectors(self.model, rows)
        out = G.copy()
        out[:, :, idx] = np.einsum("tic,tnc->tni", C, G)
        return out


def _path_length(items) -> float:
    from .wrapping import _length
    return _length(items)


def constraint_rows(model, kin, Q, R, p, Xi) -> np.ndarray | None:
    """The velocity constraints of the enforced constraints in the speeds the twists ``Xi`` (T, 6, nc)
    describe, (T, m, nc) (None when there are none): per CoordinateCouplerConstraint
    u_d − s·Σ ∂f/∂q_k u_k; per PointConstraint the velocity of station 2 (``location_body_2`` in the
    socket's base body, as OpenSim builds the Ball) as a point of body 2 minus as a point of body 1;
    per WeldConstraint the relative angular velocity and the same for frame 2's origin."""
    from .kinematics import GROUND
    T, nc = Q.shape
    rows = []
    for cp in model.couplers:
        if not cp.enforced:
            continue
        d = model.coordinate_index(cp.dependent)
        ind = [model.coordinate_index(n) for n in cp.independent]
        X = Q[:, ind]
        g = (np.asarray(cp.function.derivative(X[:, 0]), float).reshape(T, 1) if len(ind) == 1
             else _multi_gradient(cp.function, X))
        row = np.zeros((T, 1, nc))
        row[:, 0, d] = 1.0
        for k, i in enumerate(ind):
            row[:, 0, i] -= cp.scale_factor * g[:, k]
        rows.append(row)
    for c in model.constraints:
        if not c.enforced:
            continue
        sides = []
        for frame, loc in ((c.frame1, c.location1), (c.frame2, c.location2)):
            b, Rf, pf = kin.frame_in_base(frame)
            loc = np.asarray(loc, float)
            st = loc if c.kind == "PointConstraint" else pf + Rf @ loc
            x = st if b == GROUND else p[:, b] + np.einsum("tij,j->ti", R[:, b], st)
            sides.append((b, np.broadcast_to(x, (T, 3))))
        # Simbody measures both errors in body 1's frame: their rates are the velocity of the point on
        # body 2 (station 2, or frame 2's origin) minus the velocity of that same point as a point of body 1
        pts = [sides[1][1], sides[1][1]]
        ends = []
        for (b, _), x in zip(sides, pts):
            if b == GROUND:
                ends.append((np.zeros((T, 3, nc)), np.zeros((T, 3, nc))))
                continue
            mask = kin.body_coord_mask[b]
            Jw = Xi[:, :3] * mask
            Jx = (Xi[:, 3:] + np.cross(Xi[:, :3], x[:, :, None], axis=1)) * mask
            ends.append((Jw, Jx))
        (Jw1, Jx1), (Jw2, Jx2) = ends
        if c.kind == "WeldConstraint":
            rows.append(Jw2 - Jw1)
        rows.append(Jx2 - Jx1)
    for _, f1, l1, f2, l2 in model._paths().distance_constraints:
        # Simbody's Rod: perr = (|p₂ − p₁|² − d²)/2, its rate (p₂ − p₁)·(v₂ − v₁), each station on its body
        ends = []
        for frame, loc in ((f1, l1), (f2, l2)):
            b, Rf, pf = kin.frame_in_base(frame)
            st = pf + Rf @ np.asarray(loc, float)
            if b == GROUND:
                ends.append((np.broadcast_to(st, (T, 3)), np.zeros((T, 3, nc))))
                continue
            x = p[:, b] + np.einsum("tij,j->ti", R[:, b], st)
            ends.append((x, (Xi[:, 3:] + np.cross(Xi[:, :3], x[:, :, None], axis=1)) * kin.body_coord_mask[b]))
        (x1, J1), (x2, J2) = ends
        rows.append(np.einsum("ti,tic->tc", x2 - x1, J2 - J1)[:, None, :])
    return np.concatenate(rows, axis=1) if rows else None


def coupling_vectors(model, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenSim's coupling vectors (MomentArmSolver::computeCouplingVector) from the velocity
    constraints G (T, m, nc): ``(idx, C)`` with C (T, len(idx), nc) for the coordinates ``idx`` the
    constraints involve. C[:, a] are the speeds after lighting u_idx[a] = 1 and projecting onto the
    constraints (Simbody's projectU: least squares with unit weights, redundant rows dropped; here the
    exact projection, :func:`_null_projector`), with the other locked coordinates held (u = 0),
    divided by the new u_idx[a]."""
    T, m, nc = G.shape
    involved = np.nonzero(np.any(np.abs(G) > 0, axis=(0, 1)))[0]
    locked = [int(i) for i in involved if model.coordinates[i].locked]
    C = np.zeros((T, len(involved), nc))
    base = None
    for a, i in enumerate(involved):
        extra = [k for k in locked if k != i]
        if extra or base is None:
            Gm = G
            if extra:
                Lk = np.zeros((T, len(extra), nc))
                Lk[:, np.arange(len(extra)), extra] = 1.0
                Gm = np.concatenate([G, Lk], axis=1)
            P = _null_projector(Gm)
            if not extra:
                base = P
        else:
            P = base
        u = P[:, :, i]
        ui = np.where(u[:, i] > 1e-9, u[:, i], np.nan)   # the constraints hold q_i still: no moment arm (OpenSim: NaN or noise)
        C[:, a] = u / ui[:, None]
    return involved, C


def _null_projector(G: np.ndarray) -> np.ndarray:
    """(T, nc, nc) orthogonal projector onto the null space of G (T, m, nc), summed from its null
    vectors (SVD; singular values below 1e-10·max count as zero) — not I − G⁺G, whose diagonal loses
    every digit when a coupler's slope is tiny (the dependent coordinate's coupling vector is then
    ~1/f' and OpenSim's own, which has that cancellation, only rounding noise)."""
    T, m, nc = G.shape
    _, sv, Vh = np.linalg.svd(G, full_matrices=True)
    w = np.ones((T, nc))
    k = sv.shape[1]
    w[:, :k] = sv <= 1e-10 * np.maximum(sv[:, :1], np.finfo(float).tiny)
    return np.einsum("tki,tk,tkj->tij", Vh, w, Vh)


def _multi_gradient(f, X) -> np.ndarray:
    """(T, k) gradient of a function of several coordinates."""
    if hasattr(f, "gradient_n"):
        return np.asarray(f.gradient_n(X), float)
    if hasattr(f, "derivative_n"):
        return np.stack([np.asarray(f.derivative_n(X, k), float) for k in range(X.shape[1])], axis=1)
    raise ModelError(f"coupler function {getattr(f, 'kind', type(f).__name__)} of several coordinates has no "
                     "gradient in osimlite")
