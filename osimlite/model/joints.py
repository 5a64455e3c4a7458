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

__all__ = ["SPECIAL_JOINTS", "ScapulothoracicMobility", "mobility_for"]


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


SPECIAL_JOINTS = ("ScapulothoracicJoint",)


def mobility_for(joint) -> ScapulothoracicMobility | None:
    """The mobility object of a :class:`osimlite.model.model.Joint` of a type listed in
    ``SPECIAL_JOINTS`` (None for every other joint, evaluated from its axes)."""
    if joint.kind != "ScapulothoracicJoint":
        return None
    prm = joint.params or {}
    try:
        return ScapulothoracicMobility(prm["radii"], prm["winging_origin"], prm["winging_direction"])
    except KeyError as exc:
        raise ModelError(f"ScapulothoracicJoint {joint.name!r} lacks parameter {exc}") from None
