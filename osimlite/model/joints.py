"""Joint types whose motion is not a CustomJoint-style product of axis rotations and translations.

:mod:`osimlite.model.kinematics` evaluates every joint from "slots" (up to three successive
rotations about fixed axes and three translations). A joint here instead supplies its own
X_FM(q) and the derivatives of X_FM with respect to each of its coordinates; kinematics calls
it through one hook (``Kinematics._mobility_*``). Conventions as in ``kinematics.py``: F is the
joint's parent frame, M its child frame, X_FM = (R_FM, p_FM) the pose of M in F.

``evaluate(q)`` with ``q`` (T, k) the joint's coordinates returns R_FM (T, 3, 3), p_FM (T, 3)
and, with ``twists``, ω (T, k, 3) and ∂p (T, k, 3), both in F: for a point y fixed in M,
∂(p_FM + R_FM y)/∂q_c = ∂p_c + ω_c × (R_FM y).
"""
from __future__ import annotations

import numpy as np

from ..errors import ModelError

__all__ = ["SPECIAL_JOINTS", "ConstantCurvatureMobility", "ScapulothoracicMobility", "mobility_for"]


def _rot_xyz(q: np.ndarray) -> np.ndarray:
    """(T, 3, 3) body-fixed X-Y-Z rotation Rx(q0)·Ry(q1)·Rz(q2)."""
    cx, cy, cz = np.cos(q[:, 0]), np.cos(q[:, 1]), np.cos(q[:, 2])
    sx, sy, sz = np.sin(q[:, 0]), np.sin(q[:, 1]), np.sin(q[:, 2])
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = cy * cz
    R[:, 0, 1] = -cy * sz
    R[:, 0, 2] = sy
    R[:, 1, 0] = sx * sy * cz + cx * sz
    R[:, 1, 1] = -sx * sy * sz + cx * cz
    R[:, 1, 2] = -sx * cy
    R[:, 2, 0] = -cx * sy * cz + sx * sz
    R[:, 2, 1] = cx * sy * sz + sx * cz
    R[:, 2, 2] = cx * cy
    return R


def _rodrigues(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotation by ``angle`` (T,) about the unit ``axis`` (3,)."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle), np.cos(angle)
    return np.eye(3) + s[:, None, None] * K + (1.0 - c)[:, None, None] * (K @ K)


class ScapulothoracicMobility:
    """OpenSim's ScapulothoracicJoint (Seth et al. 2016), as ``ScapulothoracicJoint::
    extendAddToSystem`` builds it from three Simbody mobilizers:

    1. an Ellipsoid mobilizer (coordinates 1–3: abduction, elevation, upward rotation; body-fixed
       X-Y-Z angles, its M origin on the ellipsoid at radii ⊙ (M's z axis)) whose F frame is the
       joint's parent frame turned by Rz(π/2), whose M frame sits at Rz(π/2) in the intermediate
       body, and whose radii are ``thoracic_ellipsoid_radii_x_y_z`` reordered (y, x, z);
    2. a Pin (coordinate 4: winging) about d = (−sin w, cos w, 0) through the point
       (o_x, o_y, 0) of the intermediate body, w = ``scapula_winging_axis_direction``,
       o = ``scapula_winging_axis_origin``;
    3. a Weld of the child frame.

    Hence X_FM = Rz(π/2)·E(q₁,q₂,q₃)·Rz(π/2)ᵀ·P(q₄), with P the rotation by q₄ about the line
    (o, d) (the Pin's frames are the same transform on both sides, so only its z axis d matters).
    """

    n_coords = 4

    def __init__(self, radii, winging_origin, winging_direction: float):
        radii = np.asarray(radii, float).reshape(3)
        self.radii = np.array([radii[1], radii[0], radii[2]])
        self.Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # Rz(π/2)
        w = float(winging_direction)
        self.d = np.array([-np.sin(w), np.cos(w), 0.0])
        o = np.asarray(winging_origin, float).reshape(2)
        self.o = np.array([o[0], o[1], 0.0])

    def evaluate(self, q: np.ndarray, twists: bool = False):
        q = np.asarray(q, float)
        T = q.shape[0]
        Rz = self.Rz
        RE = _rot_xyz(q[:, :3])
        zE = RE[:, :, 2]
        RV = Rz @ RE @ Rz.T                                         # intermediate frame V in F
        pV = (self.radii * zE) @ Rz.T
        Rw = _rodrigues(self.d, q[:, 3])
        pw = self.o - Rw @ self.o                                   # rotation about the line through o
        R = RV @ Rw
        p = pV + np.einsum("tij,tj->ti", RV, pw)
        if not twists:
            return R, p
        # ω of the ellipsoid's angles in its F frame: x, Rx(q1)·y, Rx(q1)Ry(q2)·z (= columns of partial products)
        c1, s1 = np.cos(q[:, 0]), np.sin(q[:, 0])
        wE = np.zeros((T, 3, 3))
        wE[:, 0, 0] = 1.0
        wE[:, 1, 1], wE[:, 1, 2] = c1, s1
        c2, s2 = np.cos(q[:, 1]), np.sin(q[:, 1])
        # Rx(q1)·Ry(q2)·z = (s2, −s1·c2, c1·c2)
        wE[:, 2, 0], wE[:, 2, 1], wE[:, 2, 2] = s2, -s1 * c2, c1 * c2
        W = np.empty((T, 4, 3))
        D = np.empty((T, 4, 3))
        Rpw = np.einsum("tij,tj->ti", RV, pw)                        # V's contribution to p, in F
        for k in range(3):
            wk = wE[:, k]
            dz = np.cross(wk, zE)
            W[:, k] = wk @ Rz.T
            D[:, k] = (self.radii * dz) @ Rz.T + np.cross(W[:, k], Rpw)
        W[:, 3] = np.einsum("tij,j->ti", RV, self.d)
        D[:, 3] = np.einsum("tij,tj->ti", RV, -np.cross(self.d, Rw @ self.o))
        return R, p, W, D


class ConstantCurvatureMobility:
    """OpenSim's ConstantCurvatureJoint (4.6, ``ConstantCurvatureJoint::getTransform``): a segment
    of length L bending with constant curvature, e.g. a spine. With a = clamp(q + neutral) (the
    coordinates in the joint's order x, z, y; each clamped to ±(π/2 − 0.01) rad, as OpenSim does):

    * R_FM = the body-fixed X-Z-Y rotation of the angles a;
    * with u = R_FM's y column = (−sin a_z, cos a_x cos a_z, sin a_x cos a_z) and s = √(u_x² + u_z²):
      if 0.001 ≤ s ≤ 0.999, θ = asin s, r = L/θ and p_FM = (r(1 − cos θ)·u_x/s, r·s, r(1 − cos θ)·u_z/s)
      (the end of an arc of length L leaving along F's y axis); otherwise p_FM = R_FM·(0, L, 0).

    (``extendInitStateFromProperties`` also calls ``setClamped(true)`` on the three coordinates,
    but measured in OpenSim 4.6 they stay unclamped — ``getClamped`` is false and values outside
    the range are kept — so, as there, only the joint's own ±(π/2 − 0.01) clamp applies.)

    The derivatives are taken by complex step (every step above is analytic, the branch is decided
    on the real part): exact to round-off, ∂f/∂q_c = Im f(a + i·h·e_c)/h with h = 1e-30. A
    coordinate held at a clamp has zero derivative.
    """

    n_coords = 3
    BOUND = np.pi / 2 - 0.01
    _H = 1e-30

    def __init__(self, neutral, length: float):
        self.neutral = np.asarray(neutral, float).reshape(3)
        self.length = float(length)

    def _transform(self, a: np.ndarray):
        """R (T, 3, 3), p (T, 3) at angles a (T, 3) — real or complex (complex step)."""
        cx, sx = np.cos(a[:, 0]), np.sin(a[:, 0])
        cz, sz = np.cos(a[:, 1]), np.sin(a[:, 1])
        cy, sy = np.cos(a[:, 2]), np.sin(a[:, 2])
        R = np.empty(a.shape[:1] + (3, 3), dtype=a.dtype)
        R[:, 0, 0] = cy * cz
        R[:, 1, 0] = sx * sy + cx * cy * sz
        R[:, 2, 0] = -cx * sy + cy * sx * sz
        R[:, 0, 1] = -sz
        R[:, 1, 1] = cx * cz
        R[:, 2, 1] = cz * sx
        R[:, 0, 2] = cz * sy
        R[:, 1, 2] = -cy * sx + cx * sy * sz
        R[:, 2, 2] = cx * cy + sx * sy * sz
        ux, uz = -sz, cz * sx
        s = np.sqrt(ux * ux + uz * uz)
        L = self.length
        straight = (s.real < 0.001) | (s.real > 0.999)
        p = np.empty(a.shape[:1] + (3,), dtype=a.dtype)
        p[straight] = L * R[straight, :, 1]
        b = ~straight
        if b.any():
            sb = s[b]
            theta = np.arcsin(sb)
            r = L / theta
            h = r - r * np.cos(theta)
            p[b, 0] = h * ux[b] / sb
            p[b, 1] = r * sb
            p[b, 2] = h * uz[b] / sb
        return R, p

    def evaluate(self, q: np.ndarray, twists: bool = False):
        raw = np.asarray(q, float) + self.neutral
        a = np.clip(raw, -self.BOUND, self.BOUND)
        R, p = self._transform(a)
        if not twists:
            return R, p
        T = a.shape[0]
        W = np.zeros((T, 3, 3))
        D = np.zeros((T, 3, 3))
        free = np.abs(raw) < self.BOUND      # a clamped angle does not move the joint
        for c in range(3):
            ac = a.astype(complex)
            ac[:, c] += 1j * self._H
            Rc, pc = self._transform(ac)
            dR = Rc.imag / self._H           # ∂R/∂q_c = [ω_c]× R
            Om = dR @ np.swapaxes(R, 1, 2)
            w = 0.5 * np.stack([Om[:, 2, 1] - Om[:, 1, 2], Om[:, 0, 2] - Om[:, 2, 0], Om[:, 1, 0] - Om[:, 0, 1]], axis=1)
            W[:, c] = np.where(free[:, c, None], w, 0.0)
            D[:, c] = np.where(free[:, c, None], pc.imag / self._H, 0.0)
        return R, p, W, D


SPECIAL_JOINTS = ("ScapulothoracicJoint", "ConstantCurvatureJoint")


def mobility_for(joint):
    """The mobility object of a :class:`osimlite.model.model.Joint` of a type listed in
    ``SPECIAL_JOINTS`` (None for every other joint, evaluated from its axes)."""
    if joint.kind not in SPECIAL_JOINTS:
        return None
    prm = joint.params or {}
    try:
        if joint.kind == "ConstantCurvatureJoint":
            return ConstantCurvatureMobility(prm["neutral"], prm["length"])
        return ScapulothoracicMobility(prm["radii"], prm["winging_origin"], prm["winging_direction"])
    except KeyError as exc:
        raise ModelError(f"{joint.kind} {joint.name!r} lacks parameter {exc}") from None
