"""The batched IK solver: every frame of an :class:`osimlite.ik.IKProblem` at once.

Levenberg–Marquardt on the Gauss–Newton normal equations (assembled from ground twists,
:meth:`Kinematics.marker_normal_equations`) with an SR1 estimate of the residual curvature;
frame 1 from the default pose, then coarse frames and cubic-spline guesses between them;
chord-Newton warm re-solves with a cached Hessian for small model changes (the refinement's
inner loop). See ``docs/ik.md``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..model.kinematics import GROUND as GROUND_BODY

if TYPE_CHECKING:  # the problem is built in osimlite.ik, which imports this module
    from .problem import IKProblem

@dataclass
class SolverOptions:
    """Stopping rules of the batched Levenberg-Marquardt (per frame)."""
    xtol: float = 1e-7         # max |step| (rad / m) of an accepted step (error ≲ 1e-8 rad)
    ftol: float = 1e-14        # relative change of J below which steps are round-off
    secant: bool = True        # add the SR1 estimate of the residual curvature near the optimum
    secant_radius: float = 1e-2  # ... once the last accepted step was below this (rad / m)
    max_iterations: int = 100
    lambda0: float = 1e-4      # cold start; warm starts use lambda0 * 1e-4
    max_step: float = 0.5      # largest change of any coordinate in one step (rad / m)


class BatchSolver:
    """Solves an :class:`IKProblem` for all frames at once and keeps the solution for warm
    re-solves (e.g. after a marker moved on the model)."""

    def __init__(self, problem: IKProblem, options: SolverOptions | None = None):
        self.problem = problem
        self.options = options or SolverOptions()
        self.kin = problem.model.kinematics
        self.Z: np.ndarray | None = None
        self.iterations = 0
        self.evaluations = 0

    # ---------------------------------------------------------------- objective
    def normal_equations(self, Z: np.ndarray, frames: np.ndarray, hessian: bool = True):
        """J (n,), ∇J (n, nz) and Gauss-Newton Hessian (n, nz, nz) at ``Z`` for ``frames``."""
        pr = self.problem
        Q, D = pr.expand(Z, derivative=True, frames=frames)
        w = self._w[frames]
        cost, g, H, _ = self.kin.marker_normal_equations(Q, pr.marker_index, pr.observed[frames], w, hessian)
        self.evaluations += len(frames)
        if pr.task_coords.size:
            d = Q[:, pr.task_coords] - pr.task_targets[frames]
            cost = cost + 0.5 * (pr.task_weights * d * d).sum(axis=1)
            g[:, pr.task_coords] += pr.task_weights * d
            if hessian:
                H[:, pr.task_coords, pr.task_coords] += pr.task_weights
        if D is None:
            gz = g[:, pr.free]
            Hz = H[:, pr.free][:, :, pr.free] if hessian else None
        else:
            gz = np.einsum("tc,tcz->tz", g, D)
            Hz = np.swapaxes(D, 1, 2) @ H @ D if hessian else None
        return cost, gz, Hz

    def objective(self, Z: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """J per frame (OpenSim's objective, §6.4) at free coordinates ``Z``."""
        pr = self.problem
        Q, _ = pr.expand(Z, frames=frames)
        X = self.kin.marker_positions(Q, pr.marker_index)
        w = self._w[frames]
        e = np.where(w[..., None] > 0, X - np.nan_to_num(pr.observed[frames]), 0.0)
        cost = 0.5 * np.einsum("tm,tmi,tmi->t", w, e, e)
        if pr.task_coords.size:
            d = Q[:, pr.task_coords] - pr.task_targets[frames]
            cost = cost + 0.5 * (pr.task_weights * d * d).sum(axis=1)
        return cost

    @property
    def _w(self) -> np.ndarray:
        if getattr(self, "_wcache", None) is None:
            self._wcache = self.problem.frame_weights()
        return self._wcache

    def refresh(self) -> None:
        """Call after the model's markers moved (observations or weights changed)."""
        self.kin = self.problem.model.kinematics
        self._wcache = None

    # ---------------------------------------------------------------- LM
    def _lm(self, Z: np.ndarray, frames: np.ndarray, warm: bool = False) -> np.ndarray:
        """Levenberg-Marquardt from ``Z`` (n, nz) for ``frames``; returns the solution.

        The model Hessian is the Gauss-Newton JᵀJ plus an SR1 secant estimate S of the
        residual-curvature term Σ rᵢ∇²rᵢ (structured quasi-Newton, as in NL2SOL), which turns
        Gauss-Newton's linear convergence on weakly observed coordinates into superlinear
        convergence; S is dropped for a frame whenever its step is rejected. Marquardt-scaled
        damping; steps are capped at ``max_step`` so a weakly observed coordinate cannot jump
        to another branch (e.g. a full turn); a frame stops when an accepted step is below
        ``xtol`` or the change of J is at round-off level."""
        opt = self.options
        pr = self.problem
        Z = np.clip(Z.copy(), pr.lower, pr.upper)
        n, nz = Z.shape
        if n == 0 or nz == 0:
            return Z
        lam = np.full(n, opt.lambda0 * (1e-4 if warm else 1.0))
        active = np.arange(n)
        cost, g, H = self.normal_equations(Z, frames)
        S = np.zeros_like(H)
        bounded = np.isfinite(pr.lower) | np.isfinite(pr.upper)
        eye = np.eye(nz)
        for it in range(opt.max_iterations):
            if active.size == 0:
                break
            self.iterations += 1
            Ha, ga, Za = H[active], g[active], Z[active]
            diag = np.diagonal(Ha, axis1=1, axis2=2)
            A = Ha + S[active] + lam[active, None, None] * (
                eye * (diag[:, None, :] + 1e-12 * (1 + diag.max(axis=1))[:, None, None]))
            rhs = -ga
            if bounded.any():  # active set: variables on a bound pushed outward stay there
                at_lo = (Za <= pr.lower) & (ga > 0)
                at_hi = (Za >= pr.upper) & (ga < 0)
                hold = at_lo | at_hi
                if hold.any():
                    A = np.where(hold[:, :, None] | hold[:, None, :], 0.0, A) + hold[:, :, None] * eye
                    rhs = np.where(hold, 0.0, rhs)
            try:
                step = np.linalg.solve(A, rhs[..., None])[..., 0]
            except np.linalg.LinAlgError:
                step = np.stack([np.linalg.lstsq(a, b, rcond=None)[0] for a, b in zip(A, rhs)])
            big = np.abs(step).max(axis=1)
            step *= np.minimum(1.0, opt.max_step / np.maximum(big, 1e-300))[:, None]
            Zn = np.clip(Za + step, pr.lower, pr.upper)
            cn, gn, Hn = self.normal_equations(Zn, frames[active])
            ok = cn < cost[active]
            same = cn == cost[active]
            dstep = np.abs(Zn - Za).max(axis=1)
            rel = (cost[active] - cn) / np.maximum(cost[active], 1e-300)
            acc = active[ok]
            if acc.size and opt.secant:  # SR1 update of the residual-curvature estimate
                sv = Zn[ok] - Za[ok]
                yS = gn[ok] - ga[ok] - np.einsum("tij,tj->ti", Hn[ok], sv)
                r = yS - np.einsum("tij,tj->ti", S[acc], sv)
                den = np.einsum("ti,ti->t", r, sv)
                good = (np.abs(den) > 1e-8 * np.linalg.norm(r, axis=1) * np.linalg.norm(sv, axis=1)) \
                    & (np.abs(sv).max(axis=1) < opt.secant_radius)
                if good.any():
                    S[acc[good]] += r[good, :, None] * r[good, None, :] / den[good, None, None]
            S[active[~ok]] = 0.0
            Z[acc], cost[acc], g[acc], H[acc] = Zn[ok], cn[ok], gn[ok], Hn[ok]
            lam[acc] = np.maximum(lam[acc] / 5.0, 1e-12)
            lam[active[~ok]] *= 8.0
            done = (ok & (dstep <= opt.xtol)) | (np.abs(rel) <= opt.ftol) | same | (lam[active] > 1e16)
            active = active[~done]
        return Z

    def exact_hessian(self, Z: np.ndarray, frames: np.ndarray, h: float = 1e-6) -> np.ndarray:
        """(n, nz, nz) Hessian ∂²J/∂z² by central differences of the analytic gradient, all
        frames and directions in one batched evaluation (error ~h², i.e. ~1e-10 relative)."""
        n, nz = Z.shape
        Zp = np.repeat(Z[None], 2 * nz, axis=0)
        idx = np.arange(nz)
        Zp[idx, :, idx] += h
        Zp[nz + idx, :, idx] -= h
        _, g, _ = self.normal_equations(Zp.reshape(-1, nz), np.tile(frames, 2 * nz), hessian=False)
        g = g.reshape(2 * nz, n, nz)
        H = np.transpose((g[:nz] - g[nz:]) / (2 * h), (1, 2, 0))
        return 0.5 * (H + np.swapaxes(H, 1, 2))

    def newton_resolve(self, Hinv: np.ndarray, Z0: np.ndarray, frames: np.ndarray, max_iterations: int = 6,
                       accept_below: float | None = None):
        """Chord-Newton iterations z ← z − H₀⁻¹∇J(z) with a fixed inverse Hessian ``Hinv``
        (n, nz, nz) from a nearby point: the cheap warm re-solve after a small model change.
        A frame has converged when its step is below ``xtol`` (the step is then not taken),
        or — with ``accept_below`` (for an exact H₀, whose next step would be of the order of
        this step squared) — right after taking a step smaller than that.
        Returns (Z, converged mask, iterations)."""
        opt = self.options
        pr = self.problem
        Z = Z0.copy()
        conv = np.zeros(len(Z), dtype=bool)
        active = np.arange(len(Z))
        it = 0
        for it in range(1, max_iterations + 1):
            _, g, _ = self.normal_equations(Z[active], frames[active], hessian=False)
            step = -np.einsum("tij,tj->ti", Hinv[active], g)
            size = np.abs(step).max(axis=1)
            small = size <= opt.xtol
            wild = ~np.isfinite(size) | (size > opt.max_step)   # diverging: leave it to the LM
            # a frame already converged is returned unchanged (bit for bit), as OpenSim does
            keep = ~small & ~wild
            move = active[keep]
            Z[move] = np.clip(Z[move] + step[keep], pr.lower, pr.upper)
            conv[active[small]] = True
            if accept_below is not None:
                done = keep & (size <= accept_below)
                conv[active[done]] = True
                keep &= ~done
            active = active[keep]
            if active.size == 0:
                break
        return Z, conv, it

    def solve(self, Z0: np.ndarray | None = None, progress=None) -> np.ndarray:
        """Solve every frame. Without ``Z0``: frame 1 from the default pose, every 8th frame
        from frame 1's solution, the others from the interpolation of those (blocks of 1000
        frames on long trials), then any frame whose solution breaks continuity is re-solved
        from its predecessor (OpenSim's warm-start semantics). ``progress(n)`` is called as
        frames complete. Returns Z (T, nz)."""
        pr = self.problem
        T = pr.n_frames
        solvable = np.flatnonzero(self._w.sum(axis=1) > 0)
        Z = np.full((T, len(pr.free)), np.nan)
        if solvable.size == 0:
            self.Z = Z
            return Z
        if Z0 is not None:
            Z[solvable] = self._lm(np.asarray(Z0, float)[solvable], solvable, warm=True)
            self.Z = Z
            return Z
        q0, _ = pr.expand(pr.model.default_coordinates()[pr.free][None, :], frames=solvable[:1])
        z0 = q0[:, pr.free]
        first = solvable[:1]
        Z[first] = self._lm(z0, first)
        if progress is not None:
            progress(1)
        rest = solvable[1:]
        block = 1000  # long trials go block by block, each seeded by the last solved frame
        for b0 in range(0, rest.size, block):
            blk = rest[b0:b0 + block]
            seed = first if b0 == 0 else rest[b0 - 1:b0]
            # every `stride`-th frame from the seed's solution, then the others from the
            # interpolation of those: each frame starts close to its own optimum
            stride = 8
            coarse = blk[stride - 1::stride]
            if coarse.size == 0 or coarse[-1] != blk[-1]:
                coarse = np.append(coarse, blk[-1])
            Z[coarse] = self._lm(np.repeat(Z[seed], coarse.size, axis=0), coarse)
            knots = np.concatenate([seed, coarse])
            fine = np.setdiff1d(blk, coarse)
            if fine.size:
                Z[fine] = self._lm(_interpolate(knots, Z[knots], fine), fine, warm=True)
            if progress is not None:
                progress(blk.size)
        if rest.size:
            Z = self._repair_continuity(Z, solvable)
        self.Z = Z
        return Z

    def _repair_continuity(self, Z: np.ndarray, solvable: np.ndarray) -> np.ndarray:
        """Re-solve, from the previous frame, frames whose solution jumps away from it."""
        if solvable.size < 3:
            return Z
        d = np.abs(np.diff(Z[solvable], axis=0))
        scale = np.median(d, axis=0) * 20 + 0.02
        jumps = np.flatnonzero((d > scale).any(axis=1)) + 1
        for k in jumps:
            f = solvable[k]
            prev = solvable[k - 1]
            z = self._lm(Z[prev][None, :], np.array([f]), warm=True)
            if self.objective(z, np.array([f]))[0] <= self.objective(Z[f][None, :], np.array([f]))[0] + 1e-15:
                Z[f] = z[0]
        return Z

    def warm_resolve(self, Z_base: np.ndarray | None = None, hessian: str = "exact") -> np.ndarray:
        """Cheap re-solve from ``Z_base`` (default: the last solution) after a small model change
        (e.g. a marker moved a millimetre): chord-Newton iterations z ← z − H₀⁻¹∇J(z) with the
        exact Hessian H₀ of an earlier nearby solution (kept between calls while it converges
        in a few iterations — it changes little when markers move by millimetres), then LM for
        any frame that did not converge. ``hessian="gauss-newton"`` uses the cheaper Gauss-Newton
        Hessian instead (more iterations, but no finite-difference Hessian to rebuild)."""
        Z_base = self.Z if Z_base is None else Z_base
        self.refresh()
        frames = np.arange(len(Z_base))
        if getattr(self, "H0inv", None) is None or self.H0inv.shape[0] != len(Z_base):
            if hessian == "exact":
                H = self.exact_hessian(Z_base, frames)
            else:
                _, _, H = self.normal_equations(Z_base, frames)
            self.H0inv = np.linalg.inv(H + 1e-14 * np.eye(H.shape[-1]))
        Z_start = self._first_step_for_moved_markers(Z_base)
        if Z_start is None:
            Z_start = Z_base
        elif Z_start is Z_base:  # nothing the IK uses changed: the solution is unchanged
            self.Z = Z_base.copy()
            return self.Z
        Z, conv, its = self.newton_resolve(self.H0inv, Z_start, frames, max_iterations=12,
                                           accept_below=1e-6 if hessian == "exact" else None)
        if its > (5 if hessian == "exact" else 8) or not conv.all():
            self.H0inv = None  # stale: recompute at the next call
        if not conv.all():
            bad = np.flatnonzero(~conv)
            Z[bad] = self._lm(Z_base[bad], bad, warm=True)
        self.Z = Z
        return Z

    def _first_step_for_moved_markers(self, Z_base: np.ndarray):
        """The first chord-Newton step after a few markers moved on their bodies, without
        forward kinematics: from kinematic data cached at ``Z_base`` (built on first use),
        marker i's new position is x_i + R_b·Δoffset_i and the gradient changes by
        ŵ_i (J_i(x_new)ᵀe_new − J_i(x)ᵀe) with J_i(x)ᵀe = V0ᵀe + Wᵀ(x × e) from the twists.
        Returns Z_base itself when no marker in use moved, None when the cache cannot help
        (other changes, or more than three markers moved)."""
        pr = self.problem
        kin = self.kin
        c = getattr(self, "_base", None)
        offsets = kin.marker_offset[pr.marker_index]
        if c is None or c["Z"].shape != Z_base.shape or not np.array_equal(c["Z"], Z_base) or c["kin"] is not kin:
            frames = np.arange(len(Z_base))
            Q, D = pr.expand(Z_base, derivative=True, frames=frames)
            ev = kin.evaluate(Q, twists=True)
            _, g, _ = self.normal_equations(Z_base, frames, hessian=False)
            self._base = dict(Z=Z_base.copy(), kin=kin, Q=Q, D=D, R=ev[0], Xi=ev[2],
                              X=kin._marker_points(ev[0], ev[1], pr.marker_index), offsets=offsets.copy(), g=g)
            return None
        moved = np.flatnonzero(np.any(offsets != c["offsets"], axis=1))
        if moved.size == 0:
            return Z_base
        if moved.size > 3:
            return None
        w = self._w
        obs = pr.observed
        dgq = np.zeros(c["Q"].shape)
        Xi = c["Xi"]
        for i in moved:
            b = kin.marker_body[pr.marker_index[i]]
            if b == GROUND_BODY:
                continue
            x0 = c["X"][:, i]
            x1 = x0 + np.einsum("tij,j->ti", c["R"][:, b], offsets[i] - c["offsets"][i])
            mask = kin.body_coord_mask[b]
            for x, sign in ((x1, 1.0), (x0, -1.0)):
                e = np.where(np.isfinite(obs[:, i]), x - np.nan_to_num(obs[:, i]), 0.0)
                jte = np.einsum("tkc,tk->tc", Xi[:, 3:], e) + np.einsum("tkc,tk->tc", Xi[:, :3], np.cross(x, e))
                dgq += sign * w[:, i, None] * jte * mask
        dgz = dgq[:, pr.free] if c["D"] is None else np.einsum("tc,tcz->tz", dgq, c["D"])
        step = -np.einsum("tij,tj->ti", self.H0inv, c["g"] + dgz)
        big = np.abs(step).max(axis=1)
        step *= np.minimum(1.0, self.options.max_step / np.maximum(big, 1e-300))[:, None]
        return np.clip(Z_base + step, pr.lower, pr.upper)

    def resolve(self) -> np.ndarray:
        """Warm re-solve from the last solution (after the model's markers moved)."""
        if self.Z is None:
            return self.solve()
        self.refresh()
        return self.solve(self.Z)


def _interpolate(knots: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Initial guesses between solved frames: a cubic spline through them (linear with fewer
    than four), evaluated at frame indices ``at``."""
    if len(knots) < 4:
        return np.stack([np.interp(at, knots, values[:, k]) for k in range(values.shape[1])], axis=1)
    from scipy.interpolate import CubicSpline
    return CubicSpline(knots, values, axis=0, bc_type="natural")(at)
