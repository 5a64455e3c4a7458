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
composed from ground outward.

Jacobian: each coordinate c has a ground twist ξ_c = (ω_c; v0_c) such that any point x
fixed in a body that c moves has ∂x/∂q_c = v0_c + ω_c × x. A rotation axis contributes
ω = R_GF·f'·(R₁…R_{k−1})â and v0 = −ω × o_M (o_M the joint's M origin in ground); a
translation axis contributes v0 = R_GF·f'·â; a reversed joint contributes the negated twist.
"""
from __future__ import annotations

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


_EYE_T = np.eye(3)[:, :, None]   # the identity, broadcast along a frames-last axis


def _mul33(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Batched A·B of (s, 3, 3, n) and (s, 3, k, n) matrices, frames last."""
    return np.einsum("sikT,skjT->sijT", A, B)


def _mulv(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Batched A·v of (s, 3, 3, n) matrices and (s, 3, n) vectors, frames last."""
    return np.einsum("sijT,sjT->siT", A, v)


def _from_soa_n(a: np.ndarray, T: int) -> np.ndarray:
    """Frames-last (..., n) ``a`` to frames first (T, ...), the padding dropped."""
    return np.ascontiguousarray(np.moveaxis(a[..., :T], -1, 0))


def _soa_length(T: int) -> int:
    """Length of the frames axis of the frames-last arrays for T frames: T, or T + 8 when T is a
    multiple of 64 (rows of 64·k doubles share cache sets; transposing a (529, 512) array took
    2.6 ms, a (529, 520) one 0.45 ms)."""
    return T + 8 if T % 64 == 0 else T


def _to_soa(a: np.ndarray, axes: tuple, n: int) -> np.ndarray:
    """``a`` (frames first) transposed by ``axes`` (frames last) into a new C-contiguous array
    whose frames axis has length ``n`` ≥ T (the padding is zero)."""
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
    R_PF_is_I: bool = False
    R_BM_is_I: bool = False
    mobility: object = None  # a joint of osimlite/model/joints.py (own X_FM), else None


class _SplineTable:
    """Every axis driven by a SimmSpline of its coordinate (possibly inside a
    MultiplierFunction) evaluated in one set of array operations: knots padded to a common
    length, OpenSim's segment choice reproduced (on a knot, the bisection's segment, as
    :class:`~osimlite.model.functions.SimmSpline` does), the same cubic and the same end rules."""

    def __init__(self, slots, coords, splines, scales):
        from ..model.functions import ROUNDOFF
        self.slots = np.array(slots, dtype=int)
        self.coords = np.array(coords, dtype=int)
        self.roundoff = ROUNDOFF
        S = len(splines)
        n = max(len(sp.x) for sp in splines)
        self.X = np.full((S, n), np.inf)
        self.Y, self.B, self.C, self.D = (np.zeros((S, n)) for _ in range(4))
        self.at_knot = np.zeros((S, n), dtype=np.intp)
        self.last = np.array([len(sp.x) - 1 for sp in splines])
        self.small = np.array([len(sp.x) < 3 for sp in splines])
        for k, sp in enumerate(splines):
            m = len(sp.x)
            self.X[k, :m], self.Y[k, :m], self.B[k, :m], self.C[k, :m], self.D[k, :m] = sp.x, sp.y, sp.b, sp.c, sp.d
            self.at_knot[k, :m] = sp._search.at_knot
        r = np.arange(S)
        self.x0, self.xn = self.X[:, 0], self.X[r, self.last]
        self.y0, self.yn = self.Y[:, 0], self.Y[r, self.last]
        self.b0, self.bn = self.B[:, 0], self.B[r, self.last]
        self.scale = np.array(scales, float)
        self.offset = r * n
        self.Xf, self.at_knot_f = self.X.ravel(), self.at_knot.ravel()
        self.last1 = np.maximum(self.last - 1, 0)
        self.any_small = bool(self.small.any())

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
        X = self.X
        with np.errstate(all="ignore"):
            m = (A[..., None] >= X).sum(axis=-1) - 1                     # last knot <= a
            m = np.minimum(np.maximum(m, 0), self.last)                  # (np.clip: slower on small arrays)
            flat_m = m + self.offset
            on_knot = self.Xf[flat_m] == A
            k = np.where(on_knot, self.at_knot_f[flat_m], np.minimum(m, self.last1))
            if self.any_small:
                k = np.where(self.small, 0, k)
            fk = k + self.offset
            dx = A - X.ravel()[fk]
            bk, ck, dk = self.B.ravel()[fk], self.C.ravel()[fk], self.D.ravel()[fk]
            v = self.Y.ravel()[fk] + dx * (bk + dx * (ck + dx * dk))
            at_hi = np.abs(A - self.xn) <= self.roundoff
            at_lo = np.abs(A - self.x0) <= self.roundoff
            hi, lo = A > self.xn, A < self.x0
            v = np.where(at_hi, self.yn, v)
            v = np.where(at_lo, self.y0, v)
            v = np.where(hi, self.yn + (A - self.xn) * self.bn, v)
            v = np.where(lo, self.y0 + (A - self.x0) * self.b0, v)
            if not jac:
                return v * self.scale, None
            dv = bk + dx * (2.0 * ck + 3.0 * dx * dk)
            dv = np.where(hi | at_hi, self.bn, dv)
            dv = np.where(lo | at_lo, self.b0, dv)
        return v * self.scale, dv * self.scale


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
        for st in steps:
            st.R_PF_is_I = bool(np.array_equal(st.R_PF, np.eye(3)))
            st.R_BM_is_I = bool(np.array_equal(st.R_BM, np.eye(3)))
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
        self._mcache = None

    # ----------------------------------------------------------------- evaluation
    def _compile_axes(self) -> None:
        """Flatten every joint's axes into arrays so that all joints' X_FM are evaluated at once.

        Rotation slots (one per rotation axis) and translation slots (one per translation
        axis); each slot's function value f and derivative f' come from a LinearFunction
        (a·q + b, vectorised over slots), a constant, or the function itself."""
        ns = len(self.steps)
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
        self._nr = nr = len(rot)
        self._slot_step = np.array([j for j, _, _ in slots], dtype=int)
        self._rot_pos = np.array([k for _, k, _ in rot], dtype=int)
        axes = np.array([ax.axis for _, _, ax in slots]).reshape(-1, 3)
        self._slot_axis = axes
        self._rot_K = np.array([ax.K for _, _, ax in rot]).reshape(-1, 3, 3)
        self._rot_K2 = np.array([ax.K2 for _, _, ax in rot]).reshape(-1, 3, 3)
        self._rot_basis = np.stack([np.tile(np.eye(3).ravel(), (nr, 1)), self._rot_K.reshape(nr, 9),
                                    self._rot_K2.reshape(nr, 9)], axis=2)   # (nr, 9, 3)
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
        self._const = (np.array(const, dtype=int), np.array(const_v))
        self._splines = _SplineTable.build(other)
        done = set() if self._splines is None else set(self._splines.slots.tolist())
        self._other = [o for o in other if o[0] not in done]
        # per step: indices of its up-to-three rotation slots (nr = identity padding)
        idx = np.full((ns, 3), nr, dtype=int)
        for i, (j, k, _) in enumerate(rot):
            idx[j, k] = i
        self._rot_idx = idx
        self._rot2 = np.flatnonzero(idx[:, 1] < nr)
        self._rot3 = np.flatnonzero(idx[:, 2] < nr)
        # translation: p_FM (ns*3, n) = A_tᵀ (ns*3, nt) @ F_t (nt, n)
        nt = len(tra)
        At = np.zeros((nt, ns * 3))
        for i, (j, _, ax) in enumerate(tra):
            At[i, 3 * j:3 * j + 3] = ax.axis
        self._tra_AT = np.ascontiguousarray(At.T)   # (ns*3, nt): p_FM (ns*3, n) = A_tᵀ F_t (frames last)
        # scatter of slot twists onto coordinates, with the joint's direction sign
        S = np.zeros((len(slots), self.n_coords))
        for i, (j, _, ax) in enumerate(slots):
            if ax.coord >= 0 and ax.multi is None:
                S[i, ax.coord] += -1.0 if self.steps[j].reversed else 1.0
        self._multi = [(i, ax.multi, ax.function, -1.0 if self.steps[j].reversed else 1.0)
                       for i, (j, _, ax) in enumerate(slots) if ax.multi is not None]
        self._slot_scatter = S
        self._SrT = np.ascontiguousarray(S[:len(rot)].T)   # (nc, nr), (nc, nt): slot twists onto coordinates
        self._StT = np.ascontiguousarray(S[len(rot):].T)
        self._ellipsoids = [j for j, st in enumerate(self.steps) if st.radii is not None]
        self._mobilities = [(j, st.mobility, np.array(st.coords, dtype=int))
                            for j, st in enumerate(self.steps) if st.mobility is not None]
        for j, _, _ in self._mobilities:
            if self.steps[j].reversed:  # OpenSim builds these from the parent frame's body outward only
                raise ModelError(f"joint {self.steps[j].name!r}: a {type(self.steps[j].mobility).__name__[:-8]}"
                                 "Joint's child body is nearer ground than its parent; osimlite (like OpenSim's "
                                 "implementation) evaluates it only from parent to child")
        pos = self._rot_pos
        self._pos_groups = (np.flatnonzero(pos == 0), np.flatnonzero(pos == 1), np.flatnonzero(pos == 2))

    def _slot_values(self, Q: np.ndarray, jac: bool):
        T = Q.shape[0]
        n = len(self._slot_step)
        F = np.empty((T, n))
        dF = np.empty((T, n)) if jac else None
        li, lc, la, lb = self._lin
        if li.size:
            F[:, li] = Q[:, lc] * la + lb
            if jac:
                dF[:, li] = la
        ci, cv = self._const
        if ci.size:
            F[:, ci] = cv
            if jac:
                dF[:, ci] = 0.0
        if self._splines is not None:
            sp = self._splines
            v, d = sp(Q[:, sp.coords], jac)
            F[:, sp.slots] = v
            if jac:
                dF[:, sp.slots] = d
        for i, c, fn in self._other:
            q = Q[:, c]
            if jac and hasattr(fn, "value_and_derivative"):
                F[:, i], dF[:, i] = fn.value_and_derivative(q)
                continue
            F[:, i] = fn.value(q)
            if jac:
                dF[:, i] = fn.derivative(q)
        return F, dF

    def _compile_levels(self) -> None:
        """Constant per-joint data for the batched chain: every joint's F and M frames stacked
        (with the joints whose R_PF, R_BM, p_BM are not identity / zero listed, so that only
        those pay for the products), the joints grouped by tree depth (one batched product per
        depth level; only the first level hangs on ground)."""
        ns, nb = len(self.steps), self.nb
        st = self.steps
        self._RPF = np.array([s.R_PF for s in st]).reshape(ns, 3, 3)
        self._pPF = np.array([s.p_PF for s in st]).reshape(ns, 3)
        self._RBM = np.array([s.R_BM for s in st]).reshape(ns, 3, 3)
        self._pBM = np.array([s.p_BM for s in st]).reshape(ns, 3)
        self._RBMt = np.swapaxes(self._RBM, 1, 2).copy()
        self._nzPF = np.array([j for j, s in enumerate(st) if not s.R_PF_is_I], dtype=int)
        self._nzBM = np.array([j for j, s in enumerate(st) if not s.R_BM_is_I], dtype=int)
        self._nzpBM = np.array([j for j, s in enumerate(st) if np.any(s.p_BM)], dtype=int)
        self._rev_idx = np.array([j for j, s in enumerate(st) if s.reversed], dtype=int)
        self._known = np.array([nb if s.known == GROUND else s.known for s in st], dtype=int)
        self._on_ground = np.flatnonzero(self._known == nb)
        self._off_ground = np.flatnonzero(self._known != nb)
        moving = np.array([s.moving for s in st], dtype=int)
        depth = np.zeros(ns, dtype=int)
        body_depth = {GROUND: 0}
        for j, s in enumerate(st):
            depth[j] = body_depth[s.known] + 1
            body_depth[s.moving] = depth[j]
        levels = [np.flatnonzero(depth == d) for d in range(1, depth.max() + 1)] if ns else []
        self._levels = [(lv, self._known[lv], moving[lv], bool(np.all(self._known[lv] == nb))) for lv in levels]

    def evaluate(self, Q, twists: bool = False):
        """Body poses in ground for coordinates ``Q`` (T, n_coords).

        Returns R (T, nb, 3, 3) and p (T, nb, 3) (X_GB of each body) and, with ``twists``,
        Xi (T, 6, nc): for each coordinate c the ground-frame twist (ω_c; v0_c) such that a
        point x fixed in any body moved by c has ∂x/∂q_c = v0_c + ω_c × x.
        (Computed frames last by :meth:`_evaluate_soa`, then transposed.)
        """
        Q = self._check_q(Q)
        T = Q.shape[0]
        out = self._evaluate_soa(Q, twists)
        R, p = _from_soa_n(out[0], T), _from_soa_n(out[1], T)
        if not twists:
            return R, p
        return R, p, np.ascontiguousarray(np.transpose(out[2][..., :T], (2, 1, 0)))

    def _check_q(self, Q) -> np.ndarray:
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != self.n_coords:
            raise ModelError(f"coordinates must have shape (T, {self.n_coords}), got {Q.shape}")
        return Q

    def _evaluate_soa(self, Q: np.ndarray, twists: bool = False):
        """:meth:`evaluate` with the frames on the last axis, of length n = _soa_length(T)
        (the padded frames are the pose with every slot value 0): R (nb, 3, 3, n), p (nb, 3, n)
        and, with ``twists``, Xi (nc, 6, n).

        Every joint's local transform X_PB = X_PF·X_FM(q)·X_BM⁻¹ (inverted for a reversed
        joint) is computed for all joints at once; the chain is then composed one tree-depth
        level at a time (all joints of a level in one batched product). With the frames last,
        every 3 × 3 product of many joints and frames is a few vectorised operations over long
        frame vectors (NumPy's matmul loops over the matrices one by one: ~10× slower at
        hundreds of frames).
        """
        T, nc = Q.shape
        ns, nr, nb = len(self.steps), self._nr, self.nb
        n = _soa_length(T)
        F, dF = self._slot_values(Q, twists)
        multi = self._multi_values(Q, F, dF, twists)  # -- hook (models branch)
        Fs = _to_soa(F, (1, 0), n)                                                     # (slots, n)
        dFs = _to_soa(dF, (1, 0), n) if twists else None
        # all rotation slots at once (Rodrigues), then R_FM = R1 R2 R3 for every joint
        # R = I + sin θ K + (1 − cos θ) K²: each slot's 9 entries are its (9, 3) basis [I | K | K²]
        # times (1, sin θ, 1 − cos θ), one stacked matrix product for all slots
        V = np.empty((nr, 3, n))
        V[:, 0] = 1.0
        np.sin(Fs[:nr], out=V[:, 1])
        np.cos(Fs[:nr], out=V[:, 2])
        np.subtract(1.0, V[:, 2], out=V[:, 2])
        Rall = np.empty((nr + 1, 3, 3, n))
        np.matmul(self._rot_basis, V, out=Rall[:nr].reshape(nr, 9, n))
        Rall[nr] = _EYE_T
        idx, j2, j3 = self._rot_idx, self._rot2, self._rot3
        R1 = Rall[idx[:, 0]]
        R12 = R1.copy() if j2.size else R1          # products only for joints with 2 or 3 rotations
        if j2.size:
            R12[j2] = _mul33(R1[j2], Rall[idx[j2, 1]])
        RFM = R12.copy() if j3.size else R12
        if j3.size:
            RFM[j3] = _mul33(R12[j3], Rall[idx[j3, 2]])
        pFM = (self._tra_AT @ Fs[nr:]).reshape(ns, 3, n)
        for j in self._ellipsoids:  # EllipsoidJoint: p = radii * (M's z axis in F)
            pFM[j] = self.steps[j].radii[:, None] * RFM[j, :, 2]
        mob_out = self._mobility_transforms(Q, RFM, pFM, twists)  # -- hook (models branch)
        # local transforms of every joint, X_PB = X_PF X_FM X_BM^-1: R = R_PF R_FM R_BMᵀ,
        # p = p_PF + R_PF p_FM − R p_BM (products only for the joints whose constants need them)
        nzPF, nzBM, nzpBM, ri = self._nzPF, self._nzBM, self._nzpBM, self._rev_idx
        pM = self._pPF[..., None] + pFM                                                # M's origin in P
        Rloc = RFM.copy() if (nzPF.size or nzBM.size or ri.size) else RFM
        if nzPF.size:
            Rloc[nzPF] = np.einsum("sik,skjT->sijT", self._RPF[nzPF], RFM[nzPF])
            pM[nzPF] = self._pPF[nzPF, :, None] + np.einsum("sij,sjT->siT", self._RPF[nzPF], pFM[nzPF])
        if nzBM.size:
            Rloc[nzBM] = np.einsum("sikT,skj->sijT", Rloc[nzBM], self._RBMt[nzBM])
        ploc = pM
        if nzpBM.size:
            ploc = pM.copy()
            ploc[nzpBM] -= np.einsum("sijT,sj->siT", Rloc[nzpBM], self._pBM[nzpBM])
        if ri.size:  # reversed joints: the known body is B, X_BP = X_PB^-1
            Rt = np.swapaxes(Rloc[ri], 1, 2)
            Rloc[ri] = Rt
            if ploc is pM:
                ploc = pM.copy()
            ploc[ri] = -np.einsum("sijT,sjT->siT", Rt, ploc[ri])
        # the chain on [R | p] (3 × 4): X_GB = R_GK·[R_loc | p_loc] + [0 | p_GK], one product per level
        Xl = np.empty((ns, 3, 4, n))
        Xl[:, :, :3] = Rloc
        Xl[:, :, 3] = ploc
        Xb = np.empty((nb, 3, 4, n))
        for lv, kn, mv, from_ground in self._levels:   # only the first level hangs on ground
            if from_ground:
                Xb[mv] = Xl[lv]
            else:
                Xk = Xb[kn]
                Xn = _mul33(Xk[:, :, :3], Xl[lv])
                Xn[:, :, 3] += Xk[:, :, 3]
                Xb[mv] = Xn
        Rb, pb = Xb[:, :, :3], Xb[:, :, 3]
        if not twists:
            return Rb, pb
        # F in ground (R_GF) and M's origin in ground (p_GM) of every joint
        g, ng, kng = self._on_ground, self._off_ground, self._known[self._off_ground]
        Rk = np.empty((ns, 3, 3, n))
        pk = np.empty((ns, 3, n))
        Rk[ng], pk[ng] = Rb[kng], pb[kng]
        Rk[g], pk[g] = _EYE_T, 0.0
        RGF = Rk
        if nzPF.size:
            RGF = Rk.copy()
            RGF[nzPF] = np.einsum("sikT,skj->sijT", Rk[nzPF], self._RPF[nzPF])
        pGM = pk + np.einsum("sijT,sjT->siT", Rk, pM)
        if ri.size:  # reversed: the known body is B, R_GF = R_GB R_BM R_FMᵀ, p_GM = p_GB + R_GB p_BM
            if RGF is Rk:
                RGF = Rk.copy()
            RGF[ri] = np.einsum("sikT,sjkT->sijT", np.einsum("sikT,skj->sijT", Rk[ri], self._RBM[ri]), RFM[ri])
            pGM[ri] = pk[ri] + np.einsum("sijT,sj->siT", Rk[ri], self._pBM[ri])
        # slot twists in F: rotation slots ω_F = f'·(R1…R_{k-1})â, translation slots ∂p = f'·â
        WF = np.empty((nr, 3, n))
        st_r, ax_r = self._slot_step[:nr], self._slot_axis[:nr]
        p0, p1, p2 = self._pos_groups
        WF[p0] = ax_r[p0, :, None]
        if p1.size:
            WF[p1] = np.einsum("sijT,sj->siT", R1[st_r[p1]], ax_r[p1])
        if p2.size:
            WF[p2] = np.einsum("sijT,sj->siT", R12[st_r[p2]], ax_r[p2])
        WF *= dFs[:nr, None, :]
        PFt = dFs[nr:, None, :] * self._slot_axis[nr:, :, None]                        # (nt, 3, n)
        w_r = _mulv(RGF[st_r], WF)                                                      # (nr, 3, n) in ground
        v_r = -_cross_soa(w_r, pGM[st_r])
        for j in self._ellipsoids:  # the ellipsoid's M origin also moves with its rotations
            sel = np.flatnonzero(st_r == j)
            dpe = self.steps[j].radii[:, None] * _cross_soa(WF[sel], RFM[j, None, :, 2])
            v_r[sel] += np.einsum("ijT,sjT->siT", RGF[j], dpe)
        v_t = _mulv(RGF[self._slot_step[nr:]], PFt)                                     # (nt, 3, n)
        nt = v_t.shape[0]
        Xi = np.empty((nc, 6, n))
        Xi[:, :3] = (self._SrT @ w_r.reshape(nr, 3 * n)).reshape(nc, 3, n)
        Xi[:, 3:] = (self._SrT @ v_r.reshape(nr, 3 * n) + self._StT @ v_t.reshape(nt, 3 * n)).reshape(nc, 3, n)
        self._mobility_twists(Xi, mob_out, RGF, pGM, n)  # -- hook (models branch)
        self._multi_twists(Xi, multi, w_r, v_r, v_t, n)  # -- hook (models branch)
        return Rb, pb, Xi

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

    def _multi_twists(self, Xi, multi, w_r, v_r, v_t, n):
        """Scatter the unit-f twists of multi-coordinate slots onto their coordinates: ξ_c += ξ_slot ∂f/∂q_c
        (frames last: Xi (nc, 6, n), slot twists (slots, 3, n))."""
        nr = self._nr
        for i, cols, G in multi:
            Gs = _to_soa(G, (1, 0), n)[:, None, :]                                      # (k, 1, n)
            if i < nr:
                Xi[cols, :3] += w_r[i] * Gs
                Xi[cols, 3:] += v_r[i] * Gs
            else:
                Xi[cols, 3:] += v_t[i - nr] * Gs

    # -- hook (models branch): joints with their own X_FM(q) (osimlite/model/joints.py) -------------
    def _mobility_transforms(self, Q, RFM, pFM, twists):
        """Overwrite RFM (ns, 3, 3, n) / pFM (ns, 3, n) of the joints evaluated by a mobility
        object; their F-frame twists (frames first, as the mobility returns them)."""
        out = []
        T = Q.shape[0]
        for j, mob, cols in self._mobilities:
            res = mob.evaluate(Q[:, cols], twists)
            RFM[j, ..., :T] = np.transpose(res[0], (1, 2, 0))
            pFM[j, :, :T] = res[1].T
            if twists:
                out.append((j, cols, res[2], res[3]))
        return out

    def _mobility_twists(self, Xi, mob_out, RGF, pGM, n):
        """Ground twists (ω; v0 = R_GF·∂p − ω × p_GM) of those joints' coordinates, added to Xi (nc, 6, n)."""
        for j, cols, W, D in mob_out:
            sign = -1.0 if self.steps[j].reversed else 1.0
            w = np.einsum("ijT,kjT->kiT", RGF[j], _to_soa(W, (1, 2, 0), n))
            v = np.einsum("ijT,kjT->kiT", RGF[j], _to_soa(D, (1, 2, 0), n)) - _cross_soa(w, pGM[j, None])
            Xi[cols, :3] += sign * w
            Xi[cols, 3:] += sign * v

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

    def _marker_points_soa(self, Rb: np.ndarray, pb: np.ndarray, idx=None) -> np.ndarray:
        """(m, 3, n) ground positions of the markers ``idx`` (all if None), frames last, from
        frames-last body poses Rb (nb, 3, 3, n), pb (nb, 3, n): x = R_b r + p_b."""
        bodies = self.marker_body if idx is None else self.marker_body[idx]
        offs = self.marker_offset if idx is None else self.marker_offset[idx]
        ng = bodies != GROUND
        if ng.all():
            return np.einsum("mikT,mk->miT", Rb[bodies], offs) + pb[bodies]
        out = np.empty((len(bodies), 3, Rb.shape[-1]))
        out[~ng] = offs[~ng][:, :, None]
        b = bodies[ng]
        out[ng] = np.einsum("mikT,mk->miT", Rb[b], offs[ng]) + pb[b]
        return out

    def _marker_points(self, R, p, idx=None):
        """(T, m, 3) ground positions of the markers ``idx`` (all if None) from body poses R
        (T, nb, 3, 3), p (T, nb, 3) as :meth:`evaluate` returns them."""
        T = R.shape[0]
        n = _soa_length(T)
        return _from_soa_n(self._marker_points_soa(_to_soa(R, (1, 2, 3, 0), n), _to_soa(p, (1, 2, 0), n), idx), T)

    def marker_positions(self, Q, markers=None) -> np.ndarray:
        """(..., n_markers, 3) marker positions in ground (m); ``markers`` = optional index array."""
        Q2, single = self._as2d(Q)
        Q2 = self._check_q(Q2)
        Rb, pb = self._evaluate_soa(Q2)
        X = _from_soa_n(self._marker_points_soa(Rb, pb, markers), Q2.shape[0])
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
        T = Q.shape[0]
        n = _soa_length(T)   # frames axis (padded: see _soa_length)
        if evaluated is None:
            Rs, ps, Xis = self._evaluate_soa(self._check_q(Q), twists=True)
        else:
            Rs, ps, Xis = (_to_soa(a, ax, n) for a, ax in zip(evaluated, ((1, 2, 3, 0), (1, 2, 0), (2, 1, 0))))
        X = _from_soa_n(self._marker_points_soa(Rs, ps, markers), T)
        m = X.shape[1]
        e = np.where(weights[..., None] > 0, X - observed, 0.0)
        e[~np.isfinite(e)] = 0.0
        cost = 0.5 * np.einsum("tm,tmi,tmi->t", weights, e, e)
        basis = self._moment_basis(markers, coords)
        mb, nu, cu = basis["bodies"], basis["n_subtrees"], basis["subtree_of"]
        nmb = len(mb)
        xi = Xis if coords is None else Xis[coords]                                       # (k, 6, n)
        k = xi.shape[0]
        # per-body moments of the markers, frames last: E = Σ w e, RM = R Σ w r eᵀ
        we = _to_soa(weights[..., None] * e, (1, 2, 0), n)                              # (m, 3, n)
        G2 = (basis["A2"] @ we.reshape(m, 3 * n)).reshape(nmb, 4, 3, n)
        Rb, pb = Rs[mb], ps[mb]                                                           # (nmb, 3, 3, n), (nmb, 3, n)
        E = G2[:, 0]
        P = np.einsum("bikT,bkjT->bijT", Rb, G2[:, 1:]) + pb[:, :, None] * E[:, None]    # Σ w x eᵀ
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
        np.add(np.einsum("bikT,bkT->biT", Rb, G1[:, 1:4]), W[:, None] * pb, out=S1)
        Mb[:, 4:7] = E
        RL = np.einsum("bikT,bkjT->bijT", Rb, G1[:, 4:10][:, _SYM_FULL])
        h = S1 - 0.5 * W[:, None] * pb
        S2 = np.einsum("bikT,bjkT->bijT", RL, Rb) + h[:, :, None] * pb[:, None] + pb[:, :, None] * h[:, None]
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
