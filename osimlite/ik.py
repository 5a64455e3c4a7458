"""Inverse kinematics: OpenSim's InverseKinematicsTool problem, solved to its optimum.

Per frame t, with markers in use i (weights wᵢ), the markers F(t) observed in that frame
and W = Σ_{i∈F} wᵢ, OpenSim minimises (``opensim-semantics.md`` §6.4)

    J(q) = Σ_{i∈F} wᵢ ‖pᵢ(q) − xᵢ(t)‖² / (2W) + Σⱼ wⱼ (qⱼ − q_ref,ⱼ(t))² / 2

over the coordinates that are not locked (held at their default), with clamped
coordinates bounded by their range and CoordinateCouplerConstraints enforced exactly
(the dependent coordinate is eliminated: q_dep = s·f(q_indep)).

We solve every frame at once with a batched Levenberg-Marquardt on the Gauss-Newton
normal equations (assembled from ground twists without forming the Jacobian, see
:meth:`Kinematics.marker_normal_equations`), to a tight tolerance. Frame 1 starts from
the default pose as in OpenSim; later frames start from a solved neighbour.
"""
from __future__ import annotations

import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .errors import OsimliteError
from .kinematics import GROUND as GROUND_BODY
from .model import ROTATIONAL, Model


class IKError(OsimliteError, ValueError):
    """The IK problem cannot be posed (no marker in common, empty time range, ...)."""


class IKWarning(UserWarning):
    """Something OpenSim would silently accept or fail on; osimlite carries on and says so."""


@dataclass
class CoordinateTask:
    """Track coordinate ``name`` with ``weight``; the target (rad / m) per frame comes from
    ``value_type``: ``default_value`` (model default), ``manual_value`` (``value``) or
    ``from_file`` (column ``name`` of ``coordinate_data``)."""
    name: str
    weight: float
    value_type: str = "default_value"
    value: float = 0.0


# ====================================================================== problem
@dataclass
class IKProblem:
    """Everything the solver needs, compiled from a model, marker data and tasks."""
    model: Model
    times: np.ndarray            # (T,) frame times (s), as in the marker file
    rows: np.ndarray             # (T,) row indices into the marker file
    marker_names: list[str]      # markers in use, marker-file order
    marker_index: np.ndarray     # (m,) indices into model.markers
    weights: np.ndarray          # (m,) task weights
    observed: np.ndarray         # (T, m, 3) metres, ground; NaN where missing
    task_coords: np.ndarray      # (k,) coordinate indices with a task
    task_weights: np.ndarray     # (k,)
    task_targets: np.ndarray     # (T, k) rad / m
    free: np.ndarray             # (nz,) coordinate indices solved for
    fixed: np.ndarray            # coordinate indices held at ``fixed_values``
    fixed_values: np.ndarray
    couplers: list               # enforced CoordinateCouplers in evaluation order
    lower: np.ndarray            # (nz,) bounds of the free coordinates
    upper: np.ndarray
    warnings: list[str] = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return len(self.times)

    def frame_weights(self) -> np.ndarray:
        """(T, m) per-frame marker weights wᵢ/W (0 for markers missing in that frame)."""
        present = np.all(np.isfinite(self.observed), axis=2)
        w = np.where(present, self.weights[None, :], 0.0)
        W = w.sum(axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(W > 0, w / W, 0.0)

    # ---------------------------------------------------------------- z <-> q
    def expand(self, Z: np.ndarray, derivative: bool = False):
        """Full coordinates Q (T, nc) from free ones Z (T, nz), and dQ/dZ (T, nc, nz) if asked
        (None when the map is a plain selection)."""
        T = Z.shape[0]
        nc = self.model.n_coordinates
        Q = np.empty((T, nc))
        Q[:, self.free] = Z
        Q[:, self.fixed] = self.fixed_values
        D = None
        if derivative and self.couplers:
            D = np.zeros((T, nc, len(self.free)))
            D[:, self.free, np.arange(len(self.free))] = 1.0
        for cp in self.couplers:
            Xin = Q[:, cp.indep_idx]
            Q[:, cp.dep_idx] = cp.scale * np.asarray(cp.function.value_n(Xin), float)
            if D is not None:
                G = cp.scale * np.asarray(cp.function.gradient_n(Xin), float).reshape(T, -1)
                D[:, cp.dep_idx, :] = np.einsum("tk,tkz->tz", G, D[:, cp.indep_idx, :])
        return Q, D


@dataclass
class _Coupler:
    dep_idx: int
    indep_idx: np.ndarray
    function: object
    scale: float


def select_rows(times: np.ndarray, time_range) -> np.ndarray:
    """Rows OpenSim solves for ``time_range`` (§6.7): nearest rows to the clipped start and
    end (exact ties go to the later row), both inclusive."""
    t = np.asarray(times, float)
    if t.size == 0:
        raise IKError("the marker file has no frames")
    t0, t1 = time_range if time_range is not None else (-np.inf, np.inf)
    start, end = max(t0, t[0]), min(t1, t[-1])
    if end < start:
        raise IKError(f"time range {t0:g}..{t1:g} s lies outside the data ({t[0]:g}..{t[-1]:g} s)")

    def nearest(x):
        d = np.abs(t - x)
        return int(np.flatnonzero(d == d.min())[-1])

    return np.arange(nearest(start), nearest(end) + 1)


def build_problem(model: Model, markers, marker_weights: Mapping[str, float] | None = None,
                  coordinate_tasks: Sequence[CoordinateTask] = (), time_range=None,
                  coordinate_data=None, rows: np.ndarray | None = None) -> IKProblem:
    """Compile the IK problem (markers in use, weights, locks, couplers, bounds, targets).

    ``markers``: a :class:`TRCData` (or a path to a .trc). ``marker_weights``: applied
    marker tasks {name: weight}; None or empty means every marker weight 1 (OpenSim's
    rule). ``time_range``: (start, end) in s; None solves the whole file. ``coordinate_data``:
    a DataFrame as returned by :func:`read_mot` for ``from_file`` tasks.
    """
    from .formats.trc import TRCData, read_markers
    trc = markers if isinstance(markers, TRCData) else read_markers(markers)
    notes: list[str] = []
    model_names = set(model.marker_names)
    if marker_weights:
        used = [n for n in trc.marker_names if n in marker_weights and n in model_names]
        absent = [n for n in marker_weights if n not in trc.marker_names]
        if absent:
            notes.append(f"marker tasks name markers absent from the marker file (ignored): {', '.join(absent)}")
        not_model = [n for n in marker_weights if n not in model_names]
        if not_model:
            notes.append(f"marker tasks name markers not in the model (ignored): {', '.join(not_model)}")
        weights = np.array([float(marker_weights[n]) for n in used])
    else:
        used = [n for n in trc.marker_names if n in model_names]
        weights = np.ones(len(used))
    extra = [n for n in trc.marker_names if n not in model_names]
    if extra:
        notes.append(f"marker file columns that match no model marker (ignored): {', '.join(extra)}")
    if not used:
        raise IKError(f"marker data {trc.path or ''} share no marker with model {model.name!r} "
                      f"(file markers: {', '.join(trc.marker_names[:10])}{'…' if len(trc.marker_names) > 10 else ''})")
    if rows is None:
        rows = select_rows(trc.times, time_range)
    col = [trc.marker_names.index(n) for n in used]
    observed = trc.positions[np.ix_(rows, col)] if len(rows) else np.zeros((0, len(col), 3))
    observed = np.where(np.all(np.isfinite(observed), axis=2, keepdims=True), observed, np.nan)
    times = trc.times[rows]

    # coordinates: locked ones stay at their default; couplers eliminate their dependent
    nc = model.n_coordinates
    cidx = {c.name: i for i, c in enumerate(model.coordinates)}
    couplers = []
    deps = set()
    for cp in model.couplers:
        if not cp.enforced:
            continue
        couplers.append(_Coupler(cidx[cp.dependent], np.array([cidx[n] for n in cp.independent]), cp.function,
                                 cp.scale_factor))
        deps.add(cidx[cp.dependent])
    couplers = _order_couplers(couplers, model)
    locked = [i for i, c in enumerate(model.coordinates) if c.locked and i not in deps]
    free = np.array([i for i in range(nc) if i not in deps and i not in locked], dtype=int)
    fixed = np.array(locked, dtype=int)
    fixed_values = np.array([model.coordinates[i].default_value for i in locked])
    lower = np.full(len(free), -np.inf)
    upper = np.full(len(free), np.inf)
    for k, i in enumerate(free):
        c = model.coordinates[i]
        if c.clamped:
            lower[k], upper[k] = min(c.range), max(c.range)

    tc, tw, tt = [], [], []
    unknown = []
    for task in coordinate_tasks:
        if task.name not in cidx:
            unknown.append(task.name)
            continue
        i = cidx[task.name]
        if task.weight == 0:
            continue
        if i in locked:
            notes.append(f"coordinate task on locked coordinate {task.name!r} ignored (held at its default, as "
                         "OpenSim does)")
            continue
        c = model.coordinates[i]
        if task.value_type == "default_value":
            target = np.full(len(times), c.default_value)
        elif task.value_type == "manual_value":
            target = np.full(len(times), float(task.value))
        elif task.value_type == "from_file":
            target = _coordinate_from_file(coordinate_data, task.name, c.motion_type == ROTATIONAL, times)
        else:
            raise IKError(f"coordinate task {task.name!r}: unknown value_type {task.value_type!r}")
        tc.append(i)
        tw.append(float(task.weight))
        tt.append(target)
    if unknown:
        notes.append(f"coordinate tasks name coordinates not in the model (ignored): {', '.join(unknown)}")
    for n in notes:
        warnings.warn(n, IKWarning, stacklevel=3)
    return IKProblem(model=model, times=times, rows=np.asarray(rows), marker_names=used,
                     marker_index=np.array([model.marker_index(n) for n in used], dtype=int),
                     weights=weights, observed=observed, task_coords=np.array(tc, dtype=int),
                     task_weights=np.array(tw), task_targets=np.array(tt).T.reshape(len(times), len(tc)),
                     free=free, fixed=fixed, fixed_values=fixed_values, couplers=couplers,
                     lower=lower, upper=upper, warnings=notes)


def _order_couplers(couplers: list, model: Model) -> list:
    """Couplers in an order where each dependent is computed after its inputs."""
    out, done = [], set()
    deps = {c.dep_idx for c in couplers}
    pending = list(couplers)
    while pending:
        ready = [c for c in pending if all((i not in deps) or (i in done) for i in c.indep_idx)]
        if not ready:
            names = [model.coordinates[c.dep_idx].name for c in pending]
            raise IKError(f"coordinate couplers form a cycle through {names}")
        for c in ready:
            out.append(c)
            done.add(c.dep_idx)
            pending.remove(c)
    return out


def _coordinate_from_file(data, name: str, rotational: bool, times: np.ndarray) -> np.ndarray:
    """Target of a ``from_file`` task: the column interpolated by a quintic GCV spline (OpenSim's
    GCVSplineSet(5)); rotational columns of a file in degrees are converted to radians."""
    from .functions import GCVSpline
    if data is None:
        raise IKError(f"coordinate task {name!r} is from_file but no coordinate_file was given")
    if name not in data.columns:
        raise IKError(f"coordinate task {name!r}: the coordinate file has no column {name!r}")
    t = data["time"].to_numpy(float)
    y = data[name].to_numpy(float)
    in_degrees = data.attrs.get("inDegrees")
    if rotational and in_degrees is not False:
        y = np.deg2rad(y)
    elif rotational and in_degrees is False:
        warnings.warn(f"coordinate file says inDegrees=no: column {name!r} is used as radians (OpenSim 4.6 would "
                      "treat it as degrees)", IKWarning, stacklevel=4)
    if len(t) >= 6:
        return np.asarray(GCVSpline(x=t, y=y, half_order=3).value(times), float)
    return np.interp(times, t, y)


# ====================================================================== solver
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
        Q, D = pr.expand(Z, derivative=True)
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
        Q, _ = pr.expand(Z)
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
        """Solve every frame. Without ``Z0``: frame 1 from the default pose, every 12th frame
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
        q0, _ = pr.expand(pr.model.default_coordinates()[pr.free][None, :])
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
            stride = 12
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
            Q, D = pr.expand(Z_base, derivative=True)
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


# ====================================================================== result
@dataclass
class IKResult:
    """Coordinates and marker errors per frame, as OpenSim reports them (§6.11).

    ``coordinates`` (T, n_coords) in radians / metres, CoordinateSet order;
    ``marker_errors`` (T, m) unweighted distances (m) of the markers in use (0 where a
    marker is missing); ``total_squared_error`` (m²), ``marker_error_rms`` (m; the
    denominator counts every marker in use, as OpenSim's does) and ``marker_error_max`` (m).
    """
    times: np.ndarray
    coordinates: np.ndarray
    coordinate_names: list[str]
    motion_types: np.ndarray
    marker_names: list[str]
    marker_errors: np.ndarray
    marker_positions: np.ndarray
    objective: np.ndarray
    rows: np.ndarray
    skipped_times: np.ndarray
    seconds: float = 0.0
    name: str = ""
    warnings: list[str] = field(default_factory=list)

    @property
    def total_squared_error(self) -> np.ndarray:
        return (self.marker_errors ** 2).sum(axis=1)

    @property
    def marker_error_rms(self) -> np.ndarray:
        return np.sqrt(self.total_squared_error / max(1, len(self.marker_names)))

    @property
    def marker_error_max(self) -> np.ndarray:
        return self.marker_errors.max(axis=1) if self.marker_errors.size else np.zeros(len(self.times))

    @property
    def worst_marker(self) -> list[str]:
        return [self.marker_names[i] for i in self.marker_errors.argmax(axis=1)] if self.marker_errors.size else []

    def coordinate(self, name: str) -> np.ndarray:
        return self.coordinates[:, self.coordinate_names.index(name)]

    def to_dataframe(self, in_degrees: bool = True):
        """``time`` + coordinates; rotational ones in degrees if ``in_degrees`` (OpenSim's .mot)."""
        import pandas as pd
        vals = self.coordinates.copy()
        if in_degrees:
            rot = self.motion_types == ROTATIONAL
            vals[:, rot] = np.rad2deg(vals[:, rot])
        df = pd.DataFrame(vals, columns=self.coordinate_names)
        df.insert(0, "time", self.times)
        df.attrs["inDegrees"] = in_degrees
        return df

    def errors_dataframe(self):
        import pandas as pd
        return pd.DataFrame({"time": self.times, "total_squared_error": self.total_squared_error,
                             "marker_error_RMS": self.marker_error_rms, "marker_error_max": self.marker_error_max})

    def per_marker_dataframe(self):
        import pandas as pd
        df = pd.DataFrame(self.marker_errors, columns=self.marker_names)
        df.insert(0, "time", self.times)
        return df

    def locations_dataframe(self):
        import pandas as pd
        cols = {"time": self.times}
        for i, n in enumerate(self.marker_names):
            for k, ax in enumerate(("tx", "ty", "tz")):
                cols[f"{n}_{ax}"] = self.marker_positions[:, i, k]
        return pd.DataFrame(cols)

    def summary(self) -> str:
        """One paragraph: frames, mean/max RMS, worst markers, time."""
        if len(self.times) == 0:
            return "IK solved no frame."
        rms = self.marker_error_rms * 1000
        mx = self.marker_error_max * 1000
        mean_err = self.marker_errors.mean(axis=0) * 1000
        worst = np.argsort(mean_err)[::-1][:3]
        w = ", ".join(f"{self.marker_names[i]} {mean_err[i]:.1f} mm" for i in worst)
        skipped = f" {len(self.skipped_times)} frame(s) skipped (no marker observed)." if len(self.skipped_times) else ""
        return (f"IK{(' ' + self.name) if self.name else ''}: {len(self.times)} frames "
                f"({self.times[0]:.5g}–{self.times[-1]:.5g} s) in {self.seconds:.3f} s; marker RMS mean "
                f"{rms.mean():.2f} mm (max {rms.max():.2f} mm), max error {mx.max():.1f} mm; "
                f"worst markers (mean error): {w}.{skipped}")


def _result(problem: IKProblem, solver: BatchSolver, Z: np.ndarray, seconds: float, name: str = "") -> IKResult:
    ok = np.all(np.isfinite(Z), axis=1) if Z.shape[1] else solver._w.sum(axis=1) > 0
    Zs = Z[ok]
    Q, _ = problem.expand(Zs)
    X = problem.model.kinematics.marker_positions(Q, problem.marker_index)
    obs = problem.observed[ok]
    err = np.sqrt(((X - obs) ** 2).sum(axis=2))
    err = np.where(np.isfinite(err), err, 0.0)
    frames = np.flatnonzero(ok)
    obj = solver.objective(Zs, frames) if len(frames) else np.zeros(0)
    return IKResult(times=problem.times[ok], coordinates=Q, coordinate_names=problem.model.coordinate_names,
                    motion_types=problem.model.motion_types(), marker_names=list(problem.marker_names),
                    marker_errors=err, marker_positions=X, objective=obj, rows=problem.rows[ok],
                    skipped_times=problem.times[~ok], seconds=seconds, name=name, warnings=list(problem.warnings))


def solve_ik(model: Model, markers, marker_weights: Mapping[str, float] | None = None,
             coordinate_tasks: Sequence[CoordinateTask] = (), time_range=None, accuracy: float | None = None,
             coordinate_data=None, name: str = "", options: SolverOptions | None = None,
             progress: bool = False) -> IKResult:
    """Inverse kinematics over a marker trial, solved to the optimum.

    ``markers``: TRCData or .trc path; ``marker_weights``: {marker: weight} of the applied
    marker tasks (None: all markers, weight 1); ``coordinate_tasks``: :class:`CoordinateTask`
    list; ``time_range``: (start, end) s, None = whole file; ``accuracy``: accepted for
    compatibility with OpenSim setups — osimlite always converges to the optimum (its
    tolerance is ``options.xtol``). Frames where no weighted marker is observed are skipped
    with a warning. ``progress``: a tqdm bar on stderr for long trials (> 2000 frames) when
    stderr is a terminal.
    """
    t0 = time.perf_counter()
    problem = build_problem(model, markers, marker_weights, coordinate_tasks, time_range, coordinate_data)
    solver = BatchSolver(problem, options)
    bar = None
    if progress and problem.n_frames > 2000 and sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(total=problem.n_frames, desc=f"IK {name}".strip(), unit="frame", file=sys.stderr)
    try:
        Z = solver.solve(progress=bar.update if bar is not None else None)
    finally:
        if bar is not None:
            bar.close()
    res = _result(problem, solver, Z, time.perf_counter() - t0, name)
    if len(res.skipped_times):
        msg = (f"{len(res.skipped_times)} frame(s) have no observed weighted marker and were skipped "
               f"(OpenSim would abort the whole run): t = {', '.join(f'{t:.5g}' for t in res.skipped_times[:10])}")
        warnings.warn(msg, IKWarning, stacklevel=2)
        res.warnings.append(msg)
    return res


# ====================================================================== setup files
def write_ik_outputs(result: IKResult, motion: Path | None, results_dir: Path | None, name: str,
                     report_errors: bool = True, report_marker_locations: bool = False,
                     protect: tuple = ()) -> list[Path]:
    """Write OpenSim's IK files (motion, marker errors, marker locations) plus
    ``<name>_ik_per_marker_errors.sto``; returns the paths written."""
    from .formats.storage import write_mot, write_sto
    written = []
    if motion is not None:
        write_mot(motion, result.to_dataframe(in_degrees=True), in_degrees=True, protect=protect)
        written.append(motion)
    if results_dir is not None:
        if report_errors:
            p = results_dir / f"{name}_ik_marker_errors.sto"
            write_sto(p, result.errors_dataframe(), "Model Marker Errors from IK", protect=protect)
            p2 = results_dir / f"{name}_ik_per_marker_errors.sto"
            write_sto(p2, result.per_marker_dataframe(), "Per-Marker Errors from IK (m)", protect=protect)
            written += [p, p2]
        if report_marker_locations:
            p = results_dir / f"{name}_ik_model_marker_locations.sto"
            write_sto(p, result.locations_dataframe(), "Model Marker Locations from IK", protect=protect)
            written.append(p)
    return written


def setup_tasks(setup) -> tuple[dict[str, float], list[CoordinateTask]]:
    """Marker weights and coordinate tasks of an :class:`IKSetup` (applied tasks only)."""
    weights = setup.marker_weights()
    ctasks = [CoordinateTask(t.name, t.weight, t.value_type, t.value) for t in setup.coordinate_tasks if t.apply]
    return weights, ctasks


def run_ik_setup(path, output=None, results_dir=None, model=None, markers=None, time_range=None,
                 write: bool = True, progress: bool = False) -> IKResult:
    """Do what ``python -m osimlite.ik SETUP`` does: read the setup, solve, write OpenSim's files.

    ``output`` overrides ``output_motion_file``, ``results_dir`` the ``results_directory``;
    ``model`` (path or :class:`Model`) and ``markers`` (path) override the setup's files;
    ``time_range`` overrides the setup's. Relative paths in the setup are resolved against
    its folder, then the working directory. A setup without ``time_range`` is solved over
    the whole file (OpenSim would stop at 2 s; a warning says so).
    """
    from .formats.osim import read_model
    from .formats.storage import read_mot
    from .formats.trc import read_markers
    from .ik_setup import read_ik_setup
    t0 = time.perf_counter()
    setup = read_ik_setup(path)
    if model is None:
        if setup.model_file is None:
            raise IKError(f"{path}: the setup names no model_file; pass --model")
        model_path = setup.resolve_path(setup.model_file, "model_file")
        model = read_model(model_path)
    elif not isinstance(model, Model):
        model_path = Path(model)
        model = read_model(model_path)
    else:
        model_path = model.path
    marker_path = Path(markers) if markers is not None else setup.resolve_path(setup.marker_file, "marker_file")
    if marker_path is None:
        raise IKError(f"{path}: the setup names no marker_file; pass --markers")
    trc = read_markers(marker_path)
    weights, ctasks = setup_tasks(setup)
    coord_data = None
    coord_path = None
    if any(t.value_type == "from_file" for t in ctasks):
        coord_path = setup.resolve_path(setup.coordinate_file, "coordinate_file")
        coord_data = read_mot(coord_path) if coord_path is not None else None
    tr = time_range if time_range is not None else setup.time_range
    if tr is None:
        warnings.warn(f"{path}: no <time_range>: solving the whole marker file "
                      f"({trc.times[0]:g}–{trc.times[-1]:g} s); OpenSim 4.6 would stop at the frame nearest 2 s",
                      IKWarning, stacklevel=2)
    result = solve_ik(model, trc, weights, ctasks, tr, setup.accuracy, coord_data, name=setup.name,
                      progress=progress)
    result.seconds = time.perf_counter() - t0
    if write:
        motion = Path(output) if output is not None else setup.output_path(setup.output_motion_file)
        rdir = Path(results_dir) if results_dir is not None else setup.output_path(setup.results_directory)
        if rdir is not None:
            rdir.mkdir(parents=True, exist_ok=True)
        if motion is not None:
            motion.parent.mkdir(parents=True, exist_ok=True)
        protect = tuple(p for p in (path, model_path, marker_path, coord_path) if p is not None)
        write_ik_outputs(result, motion, rdir, setup.name, setup.report_errors, setup.report_marker_locations,
                         protect=protect)
    return result


if __name__ == "__main__":  # python -m osimlite.ik
    from osimlite.ik_cli import main
    raise SystemExit(main())
