"""Forward kinematics of an :class:`osimlite.Model`, vectorised over frames.

Conventions (``opensim-semantics.md`` §2): a transform X_AB = (R_AB, p_AB) gives frame
B's orientation and origin expressed in A. Each joint connects frame F (on base body
P) to frame M (on base body B):

    X_GB = X_GP · X_PF · X_FM(q) · X_BM⁻¹

or, when the child body is the one nearer ground (a reversed joint),
X_GP = X_GB · X_BM · X_FM(q)⁻¹ · X_PF⁻¹. For a CustomJoint (and every other joint type,
expressed as the same six axes) R_FM = R(â₁,f₁)·R(â₂,f₂)·R(â₃,f₃) (successive body-fixed
rotations, Rodrigues) and p_FM = f₄â₄ + f₅â₅ + f₆â₆ (along axes fixed in F). All joints'
X_FM are evaluated at once from flat arrays of "slots" (one per axis); the chain is then
composed from ground outward. Internally the frames are the last axis of every array, so
that each NumPy operation runs over rows of frames (``Kinematics._compile_levels``).

Jacobian: each coordinate c has a ground twist ξ_c = (ω_c; v0_c) such that any point x
fixed in a body that c moves has ∂x/∂q_c = v0_c + ω_c × x. A rotation axis contributes
ω = R_GF·f'·(R₁…R_{k−1})â and v0 = −ω × o_M (o_M the joint's M origin in ground); a
translation axis contributes v0 = R_GF·f'·â; a reversed joint contributes the negated twist.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from ..errors import ModelError
from .heap import pad_heap
from .joints import mobility_for

GROUND = -1
# the 6 unique entries of a symmetric 3×3 (xx, yy, zz, xy, xz, yz) and their full layout
_SYM_I = np.array([0, 1, 2, 0, 0, 1])
_SYM_J = np.array([0, 1, 2, 1, 2, 2])
_SYM_FULL = np.array([[0, 3, 4], [3, 1, 5], [4, 5, 2]])
_NEXT, _PREV = np.array([1, 2, 0]), np.array([2, 0, 1])
  # the components i+1, i+2 (mod 3) of a cross product


def rotation_xyz(angles) -> np.ndarray:
    """(..., 3, 3) rotation for body-fixed X-Y-Z angles (rad): Rx(a)·Ry(b)·Rz(c)."""
    a = np.asarray(angles, dtype=float)
    cx, cy, cz = np.cos(a[..., 0]), np.cos(a[..., 1]), np.cos(a[..., 2])
    sx, sy, sz = np.sin(a[..., 0]), np.sin(a[..., 1]), np.sin(a[..., 2])
    R = np.empty(a.shape[:-1] + (3, 3))
    R[..., 0, 0] = cy * cz
    R[..., 0, 1] = -cy * sz
    R[..., 0, 2] = sy
    R[..., 1, 0] = sx * sy * cz + cx * sz
    R[..., 1, 1] = -sx * sy * sz + cx * cz
    R[..., 1, 2] = -sx * cy
    R[..., 2, 0] = -cx * sy * cz + sx * sz
    R[..., 2, 1] = cx * sy * sz + sx * cz
    R[..., 2, 2] = cx * cy
    return R


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis (length 3), broadcasting; much faster than np.cross for small arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over axis -2 of ``a`` (..., 3, n) with ``b`` (..., 3) broadcast to (..., 3, n)."""
    ax, ay, az = a[..., 0, :], a[..., 1, :], a[..., 2, :]
    bx, by, bz = b[..., 0, None], b[..., 1, None], b[..., 2, None]
    return np.stack((ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx), axis=-2)


def _cross_soa(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over axis 1 of (n, 3, T) arrays (frames last), broadcasting."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _vex(P: np.ndarray, out: np.ndarray) -> np.ndarray:
    """The vector of P's skew part, (P₁₂ − P₂₁, P₂₀ − P₀₂, P₀₁ − P₁₀), of (n, 3, 3, T) P into
    (n, 3, T) ``out``: Σ w x × e from P = Σ w x eᵀ."""
    np.subtract(P[:, 1, 2], P[:, 2, 1], out=out[:, 0])
    np.subtract(P[:, 2, 0], P[:, 0, 2], out=out[:, 1])
    np.subtract(P[:, 0, 1], P[:, 1, 0], out=out[:, 2])
    return out


def _to_soa(a: np.ndarray, axes: tuple, n: int) -> np.ndarray:
    """``a`` (frames first) transposed by ``axes`` (frames last) into a new C-contiguous array
    whose frames axis has length ``n`` ≥ T (the padding is zero; n as the body blocks of
    :meth:`Kinematics._evaluate_soa` have it)."""
    at = np.transpose(a, axes)
    if n == at.shape[-1]:
        return np.ascontiguousarray(at)
    out = np.zeros(at.shape[:-1] + (n,))
    out[..., :at.shape[-1]] = at
    return out


def _from_soa(a: np.ndarray, T: int) -> np.ndarray:
    """(k, j, n) or (k, n) frames-last ``a`` back to frames first, (T, k, j) or (T, k)."""
    a = a[..., :T]
    return np.ascontiguousarray(np.transpose(a, (2, 0, 1)) if a.ndim == 3 else a.T)


@dataclass
class _Axis:
    kind: str           # "r" or "t"
    axis: np.ndarray    # unit, in F
    K: np.ndarray       # skew(axis)
    K2: np.ndarray      # K @ K
    coord: int          # coordinate index, or -1 for a constant axis
    function: object    # None = Constant(0)
    const: float = 0.0  # value when coord == -1
    multi: object = None  # (k,) coordinate indices of an axis driven by several coordinates (hook)


@dataclass
class _Step:
    name: str
    moving: int             # body index placed by this joint
    known: int              # body index already placed (or GROUND)
    reversed: bool
    R_PF: np.ndarray        # F in its base body
    p_PF: np.ndarray
    R_BM: np.ndarray        # M in its base body
    p_BM: np.ndarray
    axes: list
    coords: list            # coordinate indices driven by this joint (unique)
    radii: np.ndarray | None
    mobility: object = None  # a joint of osimlite/model/joints.py (own X_FM), else None


class _SplineTable:
    """Every axis driven by a SimmSpline of its coordinate (possibly inside a
    MultiplierFunction) evaluated in one set of array operations: knots padded to a common
    length, OpenSim's segment choice reproduced (on a knot, the bisection's segment, as
    :class:`~osimlite.model.functions.SimmSpline` does), the same cubic and the same end rules
    (the same floating-point operations, so bit-identical to the spline's own evaluation)."""

    def __init__(self, slots, coords, splines, scales):
        from ..model.functions import ROUNDOFF
        self.slots = np.array(slots, dtype=int)
        self.coords = np.array(coords, dtype=int)
        self.roundoff = ROUNDOFF
        S = len(splines)
        n = max(len(sp.x) for sp in splines)
        X = np.full((S, n), np.inf)
        Y, B, C, D = (np.zeros((S, n)) for _ in range(4))
        at_knot = np.zeros((S, n), dtype=np.intp)
        last = np.array([len(sp.x) - 1 for sp in splines])
        small = np.array([len(sp.x) < 3 for sp in splines])
        for k, sp in enumerate(splines):
            m = len(sp.x)
            X[k, :m], Y[k, :m], B[k, :m], C[k, :m], D[k, :m] = sp.x, sp.y, sp.b, sp.c, sp.d
            at_knot[k, :m] = sp._search.at_knot
        r = np.arange(S)
        col = (lambda a: np.asarray(a, float)[:, None])
        self.x0, self.xn = col(X[:, 0]), col(X[r, last])
        self.y0, self.yn = col(Y[:, 0]), col(Y[r, last])
        self.b0, self.bn = col(B[:, 0]), col(B[r, last])
        self.scale = col(scales)
        offset = (r * n)[:, None]
        self.lo, self.hi = offset, offset + last[:, None]         # flat index of each spline's first, last knot
        # the segment (flat) from the last knot m <= a: on a knot the bisection's, else min(m, last-1)
        # (segment 0 for splines of fewer than 3 knots)
        seg = np.minimum(np.arange(n)[None, :], np.maximum(last - 1, 0)[:, None])
        seg = np.where(small[:, None], 0, seg) + offset
        onk = np.where(small[:, None], 0, at_knot) + offset
        self.segs = np.stack((onk.ravel(), seg.ravel()))            # (2, S·n)
        self.Xf = X.ravel()
        self.coef = np.stack((X.ravel(), Y.ravel(), B.ravel(), C.ravel(), D.ravel()))   # (5, S·n)
        # knots as complex keys (spline, x): one binary search for all splines
        self.keys = np.empty(S * n, complex)
        self.keys.real, self.keys.imag = np.repeat(r, n), X.ravel()
        self.sid = r[:, None].astype(float)
        self.knots = list(X)
        # strictly inside [x0, xn] by more than the roundoff (with a margin): no end rule applies
        margin = 2.0 * ROUNDOFF + 1e-12 * (1.0 + np.maximum(np.abs(self.x0), np.abs(self.xn)))
        self.in_lo, self.in_hi = self.x0 + margin, self.xn - margin
        self.n = n

    @classmethod
    def build(cls, other):
        from ..model.functions import MultiplierFunction, SimmSpline
        rows = []
        for i, c, fn in other:
            scale = 1.0
            inner = fn
            if isinstance(fn, MultiplierFunction) and isinstance(fn.function, SimmSpline):
                inner, scale = fn.function, fn.scale
            if isinstance(inner, SimmSpline) and getattr(inner, "_search", None) is not None:
                rows.append((i, c, inner, scale))
        if len(rows) < 2:
            return None
        return cls(*zip(*rows))

    def __call__(self, A: np.ndarray, jac: bool):
        """Values (and derivatives) (T, S) at coordinate values ``A`` (T, S)."""
        v, dv = self.frames_last(A.T, jac)
        return v.T, None if dv is None else dv.T

    def frames_last(self, A: np.ndarray, jac: bool):
        """Values (and derivatives) (S, T) at coordinate values ``A`` (S, T)."""
        with np.errstate(all="ignore"):
            # the flat index of the last knot <= a: a binary search on (spline, knot) keys, or (on
            # many frames, where complex comparisons cost more) one per spline
            if A.shape[-1] <= 64:
                q = np.empty(A.shape, complex)
                q.real, q.imag = self.sid, A
                m = np.searchsorted(self.keys, q, side="right") - 1
            else:
                m = np.empty(A.shape, dtype=np.intp)
                for s, x in enumerate(self.knots):
                    m[s] = np.searchsorted(x, A[s], side="right")
                m += self.lo - 1
            m = np.minimum(np.maximum(m, self.lo), self.hi)
            sg = self.segs.take(m, axis=1)
            fk = np.where(self.Xf[m] == A, sg[0], sg[1])
            xk, yk, bk, ck, dk = self.coef.take(fk, axis=1)
            dx = A - xk
            v = yk + dx * (bk + dx * (ck + dx * dk))
            dv = bk + dx * (2.0 * ck + 3.0 * dx * dk) if jac else None
            if np.count_nonzero((A > self.in_lo) & (A < self.in_hi)) < A.size:    # end rules (as SimmSpline)
                at_hi = np.abs(A - self.xn) <= self.roundoff
                at_lo = np.abs(A - self.x0) <= self.roundoff
                hi, lo = A > self.xn, A < self.x0
                v = np.where(at_hi, self.yn, v)
                v = np.where(at_lo, self.y0, v)
                v = np.where(hi, self.yn + (A - self.xn) * self.bn, v)
                v = np.where(lo, self.y0 + (A - self.x0) * self.b0, v)
                if jac:
                    dv = np.where(hi | at_hi, self.bn, dv)
                    dv = np.where(lo | at_lo, self.b0, dv)
        return v * self.scale, None if dv is None else dv * self.scale


class Kinematics:
    """The compiled kinematic tree of a model; evaluates poses and Jacobians for many frames."""

    def __init__(self, model):
        pad_heap()   # keep freed temporaries' memory for the next call (glibc; see model/heap.py)
        self.model = model
        self.n_coords = len(model.coordinates)
        self.body_index = {b.path: i for i, b in enumerate(model.bodies)}
        self.nb = len(model.bodies)
        self._frame_cache: dict[str, tuple[int, np.ndarray, np.ndarray]] = {}
        joints = []
        for j in model.joints:
            # a joint's axes name its own coordinates (two joints may use the same name)
            cidx = {c.name: i for i, c in enumerate(model.coordinates) if c.joint == j.name}
            pb, R_PF, p_PF = self.frame_in_base(j.parent_frame)
            bb, R_BM, p_BM = self.frame_in_base(j.child_frame)
            axes = []
            for ax in j.axes:
                kind = "r" if ax.name.startswith("rotation") else "t"
                a = np.asarray(ax.axis, float)
                K = _skew(a)
                c = -1 if ax.coordinate is None else cidx[ax.coordinate]
                const = 0.0
                if c < 0:
                    const = 0.0 if ax.function is None else float(np.asarray(ax.function.value(0.0)))
                    if const == 0.0:
                        continue  # identity factor
                elif ax.function is None:
                    continue  # a coordinate without a function has no effect (OpenSim: Constant 0)
                multi = None  # -- hook (models branch): a TransformAxis with several coordinates
                if len(getattr(ax, "coordinates", None) or ()) > 1:
                    multi = np.array([cidx[n] for n in ax.coordinates], dtype=int)
                axes.append(_Axis(kind, a, K, K @ K, c, ax.function, const, multi))
            coords = sorted({a.coord for a in axes if a.coord >= 0}
                            | {int(i) for a in axes if a.multi is not None for i in a.multi})
            # -- hook (models branch): joints with their own X_FM(q), see osimlite/model/joints.py
            mob = mobility_for(j)
            if mob is not None:
                axes, coords = [], [cidx[c] for c in j.coordinates]
            joints.append((j, pb, bb, R_PF, p_PF, R_BM, p_BM, axes, coords, mob))
        # order the joints from ground outward
        placed = {GROUND}
        steps: list[_Step] = []
        remaining = list(joints)
        while remaining:
            progress = False
            for rec in list(remaining):
                j, pb, bb = rec[0], rec[1], rec[2]
                if pb in placed and bb in placed:
                    raise ModelError(f"joint {j.name!r} closes a kinematic loop ({j.parent_frame} -> {j.child_frame}); "
                                     "osimlite evaluates tree-structured models only")
                if pb in placed or bb in placed:
                    rev = pb not in placed
                    steps.append(_Step(j.name, pb if rev else bb, bb if rev else pb, rev, *rec[3:7], rec[7], rec[8],
                                       None if j.radii is None else np.asarray(j.radii, float), mobility=rec[9]))
                    placed.add(pb if rev else bb)
                    remaining.remove(rec)
                    progress = True
            if not progress:
                names = ", ".join(repr(r[0].name) for r in remaining)
                raise ModelError(f"joints {names} are not connected to ground")
        self.steps = steps
        # which coordinates move each body: those of the joints on its path to ground
        self.body_coord_mask = np.zeros((self.nb, self.n_coords), dtype=bool)
        self.step_of_body = {}
        for k, st in enumerate(steps):
            if st.known != GROUND:
                self.body_coord_mask[st.moving] = self.body_coord_mask[st.known]
            self.body_coord_mask[st.moving, st.coords] = True
            self.step_of_body[st.moving] = k
        self._compile_axes()
        self._compile_levels()
        missing = [b.name for i, b in enumerate(model.bodies) if i not in placed]
        if missing:
            raise ModelError(f"bodies {missing} have no joint connecting them to ground")
        self._markers()

    # ----------------------------------------------------------------- frames
    def frame_in_base(self, path: str, _seen=None) -> tuple[int, np.ndarray, np.ndarray]:
        """(base body index or GROUND, R, p): the pose of frame ``path`` in its base body."""
        if path in self._frame_cache:
            return self._frame_cache[path]
        if path == "/ground":
            out = (GROUND, np.eye(3), np.zeros(3))
        elif path in self.body_index:
            out = (self.body_index[path], np.eye(3), np.zeros(3))
        elif path in self.model.frames:
            seen = set() if _seen is None else _seen
            if path in seen:
                raise ModelError(f"offset frame {path} is its own ancestor")
            seen.add(path)
            f = self.model.frames[path]
            base, R0, p0 = self.frame_in_base(f.parent, seen)
            # -- hook (models branch): a StationDefinedFrame carries its exact rotation matrix
            R1 = rotation_xyz(f.orientation) if getattr(f, "rotation", None) is None else f.rotation
            out = (base, R0 @ R1, p0 + R0 @ np.asarray(f.translation, float))
        else:
            raise ModelError(f"no body or frame {path!r}")
        self._frame_cache[path] = out
        return out

    def _markers(self) -> None:
        ms = self.model.markers
        self.marker_body = np.empty(len(ms), dtype=int)
        self.marker_offset = np.zeros((len(ms), 3))
        for i in range(len(ms)):
            self.update_marker(i)

    def update_marker(self, i: int) -> None:
        """Recompute marker ``i``'s offset in its base body after its location changed."""
        m = self.model.markers[i]
        b, R, p = self.frame_in_base(m.parent_frame)
        self.marker_body[i] = b
        self.marker_offset[i] = p + R @ np.asarray(m.location, float)
        self._layout = None
        self._mcache = None

    # ----------------------------------------------------------------- evaluation
    def _compile_axes(self) -> None:
        """Flatten every joint's axes into arrays so that all joints' X_FM are evaluated at once.

        Rotation slots (one per rotation axis) and translation slots (one per translation
        axis); each slot's function value f and derivative f' come from a LinearFunction
        (a·q + b, vectorised over slots), a constant, or the function itself."""
        rot, tra = [], []        # (step, position, axis, coord, function, const)
        for j, st in enumerate(self.steps):
            k = 0
            for ax in st.axes:
                if ax.kind == "r":
                    rot.append((j, k, ax))
                    k += 1
                else:
                    tra.append((j, 0, ax))
        slots = rot + tra
        self._nr = len(rot)
        self._slot_step = np.array([j for j, _, _ in slots], dtype=int)
        self._rot_pos = np.array([k for _, k, _ in rot], dtype=int)
        axes = np.array([ax.axis for _, _, ax in slots]).reshape(-1, 3)
        self._slot_axis = axes
        self._rot_K = np.array([ax.K for _, _, ax in rot]).reshape(-1, 3, 3)
        self._rot_K2 = np.array([ax.K2 for _, _, ax in rot]).reshape(-1, 3, 3)
        lin, lin_c, lin_a, lin_b, const, const_v, other = [], [], [], [], [], [], []
        for i, (_, _, ax) in enumerate(slots):
            fn = ax.function
            coef = getattr(fn, "coefficients", None)
            if ax.multi is not None:  # -- hook (models branch): evaluated in _multi_values
                continue
            if ax.coord < 0:
                const.append(i)
                const_v.append(ax.const)
            elif getattr(fn, "kind", "") == "Identity" or (getattr(fn, "kind", "") == "LinearFunction"
                                                           and coef is not None and len(coef) == 2):
                lin.append(i)
                lin_c.append(ax.coord)
                a_, b_ = (1.0, 0.0) if coef is None else (float(coef[0]), float(coef[1]))
                lin_a.append(a_)
                lin_b.append(b_)
            else:
                other.append((i, ax.coord, fn))
        self._lin = (np.array(lin, dtype=int), np.array(lin_c, dtype=int), np.array(lin_a), np.array(lin_b))
        self._lin_unit = bool(np.all(self._lin[2] == 1.0) and np.all(self._lin[3] == 0.0))
        self._const = (np.array(const, dtype=int), np.array(const_v))
        self._splines = _SplineTable.build(other)
        done = set() if self._splines is None else set(self._splines.slots.tolist())
        self._other = [o for o in other if o[0] not in done]
        # scatter of slot twists onto coordinates, with the joint's direction sign
        S = np.zeros((len(slots), self.n_coords))
        for i, (j, _, ax) in enumerate(slots):
            if ax.coord >= 0 and ax.multi is None:
                S[i, ax.coord] += -1.0 if self.steps[j].reversed else 1.0
        self._multi = [(i, ax.multi, ax.function, -1.0 if self.steps[j].reversed else 1.0)
                       for i, (j, _, ax) in enumerate(slots) if ax.multi is not None]
        self._slot_scatter = S
        self._ellipsoids = [j for j, st in enumerate(self.steps) if st.radii is not None]
        self._mobilities = [(j, st.mobility, np.array(st.coords, dtype=int))
                            for j, st in enumerate(self.steps) if st.mobility is not None]
        for j, _, _ in self._mobilities:
            if self.steps[j].reversed:  # OpenSim builds these from the parent frame's body outward only
                raise ModelError(f"joint {self.steps[j].name!r}: a {type(self.steps[j].mobility).__name__[:-8]}"
                                 "Joint's child body is nearer ground than its parent; osimlite (like OpenSim's "
                                 "implementation) evaluates it only from parent to child")

    def _slot_values(self, Q: np.ndarray, jac: bool):
        """Every slot's function value f and (with ``jac``) derivative f', frames last:
        (n_slots + 1, T), the last row 0 (the value of a missing translation)."""
        T = Q.shape[0]
        n = len(self._slot_step)
        F = np.empty((n + 1, T))
        F[n] = 0.0
        dF = np.empty((n, T)) if jac else None
        QT = Q.T
        li, lc, la, lb = self._lin
        if li.size:
            if self._lin_unit:      # f = q (Identity or LinearFunction(1, 0)): no arithmetic
                F[li] = QT[lc]
            else:
                F[li] = QT[lc] * la[:, None] + lb[:, None]
            if jac:
                dF[li] = la[:, None]
        ci, cv = self._const
        if ci.size:
            F[ci] = cv[:, None]
            if jac:
                dF[ci] = 0.0
        if self._splines is not None:
            sp = self._splines
            F[sp.slots], d = sp.frames_last(QT[sp.coords], jac)
            if jac:
                dF[sp.slots] = d
        for i, c, fn in self._other:
            q = Q[:, c]
            if jac and hasattr(fn, "value_and_derivative"):
                F[i], dF[i] = fn.value_and_derivative(q)
                continue
            F[i] = fn.value(q)
            if jac:
                dF[i] = fn.derivative(q)
        return F, dF

    def _compile_levels(self) -> None:
        """The plan of :meth:`evaluate`, which works frames last (arrays (…, T), so that every
        NumPy operation runs over whole rows of frames).

        A rotation about â by θ is A₀ + cos θ·A₁ + sin θ·A₂ (A₀ = I + K², A₁ = −K², A₂ = K,
        K = [â]×), so a joint's local transform X_PF·X_FM·X_BM⁻¹ (or its inverse, reversed) and
        the direction, in the known body, of each of its slots' twists are constant linear
        combinations of the 3ᵏ products u₁⊗…⊗uₖ of its k rotation slots' u = (1, cos θ, sin θ)
        and of its translation values f_t (whose directions are constant but for a reversed
        rotating joint; those are linear combinations of the products too): one matrix product
        per group of joints with the same number of rotations gives them all. The chain is
        then composed one tree-depth level at a time on homogeneous, column-major blocks
        (X_GB = X_GK·X_loc as [R | p]ᵀ (4, 3) = X_locᵀ (4, 4) · [R | p]ᵀ_K). Joints are held in
        tree-depth order, each with the body it moves (ground last), so that every level is a
        slice. EllipsoidJoints and joints with their own X_FM (mobilities) are evaluated one
        by one (``_special_*``)."""
        ns, nb, nr = len(self.steps), self.nb, self._nr
        steps = self.steps
        slot_step = self._slot_step
        nsl = len(slot_step)
        I3 = np.eye(3)
        special = set(self._ellipsoids) | {j for j, _, _ in self._mobilities}
        rot_of = [[i for i in range(nr) if slot_step[i] == j] for j in range(ns)]
        tra_of = [[i for i in range(nr, nsl) if slot_step[i] == j] for j in range(ns)]
        varying = [bool(steps[j].reversed and rot_of[j] and tra_of[j]) for j in range(ns)]
        depth = np.zeros(ns, dtype=int)
        body_depth = {GROUND: 0}
        for j, s in enumerate(steps):
            depth[j] = body_depth[s.known] + 1
            body_depth[s.moving] = depth[j]

        def key(j):
            return (1, 0, 0) if j in special else (0, len(rot_of[j]), len(tra_of[j]) if varying[j] else 0)
        order = sorted(range(ns), key=lambda j: (depth[j], key(j), j))
        pos = np.empty(ns, dtype=int)
        pos[order] = np.arange(ns)
        bpos = np.empty(nb, dtype=int)            # internal index of every body (that of the joint moving it)
        for j, s in enumerate(steps):
            bpos[s.moving] = pos[j]
        self._soa_bpos = bpos
        known = np.array([nb if s.known == GROUND else bpos[s.known] for s in steps], dtype=int)
        bodyB = np.array([known[j] if s.reversed else pos[j] for j, s in enumerate(steps)], dtype=int)

        def coefficients(j):
            """Rows: X_locᵀ (16, row-major), the rotation slots' directions (3 each), the
            varying translation directions (3 each); columns: the 3ᵏ products, then f_t."""
            st = steps[j]
            rs, ts = rot_of[j], tra_of[j]
            k = len(rs)
            A = [np.stack((I3 + self._rot_K2[i], -self._rot_K2[i], self._rot_K[i])) for i in rs]
            nm = 3 ** k

            def chain(lo, hi):
                """(3^(hi−lo), 3, 3): A_lo[a_lo]·…·A_{hi−1}[a_{hi−1}] for every choice, a_lo slowest,
                multiplied left to right from I as prod() did monomial by monomial."""
                P = I3[None]
                for n in range(lo, hi):
                    P = np.matmul(P[:, None], A[n][None]).reshape(-1, 3, 3)
                return P
            Mfm = chain(0, k)                                    # (nm, 3, 3)
            Rl = np.matmul(np.matmul(st.R_PF, Mfm), st.R_BM.T)
            if st.reversed:
                Rl = Rl.transpose(0, 2, 1)
            g = -np.matmul(Rl, st.p_PF if st.reversed else st.p_BM)
            g[0] = g[0] + (st.p_BM if st.reversed else st.p_PF)
            L = np.zeros((nm, 4, 4))
            L[:, :3, :3] = Rl.transpose(0, 2, 1)
            L[:, 3, :3] = g
            L[0, 3, 3] = 1.0
            pose = np.zeros((16, nm + (0 if varying[j] else len(ts))))
            pose[:, :nm] = L.reshape(nm, 16).T
            dirs = np.zeros((3 * k, nm))
            dtr = np.zeros((3 * len(ts), nm))
            for n in range(k):
                ax = self._slot_axis[rs[n]]
                if not st.reversed:      # R_PF·R₁…R_{n−1}·âₙ, on the monomials with a[n:] = 0
                    dirs[3 * n:3 * n + 3, ::3 ** (k - n)] = np.matmul(np.matmul(st.R_PF, chain(0, n)), ax).T
                else:                    # R_BM·(Rₙ…R_k)ᵀ·âₙ, on the monomials with a[:n] = 0
                    dirs[3 * n:3 * n + 3, :3 ** (k - n)] = np.matmul(
                        np.matmul(st.R_BM, chain(n, k).transpose(0, 2, 1)), ax).T
            for q, t in enumerate(ts):                           # R_BM·R_FMᵀ·â_t (reversed)
                dtr[3 * q:3 * q + 3] = np.matmul(np.matmul(st.R_BM, Mfm.transpose(0, 2, 1)), self._slot_axis[t]).T
            if not varying[j]:
                for q, t in enumerate(ts):   # constant directions: p_loc += ±d_t·f_t
                    d = (st.R_BM if st.reversed else st.R_PF) @ self._slot_axis[t]
                    pose[12:15, nm + q] = -d if st.reversed else d
            return pose, dirs, dtr

        groups, urot = [], []
        for kk in sorted({key(j) for j in range(ns) if j not in special}):
            js = sorted((j for j in range(ns) if j not in special and key(j) == kk), key=lambda j: pos[j])
            k, n = kk[1], len(js)
            co = [coefficients(j) for j in js]
            ntg = 0 if kk[2] else max(len(tra_of[j]) for j in js)
            nm = 3 ** k
            pose = np.zeros((n, 16, nm + ntg))
            for q, c in enumerate(co):
                pose[q, :, :c[0].shape[1]] = c[0]
            dirs = np.array([c[1] for c in co]) if k else None
            dtr = np.array([c[2] for c in co]) if kk[2] else None
            # products that no coefficient uses (most, for rotations about the frame's axes): left out
            used = np.any(pose[:, :, :nm] != 0, axis=(0, 1))
            for c in (dirs, dtr):
                if c is not None:
                    used |= np.any(c != 0, axis=(0, 1))
            keep = np.flatnonzero(used) if k >= 2 and used.sum() <= 0.75 * nm else None
            if keep is not None:
                pose = np.concatenate((pose[:, :, keep], pose[:, :, nm:]), axis=2)
                dirs = dirs[:, :, keep]
                dtr = None if dtr is None else dtr[:, :, keep]
                nm = len(keep)
            tr = np.full((n, ntg), nsl, dtype=int)
            for q, j in enumerate(js):
                if ntg:
                    tr[q, :len(tra_of[j])] = tra_of[j]
            ip = pos[js]
            runs, q0 = [], 0
            for q in range(1, n + 1):
                if q == n or ip[q] != ip[q - 1] + 1:
                    runs.append((slice(int(ip[q0]), int(ip[q - 1]) + 1), slice(q0, q),
                                 np.ascontiguousarray(pose[q0:q])))
                    q0 = q
            r0 = len(urot)
            for j in js:
                urot += rot_of[j]
            groups.append({
                "k": k, "n": n, "nm": nm + ntg, "nk": nm, "keep": keep,
                "idx": [np.array([rot_of[j][p] for j in js]) for p in range(k)],
                "iall": np.array([rot_of[j] for j in js], dtype=int).reshape(n, k),
                "tr": tr if ntg else None, "runs": runs, "direct": k == 1 and not ntg,
                "dirs": None if dirs is None else np.ascontiguousarray(dirs),
                "units": slice(r0, len(urot)),
                "dtr": None if dtr is None else np.ascontiguousarray(dtr),
                "tslots": np.array([tra_of[j] for j in js], dtype=int) if kk[2] else None,
                "js": ip, "tunits": None})
        self._soa_groups = groups
        # units: one per slot (generic rotations by group, generic translations, the special joints' slots)
        utra, uconst, dconst = [], [], []
        for j in order:
            if j in special:
                continue
            st = steps[j]
            for t in tra_of[j]:
                if not varying[j]:
                    uconst.append(len(urot) + len(utra))
                    dconst.append((st.R_BM if st.reversed else st.R_PF) @ self._slot_axis[t])
                utra.append(t)
        for g in groups:
            if g["dtr"] is not None:
                first = len(urot) + utra.index(int(g["tslots"][0, 0]))
                g["tunits"] = slice(first, first + g["tslots"].size)
        self._soa_dconst = (np.array(uconst, dtype=int), np.array(dconst).reshape(-1, 3, 1))
        spec = sorted(special, key=lambda j: pos[j])
        uspec = [i for j in spec for i in rot_of[j] + tra_of[j]]
        units = np.array(urot + utra + uspec, dtype=int)
        uidx = np.empty(nsl, dtype=int)
        uidx[units] = np.arange(nsl)
        self._soa_units, self._soa_uidx = units, uidx
        nuR, nuG = len(urot), len(urot) + len(utra)
        self._soa_nu = (nuR, nuG, nsl)
        self._soa_ukb = known[slot_step[units[:nuG]]]
        self._soa_uB = bodyB[slot_step[units[:nuR]]]
        pBM = np.array([steps[j].p_BM for j in slot_step[units[:nuR]]]).reshape(-1, 3)
        self._soa_upBM = pBM if np.any(pBM) else None
        # twists onto coordinates: each coordinate's first unit (and sign), the others in rounds
        S = self._slot_scatter
        nc = self.n_coords
        prim = np.full(nc, nsl)
        psign = np.ones(nc)
        extra = []
        for c in range(nc):
            us = [(int(uidx[i]), float(S[i, c])) for i in np.flatnonzero(S[:, c])]
            if us:
                prim[c], psign[c] = us[0]
                extra += [(c, u, s, r) for r, (u, s) in enumerate(us[1:])]
        self._soa_prim = prim
        SuT = np.zeros((nc, nsl + 1))
        SuT[:, uidx] = S.T
        self._soa_SuT = SuT
        self._soa_pneg = np.flatnonzero(psign < 0)
        rounds = []
        for r in range(max((e[3] for e in extra), default=-1) + 1):
            ex = [e for e in extra if e[3] == r]
            sg = np.array([e[2] for e in ex])[:, None]
            rounds.append((np.array([e[0] for e in ex]), np.array([e[1] for e in ex]),
                           1.0 if np.all(sg == 1.0) else -1.0 if np.all(sg == -1.0) else sg))
        self._soa_rounds = rounds
        # chain levels: slices of the depth order (only the first hangs on ground)
        levels = []
        for d in range(1, int(depth.max()) + 1 if ns else 1):
            li = np.sort(pos[depth == d])
            kn = known[np.argsort(pos)[li]]
            one = int(kn[0]) if np.all(kn == kn[0]) else None
            levels.append((slice(int(li[0]), int(li[-1]) + 1), kn, one, bool(np.all(kn == nb))))
        self._soa_levels = levels
        self._soa_special = [(j, pos[j], [int(uidx[i]) for i in rot_of[j]], rot_of[j],
                              [int(uidx[i]) for i in tra_of[j]], tra_of[j]) for j in spec]
        self._soa_known, self._soa_bodyB = known, bodyB
        ground = np.zeros((4, 3, 1))
        ground[:3, :, 0] = I3
        self._soa_ground = ground

    def evaluate(self, Q, twists: bool = False):
        """Body poses in ground for coordinates ``Q`` (T, n_coords).

        Returns R (T, nb, 3, 3) and p (T, nb, 3) (X_GB of each body) and, with ``twists``,
        Xi (T, 6, nc): for each coordinate c the ground-frame twist (ω_c; v0_c) such that a
        point x fixed in any body moved by c has ∂x/∂q_c = v0_c + ω_c × x.

        Every joint's local transform X_PB = X_PF·X_FM(q)·X_BM⁻¹ (inverted for a reversed
        joint) is computed for all joints at once; the chain is then composed one tree-depth
        level at a time (all joints of a level in one batched product). Internally frames are
        the last axis (see :meth:`_compile_levels`). R and p are read-only (views of one array).
        """
        return self._evaluate(Q, twists, soa=False)

    def _evaluate_soa(self, Q, twists: bool = False):
        """:meth:`evaluate` with the frames on the last axis, as computed: the column-major body
        blocks Xb (nb + 1, 4, 3, Tp) = [R | p]ᵀ in depth order (row ``_soa_bpos[b]`` for body b,
        ground last; Tp = T or T + 1, odd; padded frames 0) and, with ``twists``, Xs (6, nc, Tp)."""
        return self._evaluate(Q, twists, soa=True)

    def _evaluate(self, Q, twists: bool, soa: bool):
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != self.n_coords:
            raise ModelError(f"coordinates must have shape (T, {self.n_coords}), got {Q.shape}")
        T, nc = Q.shape
        ns, nr, nb = len(self.steps), self._nr, self.nb
        F, dF = self._slot_values(Q, twists)
        multi = self._multi_values(Q, F.T, None if dF is None else dF.T, twists)  # -- hook (models branch)
        # u = (1, cos θ, sin θ) of every rotation slot
        U = np.empty((nr, 3, T))
        U[:, 0] = 1.0
        np.cos(F[:nr], out=U[:, 1])
        np.sin(F[:nr], out=U[:, 2])
        # every joint's X_locᵀ (4, 4) and its slots' twist directions, group by group
        Xl = np.empty((ns, 4, 4, T))
        Xl16 = Xl.reshape(ns, 16, T)
        nuR, nuG, nu = self._soa_nu
        D = np.empty((nuG, 3, T)) if twists else None
        for g in self._soa_groups:
            k, n, ix = g["k"], g["n"], g["idx"]
            if g["direct"]:
                M = U[ix[0]]
            else:
                M = np.empty((n, g["nm"], T))
                if k == 0:
                    M[:, 0] = 1.0
                elif k == 1:
                    M[:, :3] = U[ix[0]]
                else:
                    Uk = U[g["iall"]]                                  # (n, k, 3, T)
                    Mk = M[:, :9].reshape(n, 3, 3, T) if k == 2 and g["keep"] is None else None
                    Mk = np.multiply(Uk[:, 0, :, None], Uk[:, 1, None], out=Mk)
                    if k == 3:
                        Mk = np.multiply(Mk[:, :, :, None], Uk[:, 2, None, None],
                                         out=M[:, :27].reshape(n, 3, 3, 3, T) if g["keep"] is None else None)
                    if g["keep"] is not None:
                        M[:, :g["nk"]] = Mk.reshape(n, 3 ** k, T)[:, g["keep"]]
                if g["tr"] is not None:
                    M[:, g["nk"]:] = F[g["tr"]]
            for xs, ms, C in g["runs"]:
                np.matmul(C, M[ms], out=Xl16[xs])
            if twists and k:
                np.matmul(g["dirs"], M[:, :g["nk"]], out=D[g["units"]].reshape(n, 3 * k, T))
            if g["dtr"] is not None:   # reversed rotating joints with translations: p −= Σ f_t·d_t(q)
                Dt = np.matmul(g["dtr"], M[:, :g["nk"]]).reshape(n, g["tslots"].shape[1], 3, T)
                Xl[g["js"], 3, :3] -= (Dt * F[g["tslots"]][:, :, None]).sum(axis=1)
                if twists:
                    D[g["tunits"]] = Dt.reshape(g["tslots"].size, 3, T)
        spec = self._special_poses(Q, F, U, Xl, twists) if self._soa_special else None
        # the chain on column-major blocks [R | p]ᵀ (4, 3), in depth order; ground last
        Tp = T + 1 - T % 2        # an odd row length: no cache-set aliasing in the transposes
        n_out = 0 if soa else T * nb * 12   # the returned poses and these blocks share one buffer (see below)
        buf = np.empty(n_out + (nb + 1) * 12 * Tp)
        Xb = buf[n_out:].reshape(nb + 1, 4, 3, Tp)
        Xv = Xb[..., :T]
        Xb[nb] = self._soa_ground
        Xb[..., T:] = 0.0
        for lv, kn, one, from_ground in self._soa_levels:
            if from_ground:
                Xv[lv] = Xl[lv, :, :3]
            elif one is not None:
                np.einsum("njkt,kit->njit", Xl[lv], Xv[one], out=Xv[lv])
            else:
                np.einsum("njkt,nkit->njit", Xl[lv], Xv[kn], out=Xv[lv])
        if soa and not twists:
            return Xb, None
        if not soa:
            Rb, pb = self._frames_first_poses(buf, T, Xb)
            if not twists:
                return Rb, pb
        # every slot's unit twist (ω; v0) in ground, frames last: ω = R_K·d·f', v0 = p_GM × ω
        # (rotations); v0 = R_K·d·f' (translations)
        Wall = np.empty((6, nu + 1, Tp))
        Wall[:, nu] = 0.0
        Wall[..., T:] = 0.0
        if nuG:
            uc, dc = self._soa_dconst
            if uc.size:
                D[uc] = dc
            W = np.einsum("ukit,ukt->uit", Xv[self._soa_ukb, :3], D)
            W *= dF[self._soa_units[:nuG], None]
            Wall[:3, :nuR, :T] = W[:nuR].transpose(1, 0, 2)
            if nuR:
                B = self._soa_uB
                pG = Xv[B, 3]
                if self._soa_upBM is not None:
                    pG = pG + np.einsum("ukit,uk->uit", Xv[B, :3], self._soa_upBM)
                w = W[:nuR]                    # v0 = p × ω: v0ᵢ = p_{i+1}·ω_{i+2} − p_{i+2}·ω_{i+1}
                np.subtract(pG[:, _NEXT] * w[:, _PREV], pG[:, _PREV] * w[:, _NEXT],
                            out=Wall[3:, :nuR, :T].transpose(1, 0, 2))
            Wall[:3, nuR:nuG] = 0.0
            Wall[3:, nuR:nuG, :T] = W[nuR:].transpose(1, 0, 2)
        mob = self._special_twists(spec, Xv, dF, Wall, T) if spec is not None else None
        if T <= 48:     # few frames: Σ ±(unit twists) of each coordinate as one product
            Xs = np.matmul(self._soa_SuT, Wall)                  # (6, nc, Tp)
        else:           # many: each coordinate's first unit, then the others (a product costs more)
            Xs = Wall.take(self._soa_prim, axis=1)
            if self._soa_pneg.size:
                Xs[:, self._soa_pneg] *= -1.0
            for ce, ue, se in self._soa_rounds:
                if isinstance(se, np.ndarray):
                    Xs[:, ce] += Wall[:, ue] * se
                elif se > 0:
                    Xs[:, ce] += Wall[:, ue]
                else:
                    Xs[:, ce] -= Wall[:, ue]
        if soa and mob is None and not multi:
            return Xb, Xs
        Xi = np.empty((T, 6, nc))
        Xi[...] = Xs[..., :T].transpose(2, 0, 1)
        if mob is not None:
            self._mobility_twists(Xi, *mob)  # -- hook (models branch)
        if multi:
            self._multi_twists(Xi, multi, *self._slot_twists(Wall, T))  # -- hook (models branch)
        if soa:   # the hooks add to the twists frames first
            Xs[..., :T] = Xi.transpose(1, 2, 0)
            return Xb, Xs
        return Rb, pb, Xi

    def _frames_first_poses(self, buf, T, Xb):
        """R (T, nb, 3, 3), p (T, nb, 3) in model body order from the blocks ``Xb``, written to
        the first T·nb·12 entries of ``buf`` (whose rest holds Xb): read-only views, which
        :meth:`_marker_points` recognises (it then reuses Xb)."""
        nb = self.nb
        n_out = T * nb * 12
        Y = Xb.transpose(0, 2, 1, 3)[self._soa_bpos]           # (nb, 3, 4, Tp), model body order
        out = buf[:n_out].reshape(T, nb, 3, 4)
        out[...] = Y[..., :T].transpose(3, 0, 1, 2)
        # R and p are read-only views of the buffer that also holds Xb, which _marker_points reuses
        # when given these very arrays (kept alive by them, not by this object)
        out.flags.writeable = False
        Rb, pb = out[..., :3], out[..., 3]
        self._soa_last = (weakref.ref(Rb), weakref.ref(pb), n_out, Xb.shape)
        return Rb, pb

    def _slot_twists(self, Wall, T):
        """The unit twists of the multi-coordinate slots, frames first, by slot: ω and v0 of the
        rotation slots (T, nr, 3) and v0 of the translation slots (T, nt, 3)."""
        nr = self._nr
        nt = len(self._slot_step) - nr
        w_r, v_r, v_t = np.zeros((T, nr, 3)), np.zeros((T, nr, 3)), np.zeros((T, nt, 3))
        for i, _, _, _ in self._multi:
            u = self._soa_uidx[i]
            if i < nr:
                w_r[:, i] = Wall[:3, u, :T].T
                v_r[:, i] = Wall[3:, u, :T].T
            else:
                v_t[:, i - nr] = Wall[3:, u, :T].T
        return w_r, v_r, v_t

    def _special_poses(self, Q, F, U, Xl, twists):
        """Local transforms of the EllipsoidJoints and mobility joints, one joint at a time,
        frames first (R_FM as successive Rodrigues rotations; a mobility's own X_FM)."""
        T, ns = Q.shape[0], len(self.steps)
        RFMt, pFMt = np.empty((T, ns, 3, 3)), np.empty((T, ns, 3))
        mob_out = self._mobility_transforms(Q, RFMt, pFMt, twists)  # -- hook (models branch)
        out = []
        for j, jj, _, rslots, _, _ in self._soa_special:
            st = self.steps[j]
            partial = [np.broadcast_to(np.eye(3), (T, 3, 3))]
            if st.mobility is None:     # EllipsoidJoint: p = radii * (M's z axis in F)
                R = partial[0]
                for i in rslots:
                    Ri = np.eye(3) + U[i, 2][:, None, None] * self._rot_K[i] + (1.0 - U[i, 1])[:, None, None] * self._rot_K2[i]
                    R = R @ Ri
                    partial.append(R)
                RFMt[:, j] = R
                pFMt[:, j] = st.radii * R[:, :, 2]
            RFM, pFM = RFMt[:, j], pFMt[:, j]
            Rloc = st.R_PF @ RFM @ st.R_BM.T
            ploc = st.p_PF + pFM @ st.R_PF.T - Rloc @ st.p_BM
            if st.reversed:
                Rloc = np.swapaxes(Rloc, 1, 2)
                ploc = -(Rloc @ ploc[..., None])[..., 0]
            Xl[jj, :3, :3] = Rloc.transpose(2, 1, 0)
            Xl[jj, :3, 3] = 0.0
            Xl[jj, 3, :3] = ploc.T
            Xl[jj, 3, 3] = 1.0
            out.append((RFM, partial))
        return out, mob_out

    def _special_twists(self, spec, Xv, dF, Wall, T):
        """Unit twists of the special joints' slots (written into Wall) and the arguments of the
        mobility hook."""
        out, mob_out = spec
        ns = len(self.steps)
        RGFt, pGMt = np.empty((T, ns, 3, 3)), np.empty((T, ns, 3))
        for (j, _, ur, rslots, ut, tslots), (RFM, partial) in zip(self._soa_special, out):
            st = self.steps[j]
            Rk = Xv[self._soa_known[j], :3].transpose(2, 1, 0)
            RGF = Rk @ st.R_BM @ np.swapaxes(RFM, 1, 2) if st.reversed else Rk @ st.R_PF
            b = self._soa_bodyB[j]
            pGM = Xv[b, 3].T + Xv[b, :3].transpose(2, 1, 0) @ st.p_BM
            RGFt[:, j], pGMt[:, j] = RGF, pGM
            for n, (u, i) in enumerate(zip(ur, rslots)):
                WF = (partial[n] @ self._slot_axis[i]) * dF[i][:, None]
                w = (RGF @ WF[..., None])[..., 0]
                v = -_cross3(w, pGM)
                if st.radii is not None:   # the ellipsoid's M origin also moves with its rotations
                    v += (RGF @ (st.radii * _cross3(WF, RFM[:, :, 2]))[..., None])[..., 0]
                Wall[:3, u, :T], Wall[3:, u, :T] = w.T, v.T
            for u, i in zip(ut, tslots):
                Wall[:3, u] = 0.0
                Wall[3:, u, :T] = (RGF @ (dF[i][:, None] * self._slot_axis[i])[..., None])[..., 0].T
        return mob_out, RGFt, pGMt

    # -- hook (models branch): TransformAxes driven by several coordinates ----------------------------
    def _multi_values(self, Q, F, dF, twists):
        """Slot values f(q_a, q_b, …) of multi-coordinate axes; their slot derivative is set to 1
        so that the slot twist is per unit f, and ∂f/∂q (T, k) is returned for the scatter."""
        out = []
        for i, cols, fn, sign in self._multi:
            X = Q[:, cols]
            F[:, i] = fn.value_n(X)
            if twists:
                dF[:, i] = 1.0
                out.append((i, cols, sign * np.asarray(fn.gradient_n(X), float).reshape(len(Q), -1)))
        return out

    def _multi_twists(self, Xi, multi, w_r, v_r, v_t):
        """Scatter the unit-f twists of multi-coordinate slots onto their coordinates: ξ_c += ξ_slot ∂f/∂q_c."""
        nr = self._nr
        for i, cols, G in multi:
            if i < nr:
                Xi[:, :3, cols] += w_r[:, i, :, None] * G[:, None, :]
                Xi[:, 3:, cols] += v_r[:, i, :, None] * G[:, None, :]
            else:
                Xi[:, 3:, cols] += v_t[:, i - nr, :, None] * G[:, None, :]

    # -- hook (models branch): joints with their own X_FM(q) (osimlite/model/joints.py) -------------
    def _mobility_transforms(self, Q, RFM, pFM, twists):
        """Overwrite RFM/pFM of the joints evaluated by a mobility object; their F-frame twists."""
        out = []
        for j, mob, cols in self._mobilities:
            res = mob.evaluate(Q[:, cols], twists)
            RFM[:, j], pFM[:, j] = res[0], res[1]
            if twists:
                out.append((j, cols, res[2], res[3]))
        return out

    def _mobility_twists(self, Xi, mob_out, RGF, pGM):
        """Ground twists (ω; v0 = R_GF·∂p − ω × p_GM) of those joints' coordinates, added to Xi."""
        for j, cols, W, D in mob_out:
            sign = -1.0 if self.steps[j].reversed else 1.0
            w = np.einsum("tij,tkj->tki", RGF[:, j], W)
            v = np.einsum("tij,tkj->tki", RGF[:, j], D) - _cross3(w, pGM[:, j, None, :])
            Xi[:, :3, cols] += sign * np.swapaxes(w, 1, 2)
            Xi[:, 3:, cols] += sign * np.swapaxes(v, 1, 2)

    @staticmethod
    def _as2d(Q):
        Q = np.asarray(Q, dtype=float)
        return (Q[None, :], True) if Q.ndim == 1 else (Q, False)

    def body_transforms(self, Q) -> np.ndarray:
        """(..., nb, 4, 4) body poses X_GB."""
        Q2, single = self._as2d(Q)
        R, p = self.evaluate(Q2)
        X = np.zeros(R.shape[:2] + (4, 4))
        X[..., :3, :3] = R
        X[..., :3, 3] = p
        X[..., 3, 3] = 1.0
        return X[0] if single else X

    def frame_transform(self, path: str, Q) -> np.ndarray:
        """(..., 4, 4) pose in ground of the frame ``path`` (a body, ground or offset frame)."""
        Q2, single = self._as2d(Q)
        b, Rf, pf = self.frame_in_base(path)
        T = Q2.shape[0]
        X = np.zeros((T, 4, 4))
        X[:, 3, 3] = 1.0
        if b == GROUND:
            X[:, :3, :3] = Rf
            X[:, :3, 3] = pf
        else:
            R, p = self.evaluate(Q2)
            X[:, :3, :3] = R[:, b] @ Rf
            X[:, :3, 3] = p[:, b] + R[:, b] @ pf
        return X[0] if single else X

    def _marker_layout(self):
        """Markers grouped by body (markers on ground: body nb), in two forms: padded,
        homogeneous offsets (nb + 1, K, 4) and each marker's row b·K + k; and, for each body
        with markers, its (k_b, 4) offsets and rows (each marker's row in that order)."""
        if getattr(self, "_layout", None) is None:
            nb = self.nb
            body = np.where(self.marker_body == GROUND, nb, self._soa_bpos[self.marker_body])
            counts = np.zeros(nb + 1, dtype=int)
            slot = np.zeros(len(body), dtype=int)
            for i, b in enumerate(body):
                slot[i] = counts[b]
                counts[b] += 1
            K = max(1, int(counts.max()))
            H = np.zeros((nb + 1, K, 4))
            H[body, slot, :3] = self.marker_offset
            H[body, slot, 3] = 1.0
            start = np.concatenate(([0], np.cumsum(counts)))
            per_body = [(b, slice(int(start[b]), int(start[b + 1])), np.ascontiguousarray(H[b, :counts[b]]))
                        for b in range(nb + 1) if counts[b]]
            self._layout = (H, body * K + slot, per_body, start[body] + slot)
        return self._layout

    def _soa_poses(self, R, p):
        """Body poses (T, nb, 3, 3), (T, nb, 3) as :meth:`evaluate` keeps them: column-major
        [R | p]ᵀ blocks (nb + 1, 4, 3, Tp), frames last (Tp odd, padded with 0), ground last."""
        T, nb = R.shape[0], self.nb
        Tp = T + 1 - T % 2
        Xb = np.empty((nb + 1, 4, 3, Tp))
        Xb[self._soa_bpos, :3, :, :T] = R.transpose(1, 3, 2, 0)
        Xb[self._soa_bpos, 3, :, :T] = p.transpose(1, 2, 0)
        Xb[nb] = self._soa_ground
        Xb[..., T:] = 0.0
        return Xb

    def _marker_points(self, R, p, idx=None):
        """(T, m, 3) ground positions of the markers ``idx`` (all if None) from body poses: every
        body's markers in one product of its [R | p] with their homogeneous offsets (all bodies
        padded to as many markers as the most in one product; one product per body from 192
        frames on, where the padding costs more than the calls)."""
        return self._points_from_blocks(self._blocks(R, p), R.shape[0], idx)

    def _blocks(self, R, p):
        """The frames-last body blocks of poses R, p (frames first): :meth:`evaluate`'s own
        when these are the very arrays it returned last, else built (:meth:`_soa_poses`)."""
        last = getattr(self, "_soa_last", None)
        if last is not None and R is last[0]() and p is last[1]():
            return R.base[last[2]:].reshape(last[3])
        return self._soa_poses(R, p)

    def _points_from_blocks(self, Xb, T: int, idx=None) -> np.ndarray:
        """(T, m, 3) ground positions of the markers ``idx`` from the frames-last body blocks
        Xb (nb + 1, 4, 3, Tp) of :meth:`_evaluate_soa` (see :meth:`_marker_points`)."""
        H, flat, per_body, rows = self._marker_layout()
        nb1, Tp = Xb.shape[0], Xb.shape[-1]
        X3 = Xb.reshape(nb1, 4, 3 * Tp)
        if T < 192:
            P = np.matmul(H, X3).reshape(-1, 3, Tp)
        else:
            flat = rows
            P = np.empty((len(rows), 3 * Tp))
            for b, sl, h in per_body:
                np.matmul(h, X3[b], out=P[sl])
            P = P.reshape(-1, 3, Tp)
        if idx is not None:
            flat = flat[idx]
        out = np.empty((T, len(flat), 3))
        out[...] = P.take(flat, axis=0)[..., :T].transpose(2, 0, 1)
        return out

    def marker_positions(self, Q, markers=None) -> np.ndarray:
        """(..., n_markers, 3) marker positions in ground (m); ``markers`` = optional index array."""
        Q2, single = self._as2d(Q)
        Xb, _ = self._evaluate_soa(Q2)
        X = self._points_from_blocks(Xb, Q2.shape[0], markers)
        return X[0] if single else X

    def marker_positions_and_jacobian(self, Q, markers=None, evaluated=None):
        """Positions (T, m, 3) and Jacobian (T, m, 3, nc) in ground for 2-D ``Q``
        (``evaluated``: the (R, p, Xi) of ``evaluate(Q, twists=True)`` if already at hand)."""
        Q = np.asarray(Q, dtype=float)
        R, p, Xi = self.evaluate(Q, twists=True) if evaluated is None else evaluated
        X = self._marker_points(R, p, markers)
        bodies = self.marker_body if markers is None else self.marker_body[markers]
        mask = np.zeros((len(bodies), self.n_coords))
        ng = bodies != GROUND
        mask[ng] = self.body_coord_mask[bodies[ng]]
        W, V = Xi[:, None, :3, :], Xi[:, None, 3:, :]
        J = (V + _cross(W, X)) * mask[None, :, None, :]
        return X, J

    def marker_jacobian(self, Q) -> np.ndarray:
        """(..., n_markers, 3, n_coords) ∂(marker position in ground)/∂q."""
        Q2, single = self._as2d(Q)
        _, J = self.marker_positions_and_jacobian(Q2)
        return J[0] if single else J

    # ----------------------------------------------------------------- least squares
    def _coord_tree(self):
        """Coordinate-level tree: for each coordinate the step that moves it; ``anc[a, c]``
        when a's joint is c's or one of its ancestors, ``strict`` without c's own joint."""
        if getattr(self, "_ctree", None) is None:
            nc = self.n_coords
            step_of = np.full(nc, -1)
            for k, st in enumerate(self.steps):
                step_of[st.coords] = k
            anc = np.zeros((nc, nc))
            strict = np.zeros((nc, nc))
            path = []  # ancestor steps of each step
            for k, st in enumerate(self.steps):
                up = [] if st.known == GROUND else path[self.step_of_body[st.known]]
                path.append(up + [k])
            for c in range(nc):
                if step_of[c] < 0:
                    continue
                for k in path[step_of[c]]:
                    cols = self.steps[k].coords
                    anc[cols, c] = 1.0
                    if k != step_of[c]:
                        strict[cols, c] = 1.0
            self._coord_body = np.array([self.steps[k].moving if k >= 0 else 0 for k in step_of], dtype=int)
            self._ctree = (step_of, anc, strict)
        return self._ctree

    def marker_normal_equations(self, Q, markers, observed, weights, hessian: bool = True, evaluated=None,
                                curvature: bool = False, coords=None):
        """Gauss-Newton normal equations of the weighted marker fit, for every frame.

        Cost per frame: c(q) = ½ Σ_m w_m ‖x_m(q) − o_m‖² over the markers ``markers``
        (indices into the model's markers) with ``observed`` o (T, m, 3) in ground and
        ``weights`` w (T, m) (0 for a missing marker, whose o may be NaN).
        Returns cost (T,), gradient g = ∂c/∂q (T, nc), Gauss-Newton Hessian
        H = Σ w JᵀJ (T, nc, nc) (if ``hessian``) and the positions x (T, m, 3).
        ``coords``: an index array of coordinates; g, H (and C) are then returned for those
        only, (T, k) and (T, k, k) (what a solver with locked coordinates needs: less work).

        Computed without forming J: a marker's Jacobian column is Aₘξ_c with
        Aₘ = [−[xₘ]×, I] and ξ_c = (ω_c; v_c) the coordinate's ground twist, so
        g_c = ξ_cᵀ (Σ w x × e; Σ w e) and H_ac = ξ_aᵀ M̄_c ξ_c with
        M̄ = Σ w AᵀA = [[tr S₂ I − S₂, [S₁]×], [−[S₁]×, S₀ I]], the sums running over the markers
        moved by both coordinates (the subtree of the deeper joint): S₀ = Σ w, S₁ = Σ w x,
        S₂ = Σ w x xᵀ, Ē = Σ w e, P̄ = Σ w x eᵀ (x × e is the skew part of x eᵀ).

        The moments are formed per body from the markers' fixed offsets r in the body
        (x = R r + p): Σ w, Σ w r, Σ w r rᵀ and Σ w e, Σ w r eᵀ are two matrix products over the
        markers, then S₁ = R Σ w r + S₀ p, S₂ = R (Σ w r rᵀ) Rᵀ + h pᵀ + p hᵀ (h = S₁ − S₀p/2)
        and P̄ = p Ēᵀ + R Σ w r eᵀ (no cancellation: e itself enters); a subtree's moments are
        the sums of its bodies'. This part runs with the frames on the last axis (one long
        vector per matrix entry: the 3 × 3 products of many bodies and frames are then a few
        vectorised operations instead of NumPy's per-matrix loop).

        ``curvature``: also return (as a fifth element) the residual-curvature term
        C = Σₘ wₘ eₘ·∂²xₘ/∂q_a∂q_c (T, nc, nc), so that H + C is a Newton Hessian. For a
        coordinate a at or before c on the chain, ∂J_c/∂q_a = ω_a × J_c (twists of a product of
        exponentials), so the term is ω_aᵀ N_c with N_c = Σₘ wₘ J_mc × eₘ = v_c × Ē +
        (P̄ − tr P̄ I) ω_c over c's subtree. Left out (they only slow convergence): second
        derivatives of nonlinear axis functions (f''), and within-joint terms between a
        coordinate's translation and rotation slots.
        ``evaluated``: the (R, p, Xi) of ``evaluate(Q, twists=True)`` if already at hand.
        """
        Q = np.asarray(Q, dtype=float)
        T = Q.shape[0]
        if evaluated is None:
            Xb, Xs = self._evaluate_soa(Q, twists=True)
        else:   # frames first, as evaluate() returns them
            Xb = self._blocks(evaluated[0], evaluated[1])
            Xs = _to_soa(evaluated[2], (1, 2, 0), Xb.shape[-1])
        n = Xb.shape[-1]                                                                  # frames axis (padded)
        X = self._points_from_blocks(Xb, T, markers)
        m = X.shape[1]
        e = np.where(weights[..., None] > 0, X - observed, 0.0)
        e[~np.isfinite(e)] = 0.0
        cost = 0.5 * np.einsum("tm,tmi,tmi->t", weights, e, e)
        basis = self._moment_basis(markers, coords)
        mb, nu, cu = basis["bodies"], basis["n_subtrees"], basis["subtree_of"]
        nmb = len(mb)
        xi = np.ascontiguousarray((Xs if coords is None else Xs[:, coords]).transpose(1, 0, 2))  # (k, 6, n)
        k = xi.shape[0]
        # per-body moments of the markers, frames last: E = Σ w e, RM = R Σ w r eᵀ
        we = _to_soa(weights[..., None] * e, (1, 2, 0), n)                              # (m, 3, n)
        G2 = (basis["A2"] @ we.reshape(m, 3 * n)).reshape(nmb, 4, 3, n)
        XR = Xb[self._soa_bpos[mb]]                                                       # (nmb, 4, 3, n): [R | p]ᵀ
        Rt, pb = XR[:, :3], XR[:, 3]                                                      # Rt[b, k, i] = R[b, i, k]
        E = G2[:, 0]
        P = np.einsum("bkiT,bkjT->bijT", Rt, G2[:, 1:]) + pb[:, :, None] * E[:, None]    # Σ w x eᵀ
        if not hessian:
            Mb = np.empty((nmb, 6, n))
            _vex(P, Mb[:, 0:3])
            Mb[:, 3:] = E
            Sc = (basis["sub"] @ Mb.reshape(nmb, 6 * n)).reshape(nu, 6, n)[cu]          # (k, 6, n)
            g = _from_soa((Sc * xi).sum(axis=1), T)                                       # ξ_c · (Σ w x × e; Ē)
            return cost, g, None, X
        W1 = _to_soa(weights, (1, 0), n)                                                  # (m, n)
        G1 = (basis["A1"] @ W1).reshape(nmb, 10, n)                                       # Σ w, Σ w r, Σ w r rᵀ
        W = G1[:, 0]
        Mb = np.empty((nmb, 25, n))   # per body: S0, S1 (3), Ē (3), S2 (9), P̄ (9)
        Mb[:, 0] = W
        S1 = Mb[:, 1:4]
        np.add(np.einsum("bkiT,bkT->biT", Rt, G1[:, 1:4]), W[:, None] * pb, out=S1)
        Mb[:, 4:7] = E
        RL = np.einsum("bkiT,bkjT->bijT", Rt, G1[:, 4:10][:, _SYM_FULL])
        h = S1 - 0.5 * W[:, None] * pb
        S2 = np.einsum("bikT,bkjT->bijT", RL, Rt) + h[:, :, None] * pb[:, None] + pb[:, :, None] * h[:, None]
        Mb[:, 7:16] = S2.reshape(nmb, 9, n)
        Mb[:, 16:25] = P.reshape(nmb, 9, n)
        Sc = (basis["sub"] @ Mb.reshape(nmb, 25 * n)).reshape(nu, 25, n)[cu]             # (k, 25, n)
        S0, S1c, Ec = Sc[:, 0], Sc[:, 1:4], Sc[:, 4:7]
        S2c = Sc[:, 7:16].reshape(k, 3, 3, n)
        Pc = Sc[:, 16:25].reshape(k, 3, 3, n)
        w_, v_ = xi[:, :3], xi[:, 3:]
        # per coordinate: B_c = M̄_c ξ_c, the gradient and (curvature) N_c, frames last
        kB = 10 if curvature else 7
        BN = np.empty((k, kB, n))
        tr2 = S2c[:, 0, 0] + S2c[:, 1, 1] + S2c[:, 2, 2]
        BN[:, 0:3] = tr2[:, None] * w_ - np.einsum("cijT,cjT->ciT", S2c, w_) + _cross_soa(S1c, v_)
        BN[:, 3:6] = S0[:, None] * v_ - _cross_soa(S1c, w_)
        xe = _vex(Pc, np.empty((k, 3, n)))
        BN[:, 6] = (w_ * xe).sum(axis=1) + (v_ * Ec).sum(axis=1)                          # g
        if curvature:
            trP = Pc[:, 0, 0] + Pc[:, 1, 1] + Pc[:, 2, 2]
            BN[:, 7:10] = _cross_soa(v_, Ec) + np.einsum("cijT,cjT->ciT", Pc, w_) - trP[:, None] * w_
        BN = _from_soa(BN, T)                                                             # (T, k, kB)
        g = BN[..., 6].copy()
        # H_ac = ξ_aᵀ M̄_c ξ_c for a at or before c on the chain (rank order: joints from ground
        # outward, translations then rotations within a joint), mirrored below the diagonal
        # (one gather of the flat (a, c) or (c, a) entry, then 0 for coordinates on different branches)
        xif = _from_soa(xi, T)                                                            # (T, k, 6)
        pick, related = self._chain_order(coords)
        G = xif @ np.swapaxes(BN[..., 0:6], 1, 2)                                         # (T, k, k): ξ_aᵀ M̄_c ξ_c
        H = np.take(G.reshape(T, k * k), pick, axis=1)
        H *= related
        if curvature:
            C = xif[..., :3] @ np.swapaxes(BN[..., 7:10], 1, 2)                           # (T, k, k): ω_aᵀ N_c
            C = np.take(C.reshape(T, k * k), pick, axis=1)
            C *= related
            return cost, g, H.reshape(T, k, k), X, C.reshape(T, k, k)
        return cost, g, H.reshape(T, k, k), X

    def _moment_basis(self, markers, coords=None) -> dict:
        """Constant data of :meth:`marker_normal_equations` for a marker and coordinate
        selection (cached; rebuilt after a marker moved): the bodies carrying those markers,
        the per-marker rows A1 = (1, r, r rᵀ (6 unique)) and A2 = (1, r) of each body's moments
        (r: the marker's offset in its body), and which of those bodies lie in the subtree of
        each coordinate's joint (``sub`` (nu, nb'), ``subtree_of`` (k,): each coordinate's row)."""
        key = (np.asarray(markers).tobytes(), None if coords is None else np.asarray(coords).tobytes())
        cache = getattr(self, "_mcache", None)
        if cache is None:
            cache = self._mcache = {}
        if key in cache:
            return cache[key]
        markers = np.asarray(markers, dtype=int)
        mbody = self.marker_body[markers]
        bodies = np.unique(mbody[mbody != GROUND])
        at = {int(b): i for i, b in enumerate(bodies)}
        nmb, m = len(bodies), len(markers)
        A1 = np.zeros((nmb, 10, m))
        A2 = np.zeros((nmb, 4, m))
        for i, b in enumerate(mbody):
            if b == GROUND:   # markers on ground: no coordinate moves them
                continue
            r = self.marker_offset[markers[i]]
            A1[at[int(b)], :, i] = [1.0, *r, *(r[_SYM_I] * r[_SYM_J])]
            A2[at[int(b)], :, i] = [1.0, *r]
        self._coord_tree()
        cb = self._coord_body if coords is None else self._coord_body[coords]
        ub, cu = np.unique(cb, return_inverse=True)
        sub = np.zeros((len(ub), nmb))
        for u, b in enumerate(ub):
            below = {int(b)}   # b and the bodies whose path to ground passes b
            for st in self.steps:
                if st.known in below:
                    below.add(st.moving)
            sub[u] = [int(bb) in below for bb in bodies]
        out = {"bodies": bodies, "A1": A1.reshape(nmb * 10, m), "A2": A2.reshape(nmb * 4, m),
               "sub": sub, "n_subtrees": len(ub), "subtree_of": cu}
        cache[key] = out
        return out

    def _chain_order(self, coords=None) -> tuple[np.ndarray, np.ndarray]:
        """For the (k × k) matrices over ``coords`` (all coordinates if None), flattened: which
        flat entry of G to take for (a, c) — a·k + c when coordinate a acts before (nearer ground
        than) or with c on the chain (a's joint is a strict ancestor of c's, or the same joint
        with a's first rotation slot not after c's: translations first, reversed joints in
        reverse order), else c·k + a — and ``related`` (float 0/1): a acts before c or c before a
        (not on different branches). Cached per selection."""
        if getattr(self, "_corder", None) is None:
            step_of, _, strict = self._coord_tree()
            nc = self.n_coords
            pos = np.full(nc, -1.0)       # first rotation slot of each coordinate; -1: translations only
            for i in range(self._nr):
                for c in np.flatnonzero(self._slot_scatter[i]):
                    k = float(self._rot_pos[i])
                    pos[c] = k if pos[c] < 0 else min(pos[c], k)
            before = strict.astype(bool)
            for a in range(nc):
                for c in range(nc):
                    if step_of[a] >= 0 and step_of[a] == step_of[c]:
                        pa, pc = pos[a], pos[c]
                        if self.steps[step_of[a]].reversed:
                            pa, pc = -pa, -pc
                        if pa <= pc:
                            before[a, c] = True
            self._corder = {"before": before}
        key = None if coords is None else np.asarray(coords).tobytes()
        if key not in self._corder:
            before = self._corder["before"]
            if coords is not None:
                before = before[np.ix_(coords, coords)]
            k = len(before)
            a, c = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
            self._corder[key] = (np.where(before, a * k + c, c * k + a).ravel(),
                                 (before | before.T).astype(float).ravel())
        return self._corder[key]
