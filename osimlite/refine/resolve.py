"""Warm IK re-solves after every marker moved a little: the gradient method's evaluations and the
validation trials' tracking.

:class:`NewtonResolve` runs chord-Newton iterations z ← z − P⁻¹∇J(z) on a
:class:`~osimlite.ik.solver.BatchSolver`'s frames, P the Newton Hessian H_GN + C (the solver's
Gauss-Newton Hessian plus the markers' residual curvature: nearly the exact Hessian of J) of a
nearby solution, kept while the re-solves converge in a few iterations. Each frame stops when its
step is below the solver's ``xtol`` (the step then not taken), as
:meth:`BatchSolver.warm_resolve`; a frame that does not converge is finished by the solver's LM.
With the Gauss-Newton inverse that ``warm_resolve`` keeps, the same re-solves took up to 12
iterations; with P, 2–5. The inverse also preconditions the gradient's adjoint systems
(:meth:`osimlite.refine.objective.TrialTerm.gradient`), and the gradient at each converged frame
(from its last, untaken step) is kept for them.
"""
from __future__ import annotations

import numpy as np

from ..ik.solver import BatchSolver
from ..ik.threads import single_blas_thread

#: δ_t = NULL_SPACE_RTOL·trace(H_GN) regularises P (a direction IK leaves free: amputee models,
#: knee flexion against a free socket with no marker between them; see TrialTerm)
NULL_SPACE_RTOL = 1e-9


def newton_inverse(solver: BatchSolver, Z: np.ndarray) -> np.ndarray:
    """(T, nz, nz) inverse of P = H_GN + C at ``Z`` (all the solver's frames), regularised by
    δ_t = 1e-9·trace(H_GN); where some frame's P is not positive definite, every frame's
    eigenvalues are taken by magnitude and floored at 1e-9·λ_max instead. A frame whose Hessian
    is not finite gets the pseudo-inverse of its Gauss-Newton Hessian."""
    frames = np.arange(len(Z))
    _, _, H, C = solver.normal_equations(Z, frames, curvature=True)
    P = H + C
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    nz = P.shape[-1]
    try:   # the usual case: P positive definite in every frame (Cholesky succeeds)
        delta = NULL_SPACE_RTOL * np.maximum(np.trace(H, axis1=1, axis2=2), 1e-300)
        Pd = P + delta[:, None, None] * np.eye(nz)
        np.linalg.cholesky(Pd)
        Pinv = np.linalg.inv(Pd)
    except np.linalg.LinAlgError:   # some frame indefinite or singular: eigenvalues by magnitude, floored
        w, V = np.linalg.eigh(np.nan_to_num(P))
        a = np.abs(w)
        a = np.maximum(a, NULL_SPACE_RTOL * np.maximum(a.max(axis=1), 1e-300)[:, None])
        Pinv = (V / a[:, None, :]) @ np.swapaxes(V, 1, 2)
    if not np.isfinite(Pinv).all():
        bad = ~np.isfinite(Pinv).all(axis=(1, 2))
        Pinv[bad] = np.linalg.pinv(np.nan_to_num(H[bad]))
    return Pinv


def chord(solver: BatchSolver, Hinv: np.ndarray, Z0: np.ndarray, frames: np.ndarray, max_iterations: int = 12,
          xtol: float | None = None):
    """:meth:`BatchSolver.newton_resolve` (z ← z − H₀⁻¹∇J(z); a frame is done when its step is
    below ``xtol``, the step then not taken; a non-finite step or one over ``max_step`` leaves the
    frame unconverged, for the LM), that also returns ∇J at each converged frame's point.
    ``xtol``: instead of the solver's. Returns (Z, converged mask, iterations, ∇J (T, nz), NaN
    where not converged)."""
    opt = solver.options
    xtol = opt.xtol if xtol is None else xtol
    pr = solver.problem
    Z = Z0.copy()
    G = np.full(Z.shape, np.nan)
    conv = np.zeros(len(Z), dtype=bool)
    active = np.arange(len(Z))
    it = 0
    solver.chord_active = []    # frames still iterating after each iteration
    for it in range(1, max_iterations + 1):
        _, g, _ = solver.normal_equations(Z[active], frames[active], hessian=False)
        step = -np.einsum("tij,tj->ti", Hinv[active], g)
        size = np.abs(step).max(axis=1)
        small = size <= xtol
        keep = ~small & np.isfinite(size) & (size <= opt.max_step)
        G[active[small]] = g[small]
        conv[active[small]] = True
        move = active[keep]
        Z[move] = np.minimum(np.maximum(Z[move] + step[keep], pr.lower), pr.upper)
        active = active[keep]
        solver.chord_active.append(active.size)
        if active.size == 0:
            break
    return Z, conv, it, G


class NewtonResolve:
    """Warm re-solves of one solver's frames with a kept Newton inverse (module docstring)."""

    #: a re-solve in which more than STALE_FRACTION of the frames need more iterations than
    #: STALE_ITERATIONS marks the inverse stale (recomputed at its solution)
    STALE_ITERATIONS = 3
    STALE_FRACTION = 0.05
    MAX_ITERATIONS = 12

    def __init__(self, solver: BatchSolver):
        self.solver = solver
        self.Pinv: np.ndarray | None = None
        self.stale = True
        self.g_at: tuple[np.ndarray, np.ndarray] | None = None   # (Z, ∇J at Z) of the last re-solve

    def inverse(self, Z: np.ndarray) -> np.ndarray:
        """Recompute the Newton inverse at ``Z``."""
        self.Pinv = newton_inverse(self.solver, Z)
        self.stale = False
        return self.Pinv

    def __call__(self, Z_base: np.ndarray, xtol: float | None = None) -> np.ndarray:
        """Re-solve every frame from ``Z_base`` at the model's current markers; returns Z (also
        the solver's ``Z``). ``xtol``: the chord iterations' step tolerance instead of the
        solver's (the LM fallback keeps the solver's)."""
        s = self.solver
        s.refresh()
        frames = np.arange(len(Z_base))
        self.g_at = None
        with single_blas_thread():
            if self.stale or self.Pinv is None or self.Pinv.shape[0] != len(Z_base):
                self.inverse(Z_base)
            Z, conv, its, g = chord(s, self.Pinv, Z_base, frames, self.MAX_ITERATIONS, xtol)
            late = s.chord_active[self.STALE_ITERATIONS - 1] if its >= self.STALE_ITERATIONS else 0
            if late > self.STALE_FRACTION * len(Z_base) or not conv.all():
                self.stale = True
            if not conv.all():
                bad = np.flatnonzero(~conv)
                Z[bad] = s._lm(Z_base[bad], bad, warm=True)
            else:
                self.g_at = (Z, g)
            if self.stale and np.isfinite(Z).all():  # recomputed here, at the new solution, rather than at
                self.inverse(Z)                       # the next start: the adjoint at Z uses it too
        s.Z = Z
        return Z
