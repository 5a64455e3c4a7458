"""The batched IK solver: every frame of an :class:`osimlite.ik.IKProblem` at once.

Levenberg–Marquardt on a Newton model (the Gauss–Newton normal equations assembled from ground
twists plus the markers' residual curvature, :meth:`Kinematics.marker_normal_equations`); the
first frame of every run from the default pose and bounds-respecting perturbations of it (best
kept), then coarse frames and cubic-spline guesses between them, all runs and trials batched;
a neighbour check so that no frame is worse than its neighbours' solutions would make it;
chord-Newton warm re-solves with a cached Hessian for small model changes (the refinement's
inner loop). See ``docs/ik.md``.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..model.kinematics import GROUND as GROUND_BODY

if TYPE_CHECKING:  # the problem is built in osimlite.ik, which imports this module
    from .problem import IKProblem

# frames per evaluation: larger batches leave the CPU caches (measured on S01's 15 trials
# stacked: 29 µs per frame and normal-equation evaluation at 512-1024 frames, 56 µs at 4004)
CHUNK = 512


@dataclass
class SolverOptions:
    """Stopping rules of the batched Levenberg-Marquardt (per frame)."""
    xtol: float = 1e-7         # max |step| (rad / m) of an accepted step (error ≲ 1e-8 rad)
    ftol: float = 1e-14        # relative change of J below which steps are round-off
    secant: bool = False       # add an SR1 estimate of the (remaining) residual curvature near the optimum
    secant_radius: float = 1e-2  # ... once the last accepted step was below this (rad / m)
    max_iterations: int = 100
    lambda0: float = 1e-4      # cold start; warm starts use lambda0 * 1e-4
    max_step: float = 0.5      # largest change of any coordinate in one step (rad / m)
    newton: bool = True        # add the markers' residual curvature to the Gauss-Newton Hessian ...
    newton_radius: float = 5e-2  # ... once the last accepted step was below this (rad / m)
    starts: int = 3            # perturbed starts besides the default pose for a run's first frame
    perturbation: float = 0.6  # rad, size of those perturbations of the rotational coordinates
    start_iterations: int = 12  # iterations every start gets before the best one is finished
    stride: int = 8            # coarse frames: every stride-th frame, solved before the others


class BatchSolver:
    """Solves an :class:`IKProblem` for all frames at once and keeps the solution for warm
    re-solves (e.g. after a marker moved on the model)."""

    def __init__(self, problem: IKProblem, options: SolverOptions | None = None,
                 frame_weights: np.ndarray | None = None, task_weights: np.ndarray | None = None,
                 segments: list[tuple[int, int]] | None = None):
        """``frame_weights`` (T, m) and ``task_weights`` (T, k) override the problem's (for
        several trials stacked in one problem, see :func:`osimlite.ik.solve_ik_many`);
        ``segments``: (start, stop) frame ranges solved as separate trials (default: one)."""
        self.problem = problem
        self.options = options or SolverOptions()
        self.kin = problem.model.kinematics
        self.Z: np.ndarray | None = None
        self.iterations = 0
        self.evaluations = 0       # frames × normal-equation evaluations (J, gradient, Hessian)
        self.cost_evaluations = 0  # frames × evaluations of J alone (forward kinematics only)
        self._w_override = frame_weights
        T = problem.n_frames
        self._tw = (np.broadcast_to(problem.task_weights, (T, len(problem.task_coords)))
                    if task_weights is None else np.asarray(task_weights, float))
        self.segments = [(0, T)] if segments is None else list(segments)
        self.restarts = 0          # frames whose solution came from a start other than the default

    # ---------------------------------------------------------------- objective
    def normal_equations(self, Z: np.ndarray, frames: np.ndarray, hessian: bool = True, curvature: bool = False):
        """J (n,), ∇J (n, nz) and Gauss-Newton Hessian (n, nz, nz) at ``Z`` for ``frames``
        (with ``curvature``, plus the markers' residual-curvature term: a Newton Hessian).
        Evaluated in chunks of at most ``CHUNK`` frames."""
        if len(frames) > CHUNK:
            parts = [self.normal_equations(Z[c], frames[c], hessian, curvature) for c in _chunks(len(frames))]
            return tuple(None if p[0] is None else np.concatenate(p) for p in zip(*parts))
        pr = self.problem
        Q, D = pr.expand(Z, derivative=True, frames=frames)
        w = self._w[frames]
        want_c = curvature and hessian
        # without couplers, loops or a penalty the free coordinates are a selection: ask for those
        # only (a penalty adds its terms in full-coordinate indexing, then the free ones are taken)
        select = D is None and pr.penalty is None
        out = self.kin.marker_normal_equations(Q, pr.marker_index, pr.observed[frames], w, hessian,
                                               curvature=want_c, coords=pr.free if select else None)
        cost, g, H = out[:3]
        self._remember(Z, frames, out[3])
        C = out[4] if want_c else None
        self.evaluations += len(frames)
        if pr.task_coords.size:
            tw = self._tw[frames]
            d = Q[:, pr.task_coords] - pr.task_targets[frames]
            cost = cost + 0.5 * (tw * d * d).sum(axis=1)
            if select:   # tasks on free coordinates, at their places among them
                sel, pos = self._task_places()
                tw, d = tw[:, sel], d[:, sel]
            else:
                pos = pr.task_coords
            g[:, pos] += tw * d
            if hessian:
                H[:, pos, pos] += tw
        if pr.penalty is not None:  # finite constraint weight: w·‖qerr‖²/2 (Gauss-Newton Hessian)
            cost = pr.penalty.add(Q, frames, cost, g, H if hessian else None)
        cost = self._infeasible(cost)
        if select:
            gz, Hz, Cz = g, H, C
        elif D is None:
            gz = g[:, pr.free]
            Hz = H[:, pr.free][:, :, pr.free] if hessian else None
            Cz = C[:, pr.free][:, :, pr.free] if C is not None else None
        else:
            gz = np.einsum("tc,tcz->tz", g, D)
            Hz = np.swapaxes(D, 1, 2) @ H @ D if hessian else None
            Cz = np.swapaxes(D, 1, 2) @ C @ D if C is not None else None
        if curvature:
            return cost, gz, Hz, Cz
        return cost, gz, Hz

    def _task_places(self):
        """(which tasks are on free coordinates, their places among the free coordinates)."""
        if getattr(self, "_tplaces", None) is None:
            pr = self.problem
            where = np.full(self.kin.n_coords, -1)
            where[pr.free] = np.arange(len(pr.free))
            at = where[pr.task_coords]
            self._tplaces = (np.flatnonzero(at >= 0), at[at >= 0])
        return self._tplaces

    def objective(self, Z: np.ndarray, frames: np.ndarray, Q: np.ndarray | None = None,
                  X: np.ndarray | None = None) -> np.ndarray:
        """J per frame (OpenSim's objective, §6.4) at free coordinates ``Z`` (``Q``, ``X``: the
        full coordinates and the markers' positions there, if already at hand). Evaluated in
        chunks of at most ``CHUNK`` frames."""
        if len(frames) > CHUNK:
            return np.concatenate([self.objective(Z[c], frames[c], None if Q is None else Q[c], None if X is None else X[c])
                                   for c in _chunks(len(frames))])
        pr = self.problem
        if Q is None:
            Q, _ = pr.expand(Z, frames=frames)
            opened = None if pr.loops is None else pr.loops.open
        else:
            opened = None
        if X is None:
            self.cost_evaluations += len(frames)
            X = self.kin.marker_positions(Q, pr.marker_index)
            self._remember(Z, frames, X)
        J = self._pair_cost(X, Q, frames)
        return J if opened is None else np.where(opened, np.inf, J)

    def _infeasible(self, cost: np.ndarray) -> np.ndarray:
        """``cost`` with +inf at the rows of the last expansion whose loop did not close (a point
        with no closed configuration: a trial step there is rejected)."""
        loops = self.problem.loops
        if loops is None or loops.open is None:
            return cost
        return np.where(loops.open, np.inf, cost)

    @property
    def _obs0(self) -> np.ndarray:
        """The problem's observed markers (T, m, 3) with NaN (missing) as 0, made once per array."""
        obs = self.problem.observed
        if getattr(self, "_obs0_of", None) is not obs:
            self._obs0_cache, self._obs0_of = np.nan_to_num(obs), obs
        return self._obs0_cache

    @property
    def _w(self) -> np.ndarray:
        if getattr(self, "_wcache", None) is None:
            self._wcache = self.problem.frame_weights() if self._w_override is None else self._w_override
        return self._wcache

    def refresh(self) -> None:
        """Call after the model's markers moved (observations or weights changed)."""
        self.kin = self.problem.model.kinematics
        self._wcache = None
        self._obs0_of = None
        self._xs = None

    def _remember(self, Z: np.ndarray, frames: np.ndarray, X: np.ndarray) -> None:
        """Keep the markers' positions X (n, m, 3) evaluated at ``Z`` for ``frames`` (the last
        evaluation of each frame), so that the neighbour check need not evaluate them again."""
        pr = self.problem
        if getattr(self, "_xs", None) is None:
            T = pr.n_frames
            self._xs = (np.full((T, len(pr.free)), np.nan), np.empty((T, len(pr.marker_index), 3)),
                        self.kin, self.kin.marker_offset[pr.marker_index].copy())
        self._xs[0][frames] = Z
        self._xs[1][frames] = X

    def _recall(self, Z: np.ndarray, frames: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """(n, m, 3) positions of the markers in use for ``frames`` at ``Z`` (full coordinates
        ``Q``): kept ones where the frame's last evaluation was at exactly this point (same
        model markers), forward kinematics for the others."""
        pr = self.problem
        c = getattr(self, "_xs", None)
        if c is None or c[2] is not self.kin or not np.array_equal(c[3], self.kin.marker_offset[pr.marker_index]):
            self.cost_evaluations += len(frames)
            return self._positions(Q)
        hit = np.all(c[0][frames] == Z, axis=1)
        X = c[1][frames]
        miss = np.flatnonzero(~hit)
        if miss.size:
            self.cost_evaluations += miss.size
            X[miss] = self._positions(Q[miss])
        return X

    # ---------------------------------------------------------------- LM
    def _lm(self, Z: np.ndarray, frames: np.ndarray, warm: bool = False, max_iterations: int | None = None,
            limits: np.ndarray | None = None, stop_when: np.ndarray | None = None, state=None) -> np.ndarray:
        """Levenberg-Marquardt from ``Z`` (n, nz) for ``frames``; returns the solution.

        The model Hessian is the Gauss-Newton JᵀJ plus, once a frame's last accepted step is
        below ``newton_radius``, the analytic residual curvature C (a Newton model: quadratic
        rather than linear convergence on these large-residual fits; an indefinite model falls
        back to the Gauss-Newton step), optionally plus an SR1 secant estimate of what C leaves
        out (``secant``). Marquardt-scaled damping; steps are capped at ``max_step`` so a weakly
        observed coordinate cannot jump to another branch (e.g. a full turn); bounds by an active
        set with a multiplier check. A frame stops when its accepted step, or the error left
        after it as estimated from its last two steps, is below ``xtol``, or when the change of J
        is at round-off level; ``max_iterations`` overrides the options' limit (rows still
        iterating then are left in ``self.unconverged``).

        To continue rows of an earlier call exactly where they stopped: ``limits`` (n,) caps each
        row's iterations in this call, ``state`` = (damping, Newton flag, last step) per row as
        left in ``self.lm_state`` by that call (with rows of other calls: their initial values),
        and ``stop_when`` (n,) bool ends the call as soon as none of those rows is iterating
        (``self.lm_iterations``: the iterations done)."""
        opt = self.options
        pr = self.problem
        Z = _clip(Z, pr.lower, pr.upper)
        n, nz = Z.shape
        if n == 0 or nz == 0:
            return Z
        lam = np.full(n, opt.lambda0 * (1e-4 if warm else 1.0))
        active = np.arange(n)
        newton = opt.newton
        ev = self.normal_equations(Z, frames, curvature=newton)
        cost, g, H = ev[:3]
        C = ev[3] if newton else None
        # a frame uses the curvature term once it is near its optimum (warm starts: at once)
        near = np.full(n, bool(warm and newton))
        prev = np.full(n, np.inf)   # last accepted step of each frame
        if state is not None:
            lam, near, prev = (np.array(a, dtype=d) for a, d in zip(state, (float, bool, float)))
        stopped = []                # rows that reached their own limit
        self.lm_iterations = 0
        S = np.zeros_like(H)
        bounded = np.isfinite(pr.lower) | np.isfinite(pr.upper)
        eye = np.eye(nz)
        for it in range(opt.max_iterations if max_iterations is None else max_iterations):
            if active.size == 0:
                break
            self.iterations += 1
            Ha, ga, Za = H[active], g[active], Z[active]
            diag = np.diagonal(Ha, axis1=1, axis2=2)
            dd = lam[active, None] * (diag + 1e-12 * (1 + diag.max(axis=1))[:, None])   # Marquardt damping
            A = Ha + S[active] if opt.secant else Ha.copy()
            A.reshape(len(active), -1)[:, ::nz + 1] += dd
            nr_ = near[active]
            if newton and nr_.all():
                A += C[active]
            elif newton and nr_.any():
                A[nr_] += C[active[nr_]]
            rhs = -ga
            hold = None
            if bounded.any():  # active set: variables on a bound pushed outward stay there
                at_lo = (Za <= pr.lower) & (ga > 0)
                at_hi = (Za >= pr.upper) & (ga < 0)
                hold = at_lo | at_hi
                if hold.any():
                    A_free = A
                    A = np.where(hold[:, :, None] | hold[:, None, :], 0.0, A) + hold[:, :, None] * eye
                    rhs = np.where(hold, 0.0, rhs)
                else:
                    hold = None
            step = _solve(A, rhs)
            if hold is not None:
                # release a held coordinate whose multiplier says the model decreases into the
                # feasible side (its gradient pushed outward only before the others moved)
                mu = ga + np.einsum("tij,tj->ti", A_free, step)
                free_ = hold & np.where(Za <= pr.lower, mu < 0, mu > 0)
                rel_ = free_.any(axis=1)
                if rel_.any():
                    h2 = hold[rel_] & ~free_[rel_]
                    A2 = np.where(h2[:, :, None] | h2[:, None, :], 0.0, A_free[rel_]) + h2[:, :, None] * eye
                    rhs[rel_] = np.where(h2, 0.0, -ga[rel_])
                    step[rel_] = _solve(A2, rhs[rel_])
                    hold[rel_] = h2
            if newton and nr_.any():  # an indefinite Newton model: take the Gauss-Newton step instead
                bad = nr_ & ~(np.einsum("ti,ti->t", step, ga) < 0)
                if bad.any():
                    Ab = Ha[bad].copy()
                    Ab.reshape(len(Ab), -1)[:, ::nz + 1] += dd[bad]
                    rb = rhs[bad]
                    if hold is not None:
                        hb = hold[bad]
                        Ab = np.where(hb[:, :, None] | hb[:, None, :], 0.0, Ab) + hb[:, :, None] * eye
                    step[bad] = _solve(Ab, rb)
                    near[active[bad]] = False
            big = np.abs(step).max(axis=1)
            step *= np.minimum(1.0, opt.max_step / np.maximum(big, 1e-300))[:, None]
            Zn = _clip(Za + step, pr.lower, pr.upper)
            dstep = np.abs(Zn - Za).max(axis=1)
            # converged once this step is accepted: the step, or the error left after it as
            # estimated from the rate of the last two steps (r = s_k / s_{k-1} < 1/2: error ≲
            # r·s_k / (1 - r)), is below xtol. Those frames need only J at the new point.
            pa = prev[active]
            known = np.isfinite(pa) & (pa > 0)
            r = np.where(known, dstep / np.where(known, pa, 1.0), np.inf)
            rs = np.minimum(r, 0.5)
            left = np.where(r < 0.5, rs * dstep / (1.0 - rs), np.inf)
            final = (dstep <= opt.xtol) | (left <= opt.xtol)
            full = np.flatnonzero(~final)
            cn = np.empty(active.size)
            if final.any():
                fi = np.flatnonzero(final)
                cn[fi] = self.objective(Zn[fi], frames[active[fi]])
            ok = np.zeros(active.size, dtype=bool)
            if full.size:
                af = active[full]
                ev = self.normal_equations(Zn[full], frames[af], curvature=newton)
                cn[full] = ev[0]
                okf = ev[0] < cost[af]
                ok[full] = okf
                accf, gn, Hn = af[okf], ev[1][okf], ev[2][okf]
                if newton:
                    Cn = ev[3][okf]
                    # frames whose accepted step was small switch to the Newton model
                    switch = ~near[accf] & (dstep[full][okf] < opt.newton_radius)
                    S[accf[switch]] = 0.0
                if accf.size and opt.secant:  # SR1 update of the remaining residual-curvature estimate
                    sv = Zn[full][okf] - Z[accf]
                    Hm = Hn + Cn * (near[accf] | switch)[:, None, None] if newton else Hn
                    yS = gn - g[accf] - np.einsum("tij,tj->ti", Hm, sv)
                    rr = yS - np.einsum("tij,tj->ti", S[accf], sv)
                    den = np.einsum("ti,ti->t", rr, sv)
                    good = (np.abs(den) > 1e-8 * np.linalg.norm(rr, axis=1) * np.linalg.norm(sv, axis=1)) \
                        & (np.abs(sv).max(axis=1) < opt.secant_radius)
                    if good.any():
                        S[accf[good]] += rr[good, :, None] * rr[good, None, :] / den[good, None, None]
                g[accf], H[accf] = gn, Hn
                if newton:
                    C[accf] = Cn
                    near[accf[switch]] = True
            ok[final] = cn[final] < cost[active[final]]
            same = (cn == cost[active]) & np.isfinite(cn)
            rel = (cost[active] - cn) / np.maximum(cost[active], 1e-300)
            acc = active[ok]
            Z[acc], cost[acc] = Zn[ok], cn[ok]
            rej = active[~ok]
            S[rej] = 0.0
            near[rej] = False
            lam[acc] = np.maximum(lam[acc] / 5.0, 1e-12)
            lam[rej] *= 8.0
            prev[acc] = dstep[ok]
            done = (ok & final) | (np.abs(rel) <= opt.ftol) | same | (lam[active] > 1e16)
            active = active[~done]
            self.lm_iterations = it + 1
            if limits is not None:
                out = limits[active] <= it + 1
                if out.any():
                    stopped.append(active[out])
                    active = active[~out]
            if stop_when is not None and not stop_when[active].any():
                break
        # rows still iterating when the iteration limit was reached (or the call was stopped)
        self.unconverged = np.sort(np.concatenate([active] + stopped)) if stopped else active
        self.lm_state = (lam, near, prev)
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
            Z[move] = _clip(Z[move] + step[keep], pr.lower, pr.upper)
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
        """Solve every frame. Without ``Z0``, per run of solvable frames (each segment, split
        at frames with no observed marker): the run's first frame from several starts (the
        default pose, as OpenSim, and bounds-respecting perturbations of it; the best is kept),
        every 8th frame from that solution, the others from the cubic interpolation of those
        (blocks of 1000 frames on long runs, each seeded by the previous block), all runs of all
        segments batched together; then each frame is checked against its neighbours'
        solutions (see :meth:`_check_neighbours`). ``progress(n)`` is called as frames
        complete. Returns Z (T, nz)."""
        pr = self.problem
        T = pr.n_frames
        ok = self._w.sum(axis=1) > 0
        Z = np.full((T, len(pr.free)), np.nan)
        if not ok.any():
            self.Z = Z
            return Z
        solvable = np.flatnonzero(ok)
        if Z0 is not None:
            Z[solvable] = self._lm(np.asarray(Z0, float)[solvable], solvable, warm=True)
            self.Z = Z
            return Z
        runs = []
        for a, b in self.segments:
            idx = np.flatnonzero(ok[a:b]) + a
            if idx.size:
                runs += np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
        firsts = np.array([r[0] for r in runs])
        # the first frames' extra starts finish together with the coarse stage of the first block
        Z[firsts], pend = self._global_start(firsts, defer=True)
        if progress is not None:
            progress(len(firsts))
        block, stride = 1000, self.options.stride
        rests = [r[1:] for r in runs]
        for b0 in range(0, max(len(r) for r in rests), block):
            seeds, coarse_l, fine_l, knots_l = [], [], [], []
            for r, rest in zip(runs, rests):
                blk = rest[b0:b0 + block]
                if blk.size == 0:
                    continue
                seed = r[0] if b0 == 0 else rest[b0 - 1]
                # a short block: every frame from the seed (a fine stage would cost more calls than it saves)
                coarse = blk[stride - 1::stride] if blk.size > 2 * stride else blk
                if coarse.size == 0 or coarse[-1] != blk[-1]:
                    coarse = np.append(coarse, blk[-1])
                seeds.append(np.full(coarse.size, seed))
                coarse_l.append(coarse)
                knots_l.append(np.concatenate([[seed], coarse]))
                fine_l.append(np.setdiff1d(blk, coarse))
            if not coarse_l:
                continue
            coarse = np.concatenate(coarse_l)
            seeds = np.concatenate(seeds)
            if pend is None:
                Z[coarse] = self._lm(Z[seeds], coarse)
            else:
                Zp, fp, lp, sp = self._pending_rows(pend)
                nc, opt = coarse.size, self.options
                init = (np.concatenate([np.full(nc, opt.lambda0), sp[0]]), np.concatenate([np.zeros(nc, bool), sp[1]]),
                        np.concatenate([np.full(nc, np.inf), sp[2]]))
                out = self._lm(np.vstack([Z[seeds], Zp]), np.concatenate([coarse, fp]),
                               limits=np.concatenate([np.full(nc, opt.max_iterations), lp]), state=init)
                Z[coarse] = out[:nc]
                best = self._pick_start(pend, out[nc:], self.unconverged[self.unconverged >= nc] - nc)
                moved = np.flatnonzero(np.any(best != Z[firsts], axis=1))
                Z[firsts] = best
                pend = None
                if moved.size:  # another start won: its runs' coarse frames again, from it
                    redo = np.isin(seeds, firsts[moved])
                    Z[coarse[redo]] = self._lm(Z[seeds[redo]], coarse[redo])
            fine = np.concatenate(fine_l)
            if fine.size:
                Z[fine] = self._lm(np.concatenate([_interpolate(k, Z[k], f) for k, f in zip(knots_l, fine_l) if f.size]),
                                   fine, warm=True)
            if progress is not None:
                progress(coarse.size + fine.size)
        if pend is not None:  # no frame after the first ones
            Zp, fp, lp, sp = self._pending_rows(pend)
            out = self._lm(Zp, fp, limits=lp, state=sp)
            Z[firsts] = self._pick_start(pend, out, self.unconverged)
        Z = self._check_neighbours(Z, runs)
        self.Z = Z
        return Z

    def start_poses(self, n_perturbed: int | None = None) -> np.ndarray:
        """(1 + n, nz) starts for a first frame: the default pose (OpenSim's start) and ``n``
        perturbations of it that respect the bounds. Rotational coordinates move by
        ±``perturbation`` rad in sign patterns of a Hadamard matrix (every pair of coordinates
        sees all four sign combinations across the starts); clamped ones stay inside their
        range and move off a bound their default sits on; translations are left to the data."""
        pr = self.problem
        n = self.options.starts if n_perturbed is None else n_perturbed
        if pr.loops is not None:  # a closed chain: a perturbed pose may have no closed configuration
            n = 0
        q0, _ = pr.expand(pr.model.default_coordinates()[pr.free][None, :], frames=np.zeros(1, dtype=int))
        z0 = q0[0, pr.free]
        if n <= 0:
            return z0[None, :]
        from ..model.model import ROTATIONAL
        rot = pr.model.motion_types()[pr.free] == ROTATIONAL
        k = 1
        while k < max(n + 1, len(z0) + 1):
            k *= 2
        Hd = np.ones((1, 1))
        while Hd.shape[0] < k:
            Hd = np.block([[Hd, Hd], [Hd, -Hd]])
        signs = Hd[1:n + 1, 1:len(z0) + 1]                                   # (n, nz) of ±1
        Zs = z0 + signs * self.options.perturbation * rot
        lo, hi = pr.lower, pr.upper
        finite = np.isfinite(lo) & np.isfinite(hi)
        span = np.where(finite, hi - lo, 0.0)
        inner_lo = np.where(finite, lo + 0.1 * span, lo)
        inner_hi = np.where(finite, hi - 0.1 * span, hi)
        Zs = np.clip(Zs, inner_lo, inner_hi)
        return np.vstack([np.clip(z0, lo, hi)[None, :], Zs])

    def _global_start(self, frames: np.ndarray, defer: bool = False):
        """Solve ``frames`` (each the first of a run) from every start of :meth:`start_poses`
        in one batched solve and keep, per frame, the lowest objective (the default start unless
        another is lower by more than 1e-9·(1 + J)). Returns (Z of ``frames``, None).

        ``defer``: stop as soon as every frame's default start has converged and return
        (the default starts' solutions, the pending starts): the other starts' remaining
        iterations can then ride along with the next stage's rows (:meth:`_pending_rows`),
        and :meth:`_pick_start` chooses as the undeferred call would have."""
        starts = self.start_poses()
        k = len(starts)
        if k == 1:
            return self._lm(np.repeat(starts, len(frames), axis=0), frames), None
        rows = np.repeat(frames, k)
        # every start gets a few iterations more than the default start needed, then the best
        # start of each frame (by J) is finished if it had not converged yet
        n_it = self.options.start_iterations
        is_default = np.arange(len(rows)) % k == 0
        Zs = self._lm(np.tile(starts, (len(frames), 1)), rows, max_iterations=n_it,
                      stop_when=is_default if defer else None)
        pend = {"frames": frames, "rows": rows, "k": k, "Z": Zs, "open": self.unconverged,
                "left": n_it - self.lm_iterations, "state": tuple(a[self.unconverged] for a in self.lm_state)}
        if not defer or pend["left"] <= 0 or pend["open"].size == 0:
            return self._pick_start(pend), None
        return Zs[is_default], pend

    def _pending_rows(self, pend):
        """(Z, frames, limits, state) of the starts still iterating in ``pend``."""
        o = pend["open"]
        return pend["Z"][o], pend["rows"][o], np.full(o.size, pend["left"]), pend["state"]

    def _pick_start(self, pend, Z_open=None, still_open=None) -> np.ndarray:
        """The best start of each frame of ``pend`` (after the open starts were continued to
        ``Z_open``, of which ``still_open`` (indices into them) are still unconverged)."""
        frames, rows, k = pend["frames"], pend["rows"], pend["k"]
        Zs = pend["Z"].copy()
        open_ = np.zeros(len(rows), dtype=bool)
        if Z_open is None:
            open_[pend["open"]] = True
        else:
            Zs[pend["open"]] = Z_open
            open_[pend["open"][still_open]] = True
        J = self.objective(Zs, rows).reshape(len(frames), k)
        Zs = Zs.reshape(len(frames), k, -1)
        best = J.argmin(axis=1)
        keep_default = J[np.arange(len(frames)), best] >= J[:, 0] - 1e-9 * (1 + np.abs(J[:, 0]))
        best[keep_default] = 0
        self.restarts += int((best > 0).sum())
        out = Zs[np.arange(len(frames)), best]
        unfinished = open_.reshape(len(frames), k)[np.arange(len(frames)), best]
        if unfinished.any():
            out[unfinished] = self._lm(out[unfinished], frames[unfinished])
        return out

    def _check_neighbours(self, Z: np.ndarray, runs: list, passes: int = 50) -> np.ndarray:
        """Per frame, the objective must not be above what its neighbours' solutions give:
        a frame whose J at the previous (or next) frame's solution is lower than at its own,
        or whose solution jumps away from its predecessor's, is re-solved from that neighbour
        and keeps the better result. Repeated (all flagged frames batched) until no frame
        changes, so a better basin spreads along the run."""
        pairs = [(r[1:], r[:-1]) for r in runs if len(r) > 1] + [(r[:-1], r[1:]) for r in runs if len(r) > 1]
        if not pairs:
            return Z
        f_all = np.concatenate([p[0] for p in pairs])
        n_all = np.concatenate([p[1] for p in pairs])
        fwd = np.concatenate([p[0] for p in pairs[:len(pairs) // 2]])
        d = np.abs(np.diff(Z[np.concatenate(runs)], axis=0))
        scale = np.median(d, axis=0) * 20 + 0.02 if len(d) else 0.02
        for _ in range(passes):
            Jown, Jn = self._objective_pairs(Z, f_all, n_all)
            flag = _lower(Jn, Jown)
            jump = (np.abs(Z[f_all] - Z[n_all]) > scale).any(axis=1)
            flag |= jump & (np.arange(len(f_all)) < len(fwd))
            if not flag.any():
                break
            fr, nb = f_all[flag], n_all[flag]
            zs = self._lm(Z[nb], fr, warm=True)
            Jz = self.objective(zs, fr)
            # one candidate per frame: the lowest
            order = np.lexsort((Jz, fr))
            fr, zs, Jz = fr[order], zs[order], Jz[order]
            first = np.r_[True, fr[1:] != fr[:-1]]
            fr, zs, Jz = fr[first], zs[first], Jz[first]
            cur = self.objective(Z[fr], fr)
            better = _lower(Jz, cur)
            if not better.any():
                break
            Z[fr[better]] = zs[better]
            self.restarts += int(better.sum())
        return Z

    def _objective_pairs(self, Z: np.ndarray, frames: np.ndarray, sources: np.ndarray):
        """J of ``frames`` at their own solutions and at the solutions of ``sources`` (one
        forward-kinematics evaluation per distinct pose)."""
        pr = self.problem
        if pr.prescribed.size:  # prescribed coordinates follow the frame scored, not the pose's own frame
            self.cost_evaluations += 2 * len(frames)
            out = []
            for f in (frames, sources):
                Qf = pr.expand(Z[f], frames=frames)[0]
                out.append(self._infeasible(self._pair_cost(self._positions(Qf), Qf, frames)))
            return out[0], out[1]
        poses = np.unique(np.concatenate([frames, sources]))
        Q, _ = pr.expand(Z[poses], frames=poses)
        X = self._recall(Z[poses], poses, Q)
        # kept for the result (marker_positions_at): the last check is at the final solution
        self._poses = (poses, Z[poses].copy(), X, self.kin, self.kin.marker_offset[pr.marker_index].copy())
        # each frame's own J once (frames appear in several pairs), J at the neighbours' poses per pair
        opened = None if pr.loops is None else pr.loops.open
        own = self._pair_cost(X, Q, poses)
        at = np.searchsorted(poses, sources)
        Jn = self._pair_cost(X[at], Q[at], frames)
        if opened is not None:
            own, Jn = np.where(opened, np.inf, own), np.where(opened[at], np.inf, Jn)
        return own[np.searchsorted(poses, frames)], Jn

    def _pair_cost(self, X: np.ndarray, Q: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """J of ``frames`` with the markers at ``X`` and the coordinates at ``Q`` (chunked)."""
        pr = self.problem
        if len(frames) > CHUNK:
            return np.concatenate([self._pair_cost(X[c], Q[c], frames[c]) for c in _chunks(len(frames))])
        w = self._w[frames]
        e = np.where(w[..., None] > 0, X - self._obs0[frames], 0.0)
        J = 0.5 * np.einsum("tm,tmi,tmi->t", w, e, e)
        if pr.task_coords.size:
            d = Q[:, pr.task_coords] - pr.task_targets[frames]
            J = J + 0.5 * (self._tw[frames] * d * d).sum(axis=1)
        if pr.penalty is not None:
            J = J + pr.penalty.cost(Q, frames)
        return J

    def marker_positions_at(self, Z: np.ndarray, frames: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """(n, m, 3) positions of the markers in use for ``frames`` at ``Z`` (full coordinates
        ``Q``): from the neighbour check's forward kinematics when it was at these very poses
        (same model markers), else computed."""
        pr = self.problem
        c = getattr(self, "_poses", None)
        if c is not None and c[3] is self.kin and np.array_equal(c[4], self.kin.marker_offset[pr.marker_index]):
            at = np.searchsorted(c[0], frames)
            if np.all(at < len(c[0])) and np.array_equal(c[0][np.minimum(at, len(c[0]) - 1)], frames) \
                    and np.array_equal(c[1][at], Z):
                return c[2][at]
        self.cost_evaluations += len(frames)
        return self._positions(Q)

    def _positions(self, Q: np.ndarray) -> np.ndarray:
        """(n, m, 3) positions of the markers in use at full coordinates ``Q``, in chunks."""
        idx = self.problem.marker_index
        if len(Q) <= CHUNK:
            return self.kin.marker_positions(Q, idx)
        return np.concatenate([self.kin.marker_positions(Q[c], idx) for c in _chunks(len(Q))])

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
            self._base = {"Z": Z_base.copy(), "kin": kin, "Q": Q, "D": D, "R": ev[0], "Xi": ev[2],
                          "X": kin._marker_points(ev[0], ev[1], pr.marker_index), "offsets": offsets.copy(), "g": g}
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


def _lower(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a < b by more than 1e-9·(1 + |b|), or a finite where b is +inf (an infeasible point)."""
    with np.errstate(invalid="ignore"):
        return (a < b - 1e-9 * (1 + np.abs(b))) | (np.isfinite(a) & ~np.isfinite(b))


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched A x = b (n, k, k), (n, k); least squares for frames whose A is singular."""
    try:
        return np.linalg.solve(A, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return np.stack([np.linalg.lstsq(a, r, rcond=None)[0] for a, r in zip(A, b)])


def _clip(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """np.clip(x, lo, hi) as a new array (two ufunc calls: np.clip's wrapper costs more on small arrays)."""
    return np.minimum(np.maximum(x, lo), hi)


def _chunks(n: int) -> list[slice]:
    """``n`` rows in equal slices of at most ``CHUNK``."""
    k = -(-n // CHUNK)
    edges = np.linspace(0, n, k + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(edges)]


def _interpolate(knots: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Initial guesses between solved frames: the natural cubic spline through them (linear with
    fewer than four), evaluated at frame indices ``at``.

    knots (n,) increasing, values (n, k), at (m,) → (m, k). The spline's second derivatives M at
    the knots solve the tridiagonal system h[i-1]·M[i-1] + 2(h[i-1] + h[i])·M[i] + h[i]·M[i+1] =
    6·(s[i] − s[i-1]) for the inner knots (h the knot spacings, s the secant slopes; natural ends:
    M = 0 at both ends), solved by the Thomas algorithm over all k columns at once. This is
    ``scipy.interpolate.CubicSpline(knots, values, bc_type="natural")`` (tested against it to
    round-off) without importing ``scipy.interpolate``, which alone costs 0.4–0.6 s: more than a
    whole 267-frame IK solve, paid by every ``python -m osimlite.ik`` run.
    """
    knots = np.asarray(knots, float)
    values = np.asarray(values, float)
    at = np.asarray(at, float)
    n = len(knots)
    if n < 4:
        return np.stack([np.interp(at, knots, values[:, k]) for k in range(values.shape[1])], axis=1)
    h = np.diff(knots)                                   # (n-1,)
    s = np.diff(values, axis=0) / h[:, None]             # (n-1, k)
    rhs = 6.0 * (s[1:] - s[:-1])                         # (n-2, k): inner knots 1..n-2
    diag = 2.0 * (h[:-1] + h[1:])
    off = h[1:-1]                                        # couples inner knots i and i+1
    c = np.empty(n - 2)
    d = np.empty_like(rhs)
    c[0] = off[0] / diag[0]
    d[0] = rhs[0] / diag[0]
    for i in range(1, n - 2):                            # forward sweep
        den = diag[i] - off[i - 1] * c[i - 1]
        c[i] = off[i] / den if i < n - 3 else 0.0
        d[i] = (rhs[i] - off[i - 1] * d[i - 1]) / den
    M = np.zeros((n, values.shape[1]))
    M[n - 2] = d[n - 3]
    for i in range(n - 4, -1, -1):                       # back substitution
        M[i + 1] = d[i] - c[i] * M[i + 2]
    j = np.clip(np.searchsorted(knots, at, side="right") - 1, 0, n - 2)
    hj = h[j][:, None]
    a = (knots[j + 1] - at)[:, None]
    b = (at - knots[j])[:, None]
    return ((M[j] * a ** 3 + M[j + 1] * b ** 3) / (6.0 * hj)
            + (values[j] / hj - M[j] * hj / 6.0) * a + (values[j + 1] / hj - M[j + 1] * hj / 6.0) * b)
