"""Forward kinematics of an :class:`osimlite.Model`, vectorised over frames.

Conventions (``opensim-semantics.md`` §2): a transform X_AB = (R_AB, p_AB) gives frame
B's orientation and origin expressed in A. Each joint connects frame F (on base body
P) to frame M (on base body B):

    X_GB = X_GP · X_PF · X_FM(q) · X_BM⁻¹

or, when the child body is the one nearer ground (a reversed joint),
X_GP = X_GB · X_BM · X_FM(q)⁻¹ · X_PF⁻¹. For a CustomJoint (and every other joint type,
expressed as the same six axes) R_FM = R(â₁,f₁)·R(â₂,f₂)·R(â₃,f₃) (successive body-fixed
rotations, Rodrigues) and p_FM = f₄â₄ + f₅â₅ + f₆â₆ (along axes fixed in F).

Jacobian: for each body b and coordinate c we carry ω_bc (angular velocity of b in
ground per unit q̇_c) and v_bc (velocity of b's origin). A joint's own coordinate adds
ω = R_GF·Σᵢ fᵢ'(q)·(R₁…R_{i−1})âᵢ and, at a point x of the moving body,
v = R_GF·Σᵢ fᵢ'(q)âᵢ + ω × (x − o_M); a reversed joint adds the negated twist. A
marker at x on body b then has ∂x/∂q_c = v_bc + ω_bc × (x − o_b).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ModelError

GROUND = -1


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


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over axis -2 of ``a`` (..., 3, n) with ``b`` (..., 3) broadcast to (..., 3, n)."""
    ax, ay, az = a[..., 0, :], a[..., 1, :], a[..., 2, :]
    bx, by, bz = b[..., 0, None], b[..., 1, None], b[..., 2, None]
    return np.stack((ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx), axis=-2)


@dataclass
class _Axis:
    kind: str           # "r" or "t"
    axis: np.ndarray    # unit, in F
    K: np.ndarray       # skew(axis)
    K2: np.ndarray      # K @ K
    coord: int          # coordinate index, or -1 for a constant axis
    function: object    # None = Constant(0)
    const: float = 0.0  # value when coord == -1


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


class Kinematics:
    """The compiled kinematic tree of a model; evaluates poses and Jacobians for many frames."""

    def __init__(self, model):
        self.model = model
        self.n_coords = len(model.coordinates)
        self.body_index = {b.path: i for i, b in enumerate(model.bodies)}
        self.nb = len(model.bodies)
        self._frame_cache: dict[str, tuple[int, np.ndarray, np.ndarray]] = {}
        cidx = {c.name: i for i, c in enumerate(model.coordinates)}
        joints = []
        for j in model.joints:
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
                axes.append(_Axis(kind, a, K, K @ K, c, ax.function, const))
            coords = sorted({a.coord for a in axes if a.coord >= 0})
            joints.append((j, pb, bb, R_PF, p_PF, R_BM, p_BM, axes, coords))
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
                                       None if j.radii is None else np.asarray(j.radii, float)))
                    placed.add(pb if rev else bb)
                    remaining.remove(rec)
                    progress = True
            if not progress:
                names = ", ".join(repr(r[0].name) for r in remaining)
                raise ModelError(f"joints {names} are not connected to ground")
        self.steps = steps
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
            R1 = rotation_xyz(f.orientation)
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

    # ----------------------------------------------------------------- evaluation
    def _joint_transform(self, st: _Step, Q: np.ndarray, jac: bool):
        """R_FM (T,3,3), p_FM (T,3) and, with ``jac``, {coord: (ω_F (T,3), dp_F (T,3))}."""
        T = Q.shape[0]
        R = None
        p = np.zeros((T, 3))
        vals = []
        for ax in st.axes:
            if ax.coord < 0:
                f = np.full(T, ax.const)
                df = None
            else:
                q = Q[:, ax.coord]
                f = np.asarray(ax.function.value(q), float)
                df = np.asarray(ax.function.derivative(q), float) if jac else None
            if ax.kind == "r":
                s, c = np.sin(f), np.cos(f)
                Ri = np.eye(3) + s[:, None, None] * ax.K + (1.0 - c)[:, None, None] * ax.K2
                vals.append((ax, df, R))
                R = Ri if R is None else R @ Ri
            else:
                p += f[:, None] * ax.axis
                vals.append((ax, df, None))
        if R is None:
            R = np.broadcast_to(np.eye(3), (T, 3, 3))
        derivs: dict[int, list] = {}
        if st.radii is not None:  # EllipsoidJoint: p = radii * (M's z axis in F)
            p = st.radii * R[:, :, 2]
        if jac:
            for ax, df, Rprev in vals:
                if ax.coord < 0:
                    continue
                w, dp = derivs.setdefault(ax.coord, [np.zeros((T, 3)), np.zeros((T, 3))])
                if ax.kind == "r":
                    a = ax.axis if Rprev is None else Rprev @ ax.axis
                    w += df[:, None] * a
                else:
                    dp += df[:, None] * ax.axis
            if st.radii is not None:
                for c, (w, dp) in derivs.items():
                    dp += st.radii * np.cross(w, R[:, :, 2])
        return R, p, derivs

    def evaluate(self, Q, jacobian: bool = False):
        """Body poses in ground for coordinates ``Q`` (T, n_coords).

        Returns R (T, nb, 3, 3), p (T, nb, 3) and, with ``jacobian``, W (T, nb, 3, nc)
        and V (T, nb, 3, nc): body angular velocities and origin velocities in ground per
        unit rate of each coordinate.
        """
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != self.n_coords:
            raise ModelError(f"coordinates must have shape (T, {self.n_coords}), got {Q.shape}")
        T, nc = Q.shape
        Rb = np.empty((T, self.nb, 3, 3))
        pb = np.empty((T, self.nb, 3))
        if jacobian:
            W = np.zeros((T, self.nb, 3, nc))
            V = np.zeros((T, self.nb, 3, nc))
        eye = np.broadcast_to(np.eye(3), (T, 3, 3))
        zero = np.zeros((T, 3))
        for st in self.steps:
            if st.known == GROUND:
                Rk, pk = eye, zero
            else:
                Rk, pk = Rb[:, st.known], pb[:, st.known]
            R_FM, p_FM, derivs = self._joint_transform(st, Q, jacobian)
            if not st.reversed:
                R_GF = Rk @ st.R_PF
                p_GF = pk + Rk @ st.p_PF
                R_GM = R_GF @ R_FM
                p_GM = p_GF + np.einsum("tij,tj->ti", R_GF, p_FM)
                R = R_GM @ st.R_BM.T
                p = p_GM - R @ st.p_BM
                sign = 1.0
            else:
                R_GM = Rk @ st.R_BM
                p_GM = pk + Rk @ st.p_BM
                R_GF = R_GM @ np.swapaxes(R_FM, -1, -2)
                p_GF = p_GM - np.einsum("tij,tj->ti", R_GF, p_FM)
                R = R_GF @ st.R_PF.T
                p = p_GF - R @ st.p_PF
                sign = -1.0
            Rb[:, st.moving] = R
            pb[:, st.moving] = p
            if jacobian:
                if st.known != GROUND:
                    W[:, st.moving] = W[:, st.known]
                    V[:, st.moving] = V[:, st.known] + _cross(W[:, st.known], p - pk)
                r = p - p_GM
                for c, (w_F, dp_F) in derivs.items():
                    w = np.einsum("tij,tj->ti", R_GF, w_F)
                    v = np.einsum("tij,tj->ti", R_GF, dp_F) + np.cross(w, r)
                    W[:, st.moving, :, c] += sign * w
                    V[:, st.moving, :, c] += sign * v
        if jacobian:
            return Rb, pb, W, V
        return Rb, pb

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

    def _marker_points(self, R, p, idx=None):
        bodies = self.marker_body if idx is None else self.marker_body[idx]
        offs = self.marker_offset if idx is None else self.marker_offset[idx]
        T = R.shape[0]
        out = np.empty((T, len(bodies), 3))
        g = bodies == GROUND
        if g.any():
            out[:, g] = offs[g]
        ng = ~g
        if ng.any():
            bi = bodies[ng]
            out[:, ng] = p[:, bi] + np.einsum("tmij,mj->tmi", R[:, bi], offs[ng])
        return out

    def marker_positions(self, Q, markers=None) -> np.ndarray:
        """(..., n_markers, 3) marker positions in ground (m); ``markers`` = optional index array."""
        Q2, single = self._as2d(Q)
        R, p = self.evaluate(Q2)
        X = self._marker_points(R, p, markers)
        return X[0] if single else X

    def marker_positions_and_jacobian(self, Q, markers=None):
        """Positions (T, m, 3) and Jacobian (T, m, 3, nc) in ground for 2-D ``Q``."""
        Q = np.asarray(Q, dtype=float)
        R, p, W, V = self.evaluate(Q, jacobian=True)
        X = self._marker_points(R, p, markers)
        bodies = self.marker_body if markers is None else self.marker_body[markers]
        T = Q.shape[0]
        J = np.zeros((T, len(bodies), 3, self.n_coords))
        ng = bodies != GROUND
        if ng.any():
            bi = bodies[ng]
            r = X[:, ng] - p[:, bi]
            J[:, ng] = V[:, bi] + _cross(W[:, bi], r)
        return X, J

    def marker_jacobian(self, Q) -> np.ndarray:
        """(..., n_markers, 3, n_coords) ∂(marker position in ground)/∂q."""
        Q2, single = self._as2d(Q)
        _, J = self.marker_positions_and_jacobian(Q2)
        return J[0] if single else J
