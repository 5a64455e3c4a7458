"""The marker-refinement objective of one trial, and its derivatives through IK.

The upper-level variables u are marker locations (m, each in its marker's parent frame).
For each trial, IK gives per-frame coordinates z*(u) that minimise OpenSim's IK
objective J_t(z, u). The refinement objective is a sum of squared residuals:

* ``objective="toolbox"`` (Price et al.'s code): ρ_t = 1000·TSE_t for the frames
  t = 3 … N−3 (0-based; the toolbox's parser dropped the first 3 and last 2 IK frames),
  TSE_t the unweighted total squared marker error in m² (so Σ ρ_t² = Σ (1000·TSE)²);
* ``objective="least_squares"``: ρ_t = 1000·√(2·J_t), i.e. Σ ρ_t² is the IK objective summed
  over all frames in mm² (Σ_t Σ_i wᵢ/W_t ‖eᵢ‖²);

plus coordinate penalties σ_t = √(k/|frames|)·s·(q_t − target) (s = 180/π for rotational
coordinates — degrees — and 1000 for translational — mm): k·mean(q²) for the pelvis tilt.

Derivatives (implicit differentiation): at the IK optimum ∇_z J_t = 0, so
dz*/du = −H_t⁻¹ ∂(∇_z J_t)/∂u with H_t the exact Hessian of J_t. For a residual r_t of
frame t, dr_t/du = ∂r_t/∂u − λ_tᵀ ∂(∇_z J_t)/∂u with the adjoint λ_t = H_t⁻¹ ∂r_t/∂z. The
adjoint systems are solved by iterative refinement preconditioned with the Newton Hessian
H_GN + C of the evaluation's IK re-solve (:mod:`osimlite.refine.resolve`; the Gauss-Newton
Hessian without one), the exact Hessian-vector products coming from finite differences of the
analytic gradient (one batched evaluation per refinement step).

For a marker i at x = o_b + R_b·(p_f + R_f·u_i) (R_b, o_b its body's pose in ground,
(R_f, p_f) its frame in the body), ∂x/∂u_i = A_i = R_b·R_f and, with e_i = x_i − o_i,
ω_c the ground angular velocity of coordinate c and ŵ_i = w_i/W:
∂(∂J/∂q_c)/∂u_i = ŵ_i (J_i[:, c] + e_i × ω_c)ᵀ A_i.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..ik.problem import IKProblem
from ..ik.solver import BatchSolver
from ..model.kinematics import GROUND, _cross3
from ..model.model import TRANSLATIONAL
from .resolve import NewtonResolve


@dataclass
class Penalty:
    """k·mean over ``frames`` of (s·(q − target))², s = deg/rad or mm/m; ``target`` in those
    display units (degrees or mm). ``frames``: IK frame indices (0-based), None = all."""
    coordinate: str
    weight: float
    frames: Sequence[int] | None = None
    target: float = 0.0


@dataclass
class TermValue:
    """One evaluation of a trial's objective."""
    total: float
    marker_cost: float
    penalty_cost: float
    avg_rms_mm: float
    residuals: np.ndarray = field(repr=False, default=None)


class TrialTerm:
    """A trial's IK problem and its share of the refinement objective — or several trials of
    one model stacked into one problem (:meth:`stacked`): their frames share the batched IK,
    adjoint and gradient evaluations, while the objective is each trial's (its own trimmed
    frames, its own penalty means), summed."""

    def __init__(self, problem: IKProblem, objective: str = "toolbox", penalties: Sequence[Penalty] = (),
                 trim: tuple[int, int] = (3, 2), name: str = "", segments: Sequence[tuple[int, int]] | None = None,
                 marker_counts: Sequence[int] | None = None, frame_weights: np.ndarray | None = None,
                 task_weights: np.ndarray | None = None):
        """``segments``, ``marker_counts``, ``frame_weights``, ``task_weights``: for stacked trials
        (see :meth:`stacked`): each trial's frame range, its number of markers in use, and the
        stacked solver's per-frame weights."""
        if objective not in ("toolbox", "least_squares"):
            raise ValueError(f"objective must be 'toolbox' or 'least_squares', got {objective!r}")
        self.problem = problem
        N = problem.n_frames
        self.segments = [(0, N)] if segments is None else [(int(a), int(b)) for a, b in segments]
        self.n_trials = len(self.segments)
        self.solver = (BatchSolver(problem) if segments is None else
                       BatchSolver(problem, frame_weights=frame_weights, task_weights=task_weights,
                                   segments=self.segments))
        self.objective = objective
        self.name = name
        model = problem.model
        counts = [len(problem.marker_names)] if marker_counts is None else list(marker_counts)
        self._marker_count = np.empty(N)
        self.segment_marker_frames = []
        for (a, b), c in zip(self.segments, counts):
            self._marker_count[a:b] = max(1, c)
            if objective == "toolbox":
                lo, hi = trim
                self.segment_marker_frames.append(np.arange(a + lo, max(a + lo, b - hi)))
            else:
                self.segment_marker_frames.append(np.arange(a, b))
        self.marker_frames = np.concatenate(self.segment_marker_frames)
        self.penalties = []
        for p in penalties:
            ci = model.coordinate_index(p.coordinate)
            mt = model.coordinates[ci].motion_type
            scale = 1000.0 if mt == TRANSLATIONAL else (180.0 / np.pi)
            for a, b in self.segments:   # one entry per trial: its own mean over its own frames
                n = b - a
                frames = np.arange(n) if p.frames is None else np.asarray(p.frames, dtype=int)
                if frames.size and (frames.min() < -n or frames.max() >= n):
                    raise ValueError(f"penalty on {p.coordinate!r}: frames {frames.min()}..{frames.max()} outside "
                                     f"the trial's {n} IK frames")
                self.penalties.append((ci, float(p.weight), np.mod(frames, n) + a, float(p.target) / scale, scale))
        self.Z: np.ndarray | None = None
        self.newton = NewtonResolve(self.solver)
        self.trial_problems = [problem] if segments is None else []   # stacked(): the trials' own
        self.trial_names = [name] if segments is None else []
        self._spec = (objective, list(penalties), tuple(trim))

    @classmethod
    def stacked(cls, problems: Sequence[IKProblem], objective: str = "toolbox", penalties: Sequence[Penalty] = (),
                trim: tuple[int, int] = (3, 2), names: Sequence[str] = ()) -> "TrialTerm":
        """One term for several trials of one model (``refine.batch.stackable``): their frames
        stacked as :func:`osimlite.ik.solve_ik_many` stacks them. Its objective, gradient and IK
        are the sum of the trials' own terms (to the solver's tolerance)."""
        from ..ik.result import _stack_problems
        stacked, w, tw, segments = _stack_problems(list(problems))
        term = cls(stacked, objective, penalties, trim, name=" + ".join(names), segments=segments,
                   marker_counts=[len(p.marker_names) for p in problems], frame_weights=w, task_weights=tw)
        term.trial_problems, term.trial_names = list(problems), list(names)
        return term

    def split(self, Z: np.ndarray | None = None) -> list[np.ndarray]:
        """Each trial's rows of ``Z`` (default: the current solution)."""
        Z = self.Z if Z is None else Z
        return [Z[a:b] for a, b in self.segments]

    # ------------------------------------------------------------ IK
    def solve(self, cold: bool = False) -> np.ndarray:
        """IK over the trial (warm from the last solution unless ``cold``)."""
        if cold or self.Z is None:
            self.solver.Z = None
            self.Z = self.solver.solve()
        else:
            self.solver.refresh()
            self.Z = self.solver.solve(self.Z)
        self.H0inv = None
        self.newton.stale = True
        return self.Z

    def quick_solve(self, Z_base: np.ndarray, hessian: str = "exact") -> np.ndarray:
        """Warm re-solve from ``Z_base`` after a small model change (see
        :meth:`BatchSolver.warm_resolve`)."""
        return self.solver.warm_resolve(Z_base, hessian)

    #: relative tolerance (of max |b|) of the gradient's adjoint systems
    ADJOINT_RTOL = 1e-5
    #: an adjoint refinement step is not verified when its predicted residual is below this
    #: fraction of the tolerance (see :meth:`_adjoint`)
    ADJOINT_PREDICT_SAFETY = 0.1

    def newton_solve(self, Z_base: np.ndarray, xtol: float | None = None) -> np.ndarray:
        """Warm re-solve from ``Z_base`` after all markers moved a little (the gradient method's
        evaluations): chord-Newton with a kept Newton inverse (:class:`NewtonResolve`), whose
        inverse and final gradient the adjoint systems then reuse."""
        self.Z = self.newton(Z_base, xtol)
        return self.Z

    @property
    def H0inv(self):
        return getattr(self.solver, "H0inv", None)

    @H0inv.setter
    def H0inv(self, value):
        self.solver.H0inv = value

    # ------------------------------------------------------------ objective
    def _errors(self, Z):
        pr = self.problem
        Q, _ = pr.expand(Z)
        X = pr.model.kinematics.marker_positions(Q, pr.marker_index)
        e = X - pr.observed
        e2 = np.where(np.isfinite(e).all(axis=2), (e * e).sum(axis=2), 0.0)
        return Q, X, e2

    def residuals(self, Z: np.ndarray | None = None) -> np.ndarray:
        """The residual vector (marker term, then each penalty)."""
        return self.evaluate(Z).residuals

    def evaluate(self, Z: np.ndarray | None = None, Q: np.ndarray | None = None,
                 X: np.ndarray | None = None) -> TermValue:
        """The trial's objective at ``Z`` (default: the current solution); ``Q``, ``X``: the full
        coordinates and the markers' positions there, if already at hand."""
        Z = self.Z if Z is None else Z
        pr = self.problem
        if Q is None or X is None:
            Q, _, e2 = self._errors(Z)
        else:
            e = X - pr.observed
            e2 = np.where(np.isfinite(e).all(axis=2), (e * e).sum(axis=2), 0.0)
        tse = e2.sum(axis=1)
        mf = self.marker_frames
        if self.objective == "toolbox":
            rho = 1000.0 * tse[mf]
        else:
            J = self.solver.objective(Z, np.arange(len(Z)))
            rho = 1000.0 * np.sqrt(np.maximum(2.0 * J[mf], 0.0))
        parts = [rho]
        pen = 0.0
        for ci, k, frames, target, scale in self.penalties:
            sig = np.sqrt(k / len(frames)) * scale * (Q[frames, ci] - target)
            parts.append(sig)
            pen += float(sig @ sig)
        r = np.concatenate(parts)
        mc = float(rho @ rho)
        rms = np.sqrt(tse / self._marker_count) * 1000.0
        means = [float(rms[f].mean()) for f in self.segment_marker_frames if f.size]
        return TermValue(mc + pen, mc, pen, float(np.mean(means)) if means else 0.0, r)

    # ------------------------------------------------------------ derivatives
    def _pieces(self, Z):
        """Per-frame derivative pieces at the optimum ``Z`` (see the module docstring)."""
        pr = self.problem
        kin = pr.model.kinematics
        T, nz = Z.shape
        Q, D = pr.expand(Z, derivative=True)
        nc = pr.model.n_coordinates
        Dm = D if D is not None else np.broadcast_to(np.eye(nc)[:, pr.free], (T, nc, nz))
        R, p, Xi = kin.evaluate(Q, twists=True)
        X, Jq = kin.marker_positions_and_jacobian(Q, pr.marker_index, (R, p, Xi))   # (T,m,3), (T,m,3,nc)
        present = np.all(np.isfinite(pr.observed), axis=2)
        e = np.where(present[..., None], X - np.nan_to_num(pr.observed), 0.0)
        w = self.solver._w                                                 # (T, m) ŵ
        Jz = Jq @ Dm[:, None]                                              # (T, m, 3, nz)
        bodies = kin.marker_body[pr.marker_index]
        A = np.empty((T, len(bodies), 3, 3))                               # ∂x_i/∂u_i = R_b R_f
        for k, mi in enumerate(pr.marker_index):
            _, Rf, _ = kin.frame_in_base(pr.model.markers[mi].parent_frame)
            b = bodies[k]
            A[:, k] = Rf if b == GROUND else R[:, b] @ Rf
        omega = np.swapaxes(Xi[:, :3, :], 1, 2)                            # (T, nc, 3)
        mask = np.zeros((len(bodies), nc))
        ng = bodies != GROUND
        mask[ng] = kin.body_coord_mask[bodies[ng]]
        C = _cross3(e[:, :, None, :], omega[:, None, :, :]) * mask[None, :, :, None]   # (T, m, nc, 3)
        G = w[..., None, None] * ((np.swapaxes(Jq, 2, 3) + C) @ A)         # ∂(∇_q J)/∂u_i (T, m, nc, 3)
        Gz = np.swapaxes(Dm, 1, 2)[:, None] @ G                            # ∂(∇_z J)/∂u_i (T, m, nz, 3)
        return dict(Q=Q, Dm=Dm, e=e, w=w, Jz=Jz, A=A, Gz=Gz)

    def _param_columns(self, params):
        key = tuple(params)
        if getattr(self, "_cols_key", None) == key:
            return self._cols
        self._cols_key = key
        self._cols = self._param_columns_uncached(params)
        return self._cols

    def _param_columns_uncached(self, params):
        pidx = {int(mi): k for k, mi in enumerate(self.problem.marker_index)}
        cols = np.array([pidx.get(int(mi), -1) for mi, _ in params], dtype=int)
        axes = np.array([a for _, a in params], dtype=int)
        return cols, axes

    def gradient(self, params: Sequence[tuple[int, int]], Z: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        """The trial's objective F = Σ r² and dF/du (n_params,) at the IK optimum, with one
        adjoint system per frame (λ_t = H_t⁻¹ Σ_k 2 r_tk ∂r_tk/∂z, warm-started).

        Without forming any Jacobian: with μ = D·λ (the adjoint in coordinate space) and
        (ω_b, v_b) = Σ_c μ_c ξ_c over the coordinates moving body b, marker i's adjoint
        term is μᵀ∂(∇_q J)/∂u_i = ŵ_i (v_b + ω_b × x_i + e_i × ω_b)ᵀ A_i."""
        Z = self.Z if Z is None else Z
        pr = self.problem
        kin = pr.model.kinematics
        T = Z.shape[0]
        Q, D = pr.expand(Z, derivative=True)
        nc = pr.model.n_coordinates
        ev = kin.evaluate(Q, twists=True)
        R, p, Xi = ev
        X = kin._marker_points(R, p, pr.marker_index)
        present = np.all(np.isfinite(pr.observed), axis=2)
        e = np.where(present[..., None], X - np.nan_to_num(pr.observed), 0.0)
        w = self.solver._w
        val = self.evaluate(Z, Q=Q, X=X)
        r = val.residuals
        mf = self.marker_frames
        n_mf = len(mf)
        bq = np.zeros((T, nc))
        if self.objective == "toolbox":
            rho = r[:n_mf]
            # ∂TSE/∂q = 2 Σ_i J_iᵀ e_i (e = 0 for a missing marker), with marker i's Jacobian column
            # J_ic = v_c + ω_c × x_i from coordinate c's ground twist (c moving i's body):
            # g1_c = Σ_i J_icᵀ e_i = v_c·Σ_i e_i + ω_c·Σ_i x_i × e_i over the markers c moves
            mask_m = self._marker_coord_mask(kin)
            se = np.einsum("tmk,mc->tkc", e[mf], mask_m)
            sxe = np.einsum("tmk,mc->tkc", _cross3(X[mf], e[mf]), mask_m)
            g1 = np.einsum("tkc,tkc->tc", Xi[mf, 3:, :], se) + np.einsum("tkc,tkc->tc", Xi[mf, :3, :], sxe)
            bq[mf] = (2.0 * rho * 1000.0 * 2.0)[:, None] * g1
            explicit = np.zeros(e.shape)       # ∂F/∂x_i at fixed z, per frame (then times ∂x_i/∂u_i)
            explicit[mf] = (2.0 * rho * 1000.0 * 2.0)[:, None, None] * e[mf]
        else:  # envelope theorem: d(Σ ρ²)/du = Σ_t 2e6·∂J_t/∂u
            explicit = 2e6 * w[..., None] * e
            explicit[np.setdiff1d(np.arange(T), mf)] = 0.0
        off = n_mf
        for ci, wk, pf, target, scale in self.penalties:
            sig = r[off:off + len(pf)]
            off += len(pf)
            np.add.at(bq[:, ci], pf, 2.0 * sig * np.sqrt(wk / len(pf)) * scale)
        b = bq[:, pr.free] if D is None else np.einsum("tc,tcz->tz", bq, D)
        kept = self.newton.g_at
        g0 = kept[1] if kept is not None and kept[0] is Z else None
        lam = self._adjoint(Z, np.arange(T), b[:, :, None], self.ADJOINT_RTOL, 30, warm=getattr(self, "_lam", None),
                            forward=True, g0=g0)[:, :, 0]
        self._lam = lam[:, :, None]
        if D is None:
            mu = np.zeros((T, nc))
            mu[:, pr.free] = lam
        else:
            mu = np.einsum("tcz,tz->tc", D, lam)
        mask = self._marker_coord_mask(kin)
        tw = np.swapaxes((Xi * mu[:, None, :]) @ mask.T, 1, 2)            # (T, m, 6): Σ_c μ_c ξ_c per marker
        om, v = tw[..., :3], tw[..., 3:]
        term = w[..., None] * (v + _cross3(om, X) + _cross3(e, om))
        gm = self._through_locations(R, explicit - term)                  # (m, 3)
        cols, axes = self._param_columns(params)
        grad = np.where(cols >= 0, gm[np.maximum(cols, 0), axes], 0.0)
        return val.total, grad

    def _marker_coord_mask(self, kin) -> np.ndarray:
        """(m, nc) 1 where coordinate c moves the body of marker i (in use), else 0."""
        pr = self.problem
        bodies = kin.marker_body[pr.marker_index]
        mask = np.zeros((len(bodies), pr.model.n_coordinates))
        ng = bodies != GROUND
        mask[ng] = kin.body_coord_mask[bodies[ng]]
        return mask

    def _through_locations(self, R, Y) -> np.ndarray:
        """(m, 3) Σ_t Y_tiᵀ·∂x_i/∂u_i = (Σ_t R_b(t)ᵀ Y_ti)ᵀ R_f for ``Y`` (T, m, 3) (a gradient
        with respect to the markers' ground positions, per frame), without forming the
        (T, m, 3, 3) Jacobians ∂x_i/∂u_i = R_b·R_f."""
        pr = self.problem
        kin = pr.model.kinematics
        bodies = kin.marker_body[pr.marker_index]
        Rf = np.array([kin.frame_in_base(pr.model.markers[mi].parent_frame)[1] for mi in pr.marker_index])
        y = Y.sum(axis=0)                                                  # ground markers: R_b = I
        ng = bodies != GROUND
        if ng.any():
            y[ng] = np.einsum("tmji,tmj->mi", R[:, bodies[ng]], Y[:, ng])
        return np.einsum("mj,mjk->mk", y, Rf)

    def jacobian(self, params: Sequence[tuple[int, int]], Z: np.ndarray | None = None,
                 tol: float = 1e-6, max_refine: int = 30) -> np.ndarray:
        """d(residuals)/du (n_r, n_params) at the IK optimum ``Z`` (default: the last solve).

        ``params``: (model marker index, axis 0..2) of each upper-level variable."""
        Z = self.Z if Z is None else Z
        T, nz = Z.shape
        frames = np.arange(T)
        P = self._pieces(Z)
        e, Jz, A, Gz, Dm = P["e"], P["Jz"], P["A"], P["Gz"], P["Dm"]
        mf = self.marker_frames
        K = 1 + len(self.penalties)
        bz = np.zeros((T, nz, K))
        if self.objective == "toolbox":
            bz[:, :, 0] = 2.0 * np.einsum("tmi,tmiz->tz", e, Jz) * 1000.0
            du_explicit = 2.0 * 1000.0 * np.einsum("tmi,tmij->tmj", e, A)
        else:
            J = self.solver.objective(Z, frames)
            rho = 1000.0 * np.sqrt(np.maximum(2.0 * J, 1e-300))
            # ρ = 1000·√(2J): ∂ρ/∂z = 0 at the optimum (envelope); ∂ρ/∂u_i = (1e6/ρ)·ŵ eᵀA
            du_explicit = (1e6 / rho)[:, None, None] * P["w"][..., None] * np.einsum("tmi,tmij->tmj", e, A)
        for k, (ci, wk, pf, target, scale) in enumerate(self.penalties, start=1):
            bz[pf, :, k] = np.sqrt(wk / len(pf)) * scale * Dm[pf, ci, :]
        lam = self._adjoint(Z, frames, bz, tol, max_refine)                # (T, nz, K)
        cols_m, axes = self._param_columns(params)
        use = cols_m >= 0
        n_p = len(params)
        dg = np.zeros((T, nz, n_p))                                        # ∂(∇_z J)/∂u per parameter
        total0 = np.zeros((T, n_p))
        if use.any():
            dg[:, :, use] = np.transpose(Gz[:, cols_m[use], :, axes[use]], (1, 2, 0))
            total0[:, use] = du_explicit[:, cols_m[use], axes[use]]
        total0 -= np.einsum("tz,tzp->tp", lam[:, :, 0], dg)
        rows = [total0[mf]]  # marker-term rows, then each penalty's
        for k, (ci, wk, pf, target, scale) in enumerate(self.penalties, start=1):
            rows.append(-np.einsum("tz,tzp->tp", lam[pf, :, k], dg[pf]))
        return np.concatenate(rows, axis=0)

    def _adjoint(self, Z, frames, B, tol, max_refine, warm=None, forward: bool = False, g0=None):
        """Solve H_t λ_t = B_t (T, nz, K) with the exact Hessian H_t, by iterative refinement
        x ← x + P⁻¹ (B − H x) from P⁻¹B, P⁻¹ the Newton inverse of the term's last re-solve
        (:class:`NewtonResolve`) — or, without one, the Gauss-Newton inverse
        (:meth:`_adjoint_preconditioner`) from ``warm`` (or P⁻¹B); H x by central differences
        of the analytic gradient (forward differences from ``g0`` = ∇J(Z) with ``forward``)."""
        s = self.solver
        newton = self.newton.Pinv
        if newton is not None and newton.shape[0] == len(frames):
            # the Newton inverse of the chord re-solve that gave Z (nearly H⁻¹): one or two
            # refinement steps instead of five with the Gauss-Newton inverse
            Hinv, warm = newton, None
        else:
            Hinv = self._adjoint_preconditioner(Z, frames)
        x = Hinv @ B
        if warm is not None and warm.shape == B.shape and np.isfinite(warm).all():
            x = warm
        bn = np.abs(B).max() + 1e-300
        last = np.inf
        if forward and g0 is None:   # ∇J at Z (forward differences), unless the caller has it
            g0 = s.normal_equations(Z, frames, hessian=False)[1]
        elif not forward:
            g0 = None
        cold = x is not warm
        for it in range(max_refine):
            r = B - self._hvp(Z, frames, x, g0=g0)
            rn = np.abs(r).max()
            if rn <= tol * bn or rn > 0.5 * last:   # converged, or at the finite-difference noise floor
                break
            last = rn
            x = x + Hinv @ r
            if it == 0 and cold:
                # from x₀ = P⁻¹B the residual r₀ = (I − HP⁻¹)B shows each frame's contraction
                # ρ_t = |r₀|/|B| of the iteration; the next residual is then about ρ·|r₀|: when
                # that is below a tenth of the tolerance, x₁ is returned without another H·x
                Bt = np.abs(B).max(axis=(1, 2))
                rho = float(np.max(np.abs(r).max(axis=(1, 2)) / np.where(Bt > 0, Bt, np.inf)))
                if rho * rn <= self.ADJOINT_PREDICT_SAFETY * tol * bn:
                    break
        if Hinv is newton and it > 2:  # the Newton inverse has drifted: recompute it at the next re-solve
            self.newton.stale = True
        return x

    # ---- IK with a null space (amputee models: knee flexion against a free socket with no
    # marker on the residual limb between them) -----------------------------------------------
    NULL_SPACE_RTOL = 1e-9

    def _adjoint_preconditioner(self, Z, frames) -> np.ndarray:
        """(T, nz, nz) inverse of the Gauss-Newton Hessian, regularised by δ_t = 1e-9·λ_max(H_t).

        Where the IK leaves a direction free (the marker positions do not change along it, so
        H_t is singular), the marker residuals' ∂r/∂z has no component along it and the adjoint
        system is consistent; δ_t keeps round-off from being amplified by 1/λ ≈ 1e16 along that
        direction while changing the solution by < 1e-9/λ_min relative in every observed one.
        The solver's cached chord-Newton inverse (regularised by 1e-14) is used when the
        Hessian is well conditioned."""
        cached = self.H0inv
        _, _, Hgn = self.solver.normal_equations(Z, frames)
        ev = np.linalg.eigvalsh(Hgn)
        lam_max = np.maximum(ev[:, -1], 1e-300)
        singular = ev[:, 0] < self.NULL_SPACE_RTOL * lam_max
        if cached is not None and cached.shape[0] == len(frames) and not singular.any():
            return cached  # the Gauss-Newton inverse of a nearby point is a fine preconditioner
        nz = Hgn.shape[-1]
        delta = np.where(singular, self.NULL_SPACE_RTOL * lam_max, 1e-14)
        return np.linalg.inv(Hgn + delta[:, None, None] * np.eye(nz))

    def _hvp(self, Z, frames, V, h: float = 1e-6, g0=None):
        """H_t·V_t (T, nz, K) by central differences of ∇J along each column (forward
        differences from ``g0`` = ∇J(Z) when given: half the cost, O(h) error)."""
        T, nz, K = V.shape
        scale = np.abs(V).max(axis=1, keepdims=True)                      # (T, 1, K)
        scale = np.where(scale > 0, scale, 1.0)
        U = V / scale
        if g0 is not None:
            Zp = Z[None] + h * np.moveaxis(U, 2, 0)                        # (K, T, nz)
            _, g, _ = self.solver.normal_equations(Zp.reshape(-1, nz), np.tile(frames, K), hessian=False)
            Hu = (g.reshape(K, T, nz) - g0[None]) / h
            return np.moveaxis(Hu, 0, 2) * scale
        Zp = np.concatenate([Z[None] + h * np.moveaxis(U, 2, 0), Z[None] - h * np.moveaxis(U, 2, 0)])  # (2K, T, nz)
        _, g, _ = self.solver.normal_equations(Zp.reshape(-1, nz), np.tile(frames, 2 * K), hessian=False)
        g = g.reshape(2 * K, T, nz)
        Hu = (g[:K] - g[K:]) / (2 * h)                                     # (K, T, nz)
        return np.moveaxis(Hu, 0, 2) * scale
