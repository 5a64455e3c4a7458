"""Inverse kinematics: OpenSim's InverseKinematicsTool problem, solved to its optimum.

Per frame t, with markers in use i (weights wᵢ), the markers F(t) observed in that frame
and W = Σ_{i∈F} wᵢ, OpenSim minimises (``opensim-semantics.md`` §6.4)

    J(q) = Σ_{i∈F} wᵢ ‖pᵢ(q) − xᵢ(t)‖² / (2W) + Σⱼ wⱼ (qⱼ − q_ref,ⱼ(t))² / 2

over the coordinates that are not locked (held at their default), with clamped
coordinates bounded by their range and CoordinateCouplerConstraints enforced exactly
(the dependent coordinate is eliminated: q_dep = s·f(q_indep)), as are Point/WeldConstraints
and prescribed coordinates. With a finite ``constraint_weight`` w the constraints instead add
w·‖qerr‖²/2 to J (OpenSim's InverseKinematicsSolver with that weight; :class:`_Penalty`).

Every frame is solved at once by :class:`osimlite.ik.solver.BatchSolver`, to a tight
tolerance; frame 1 starts from the default pose as in OpenSim. This module holds the
problem (markers in use, weights, locks, couplers, bounds, targets), the result with
OpenSim's reported errors, and the setup-file runner behind ``python -m osimlite.ik``.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from ..errors import ModelError, OsimliteError
from ..model.model import ROTATIONAL, Model

SUPPORTED_CONSTRAINTS = ("CoordinateCouplerConstraint", "PointConstraint", "WeldConstraint")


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
    fixed: np.ndarray            # coordinate indices held at ``fixed_values`` (locked: their default)
    fixed_values: np.ndarray
    couplers: list               # enforced CoordinateCouplers in evaluation order
    lower: np.ndarray            # (nz,) bounds of the free coordinates
    upper: np.ndarray
    warnings: list[str] = field(default_factory=list)
    prescribed: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # coordinate indices
    prescribed_values: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (T, p) q(t) per frame
    loops: _Loops | None = None  # Point/WeldConstraints, enforced exactly by eliminating coordinates
    penalty: _Penalty | None = None  # finite constraint weight: the constraints as a penalty term of J
    _plan: list | None = field(default=None, init=False, repr=False, compare=False)  # batched couplers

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
    def expand(self, Z: np.ndarray, derivative: bool = False, frames: np.ndarray | None = None):
        """Full coordinates Q (T, nc) from free ones Z (T, nz), and dQ/dZ (T, nc, nz) if asked
        (None when the map is a plain selection). ``frames``: which of the problem's frames the
        rows of Z are (all of them if None); it matters only for prescribed coordinates, held at
        their q(t) of each frame."""
        T = Z.shape[0]
        nc = self.model.n_coordinates
        Q = np.empty((T, nc))
        Q[:, self.free] = Z
        Q[:, self.fixed] = self.fixed_values
        if self.prescribed.size:
            if frames is None and T != self.n_frames:
                raise IKError(f"expand: {T} rows of free coordinates but {self.n_frames} frames; pass frames= "
                              "(the model has prescribed coordinates)")
            Q[:, self.prescribed] = self.prescribed_values if frames is None else self.prescribed_values[frames]
        if self.loops is not None:
            return self.loops.expand(self, Q, derivative, frames)
        return self._couple(Q, derivative, self.free)

    def _couple(self, Q: np.ndarray, derivative: bool, columns: np.ndarray):
        """Apply the couplers to Q in place; with ``derivative`` also dQ/d(Q[:, columns]).

        The couplers run level by level (a level's inputs are computed by earlier levels); within
        a level, every SimmSpline of one coordinate is evaluated in one table evaluation (values
        and derivatives together, bit-identical to the spline's own), the others one by one."""
        T, nc = Q.shape
        D = None
        if derivative and (self.couplers or self.loops is not None):
            D = np.zeros((T, nc, len(columns)))
            D[:, columns, np.arange(len(columns))] = 1.0
        if not self.couplers:
            return Q, D
        if self._plan is None:
            self._plan = _coupler_plan(self.couplers)
        for table, deps, indeps, scale, others in self._plan:
            if table is not None:
                v, dv = table(Q[:, indeps], D is not None)
                Q[:, deps] = scale * v
                if D is not None:
                    D[:, deps, :] = (scale * dv)[:, :, None] * D[:, indeps, :]
            for cp in others:
                Xin = Q[:, cp.indep_idx]
                Q[:, cp.dep_idx] = cp.scale * np.asarray(cp.function.value_n(Xin), float)
                if D is not None:
                    G = cp.scale * np.asarray(cp.function.gradient_n(Xin), float).reshape(T, -1)
                    D[:, cp.dep_idx, :] = np.einsum("tk,tkz->tz", G, D[:, cp.indep_idx, :])
        return Q, D


def _coupler_plan(couplers: list) -> list:
    """Couplers (in evaluation order) grouped by dependency level: per level (table, dependent
    indices, independent indices, scales, other couplers), the table a
    :class:`~osimlite.model.kinematics._SplineTable` of the level's single-input SimmSpline
    couplers (None if there are none)."""
    from ..model.functions import MultiplierFunction, SimmSpline
    from ..model.kinematics import _SplineTable
    level_of: dict[int, int] = {}
    levels: list[list] = []
    for cp in couplers:
        lv = 1 + max((level_of.get(int(i), -1) for i in cp.indep_idx), default=-1)
        level_of[int(cp.dep_idx)] = lv
        while len(levels) <= lv:
            levels.append([])
        levels[lv].append(cp)
    plan = []
    for group in levels:
        rows, others = [], []
        for cp in group:
            fn, scale = cp.function, 1.0
            if isinstance(fn, MultiplierFunction) and isinstance(fn.function, SimmSpline):
                fn, scale = fn.function, fn.scale
            if (len(cp.indep_idx) == 1 and isinstance(fn, SimmSpline)
                    and getattr(fn, "_search", None) is not None):
                rows.append((int(cp.dep_idx), int(cp.indep_idx[0]), fn, scale, cp.scale))
            else:
                others.append(cp)
        if rows:
            deps, indeps, fns, scales, cscales = zip(*rows)
            plan.append((_SplineTable(deps, indeps, fns, scales), np.array(deps), np.array(indeps),
                         np.array(cscales, float), others))
        else:
            plan.append((None, None, None, None, others))
    return plan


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
                  coordinate_data=None, rows: np.ndarray | None = None,
                  constraint_weight: float = math.inf) -> IKProblem:
    """Compile the IK problem (markers in use, weights, locks, couplers, bounds, targets).

    ``markers``: a :class:`TRCData` (or a path to a .trc). ``marker_weights``: applied
    marker tasks {name: weight}; None or empty means every marker weight 1 (OpenSim's
    rule). ``time_range``: (start, end) in s; None solves the whole file. ``coordinate_data``:
    a DataFrame as returned by :func:`read_mot` for ``from_file`` tasks. ``constraint_weight``:
    Inf enforces the model's constraints exactly (OpenSim's InverseKinematicsTool, whatever its
    setup says); a finite w ≥ 0 adds them to the objective as w·‖qerr‖²/2 instead (OpenSim's
    InverseKinematicsSolver with that weight, see :class:`_Penalty`; 0 ignores them).
    """
    from ..formats.markers import read_markers
    from ..formats.trc import TRCData
    trc = markers if isinstance(markers, TRCData) else read_markers(markers)
    notes: list[str] = []
    src = f"{trc.path}: " if trc.path is not None else ""      # name the file (issue 23)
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
        notes.append(f"{src}marker file columns that match no model marker (ignored): {', '.join(extra)}")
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
    cidx = {c.name: i for i, c in reversed(list(enumerate(model.coordinates)))}  # a repeated name: the first
    couplers = []
    deps = set()
    for cp in model.couplers:
        if not cp.enforced:
            continue
        couplers.append(_Coupler(cidx[cp.dependent], np.array([cidx[n] for n in cp.independent]), cp.function,
                                 cp.scale_factor))
        deps.add(cidx[cp.dependent])
    penalty = None
    if math.isfinite(constraint_weight):
        # OpenSim's assembler with a finite weight: every enabled constraint (couplers, Point/Weld, the
        # lock of a locked coordinate without a coordinate task, prescribed motion) becomes the penalty
        # w·‖qerr‖²/2, none with weight 0; a locked coordinate with a task is removed from the variables
        # (Assembler::lockQ), so it alone stays exactly at its default
        if constraint_weight < 0:
            raise IKError(f"constraint_weight must be >= 0 (or Inf), got {constraint_weight:g}")
        tasked = {t.name for t in coordinate_tasks}
        locked = [i for i, c in enumerate(model.coordinates) if c.locked and c.name in tasked]
        pinned = [i for i, c in enumerate(model.coordinates) if c.locked and c.name not in tasked]
        presc_pen = [i for i, c in enumerate(model.coordinates)
                     if c.prescribed and c.prescribed_function is not None and not c.locked]
        items = _constraint_items(model)
        if constraint_weight > 0:
            d0 = model.default_coordinates()
            targets = np.hstack([np.tile(d0[pinned], (len(times), 1)), _prescribed_values(model, presc_pen, times)])
            penalty = _Penalty(model, constraint_weight, couplers, np.array(pinned + presc_pen, dtype=int),
                               targets, items)
        couplers, presc, loops = [], [], None
        free = np.array([i for i in range(nc) if i not in locked], dtype=int)
    else:
        couplers = _order_couplers(couplers, model)
        locked = [i for i, c in enumerate(model.coordinates) if c.locked and i not in deps]
        # prescribed (and not locked: a lock wins in OpenSim) coordinates follow q(t): OpenSim's assembler
        # enforces their PrescribedMotion constraint like any other constraint
        presc = [i for i, c in enumerate(model.coordinates)
                 if c.prescribed and c.prescribed_function is not None and not c.locked and i not in deps]
        free = np.array([i for i in range(nc) if i not in deps and i not in locked and i not in presc], dtype=int)
        loops, free = _compile_loops(model, free, notes)
        if loops is not None:
            loops.guess = np.tile(model.default_coordinates()[loops.dep], (len(times), 1))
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
        if i in presc:
            notes.append(f"coordinate task on prescribed coordinate {task.name!r} has no effect (the coordinate "
                         "follows its prescribed_function, as in OpenSim)")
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
                     lower=lower, upper=upper, warnings=notes, prescribed=np.array(presc, dtype=int),
                     prescribed_values=_prescribed_values(model, presc, times), loops=loops, penalty=penalty)


def _constraint_errors(kin, items: list, Q: np.ndarray, jac: bool, simbody_weld: bool):
    """Position errors of Point/WeldConstraints ``items`` at Q (T, nc): c (T, m) and, with ``jac``,
    ∂c/∂q (T, m, nc). A point gives x₂ − x₁ (m, ground; frame 1 = ``socket_body_1``); a weld gives
    first its orientation error (3) then x₂ − x₁ (3). The orientation error is, with R₁, R₂ the
    frames' rotations in ground: the vee of the skew part of R₂R₁ᵀ (rad; used by the exact
    elimination, ``simbody_weld=False``), or Simbody's ``Constraint::Weld`` error, with
    E = R₁ᵀR₂, (E₁₀, E₂₁, E₀₂) = (x₂·y₁, y₂·z₁, z₂·x₁) of the frames' axes (``simbody_weld=True``:
    what OpenSim penalises with a finite constraint weight; the rotation vector to first order)."""
    R, p, Xi = kin.evaluate(Q, twists=True) if jac else (*kin.evaluate(Q), None)
    rows, jrows = [], []
    T, nc = Q.shape
    for kind, side1, side2 in items:
        ends = []
        for b, Rf, pf in (side1, side2):
            if b < 0:
                Rg, x = np.broadcast_to(Rf, (T, 3, 3)), np.broadcast_to(pf, (T, 3))
                Jx = np.zeros((T, 3, nc))
                Jw = np.zeros((T, 3, nc))
            else:
                Rg = R[:, b] @ Rf
                x = p[:, b] + R[:, b] @ pf
                if jac:
                    mask = kin.body_coord_mask[b]
                    Jw = Xi[:, :3] * mask
                    Jx = (Xi[:, 3:] + np.cross(Xi[:, :3], x[:, :, None], axis=1)) * mask
            ends.append((Rg, x, (Jw, Jx) if jac else None))
        (R1, x1, J1), (R2, x2, J2) = ends
        if kind == "WeldConstraint" and simbody_weld:
            # (x₂·y₁, y₂·z₁, z₂·x₁); d(a·b) = (ω₂ − ω₁)·(a × b) for a on frame 2, b on frame 1
            pairs = ((0, 1), (1, 2), (2, 0))
            rows.append(np.stack([np.einsum("ti,ti->t", R2[:, :, i], R1[:, :, k]) for i, k in pairs], axis=1))
            if jac:
                dw = J2[0] - J1[0]
                jrows.append(np.stack([np.einsum("ti,tic->tc", np.cross(R2[:, :, i], R1[:, :, k]), dw)
                                       for i, k in pairs], axis=1))
        rows.append(x2 - x1)
        if jac:
            jrows.append(J2[1] - J1[1])
        if kind == "WeldConstraint" and not simbody_weld:
            E = R2 @ np.swapaxes(R1, 1, 2)  # rotation from frame 1 to frame 2 (ground); vee of its skew part
            rows.append(0.5 * np.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0],
                                        E[:, 1, 0] - E[:, 0, 1]], axis=1))
            if jac:
                jrows.append(J2[0] - J1[0])
    c = np.concatenate(rows, axis=1) if rows else np.zeros((T, 0))
    return c, ((np.concatenate(jrows, axis=1) if jrows else np.zeros((T, 0, nc))) if jac else None)


CLOSED = 1e-10
"""m (rad for a weld's orientation): largest constraint error of a closed loop. Newton's method
reaches ~1e-13 at once from a nearby guess; near a singular configuration (a loop almost
stretched) it converges slowly, and a residual stuck between 1e-13 and this is converged (four
orders below OpenSim's own assembly tolerance, accuracy/10)."""


class _Loops:
    """PointConstraints and WeldConstraints enforced exactly, as OpenSim's assembler does with
    constraint_weight = Inf: a set of ``dep`` coordinates (as many as the constraints have
    independent equations, chosen by column-pivoted QR of the constraint Jacobian at the default
    pose, unclamped coordinates first) is removed from the free set and solved for in every
    evaluation by Newton's method on c(q) = 0, with c the constraint errors in ground (point
    separation, m; for a weld also the orientation error, rad). The map's derivative follows the
    implicit function theorem: dq_dep/dz = −(C_dep)⁺ C_z. The IK objective is then minimised on
    the constraint manifold, i.e. the same optimum as OpenSim's (bounds of the eliminated
    coordinates are not imposed: they are chosen among unclamped ones when possible)."""

    def __init__(self, model: Model, items: list, dep: np.ndarray, n_frames: int):
        self.kin = model.kinematics
        self.items = items          # (kind, (b1, R1, p1), (b2, R2, p2)) in base bodies
        self.dep = dep
        self.guess = np.tile(model.default_coordinates()[dep], (n_frames, 1))
        self.open: np.ndarray | None = None   # rows of the last expand that did not close (or None)
        self.gap: np.ndarray | None = None    # and their largest constraint error (m / rad)

    def residual(self, Q: np.ndarray, jac: bool):
        """c (T, m) and, with ``jac``, ∂c/∂q (T, m, nc)."""
        return _constraint_errors(self.kin, self.items, Q, jac, simbody_weld=False)

    def expand(self, pr: IKProblem, Q: np.ndarray, derivative: bool, frames):
        """Solve the dependent coordinates of Q (T, nc) from c(q) = 0 by Newton's method (the
        free ones as given). A row whose constraints do not close (max |c| > ``CLOSED``
        after the iterations: the free coordinates ask for a configuration the loop cannot
        reach) is left in ``self.open`` (None when every row closed) with its error in
        ``self.gap``; the solver treats such a point as infeasible (J = +inf), so a trial step
        there is rejected instead of ending the run."""
        T = Q.shape[0]
        idx = np.arange(pr.n_frames) if frames is None else np.asarray(frames)
        cols = np.concatenate([pr.free, self.dep])
        nz = len(pr.free)
        Q[:, self.dep] = self.guess[idx] if len(idx) == T else self.guess[0]
        current = False
        hist = []
        for it in range(60):
            Q, Dc = pr._couple(Q, True, cols)
            c, J = self.residual(Q, True)
            current = True
            r = np.abs(c).max(axis=1) if c.shape[1] else np.zeros(T)
            if r.max() <= 1e-13:
                break
            hist.append(r)
            # rows still open that stopped converging (not halved in three steps) will not close:
            # stop once every open row is such a row
            if it >= 6 and np.all((r <= CLOSED) | (r > 0.5 * hist[-4])):
                break
            A = J @ Dc[:, :, nz:]                                   # (T, m, ndep)
            step = -(np.linalg.pinv(A) @ c[:, :, None])[:, :, 0]
            Q[:, self.dep] += step
            current = False
            if np.abs(step).max() <= 1e-15:
                break
        if not current:
            Q, _ = pr._couple(Q, False, cols)
            c, _ = self.residual(Q, False)
        gap = np.abs(c).max(axis=1) if c.shape[1] else np.zeros(T)
        bad = gap > CLOSED
        self.open, self.gap = (bad, gap) if bad.any() else (None, None)
        Q, Dc = pr._couple(Q, derivative, cols)
        if len(idx) == T:   # the next evaluation of these frames starts from here (closed rows only)
            keep = idx if self.open is None else idx[~self.open]
            self.guess[keep] = Q[:, self.dep] if self.open is None else Q[~self.open][:, self.dep]
        if not derivative:
            return Q, None
        _, J = self.residual(Q, True)
        Cz = J @ Dc[:, :, :nz]
        Cd = J @ Dc[:, :, nz:]
        dd = -np.linalg.pinv(Cd) @ Cz                                # (T, ndep, nz)
        D = Dc[:, :, :nz] + Dc[:, :, nz:] @ dd
        return Q, D


class _Penalty:
    """The constraints as a penalty, as OpenSim's assembler treats them with a finite constraint
    weight w (Simbody ``Assembler::setSystemConstraintsWeight``): the objective gains
    w·‖qerr(q, t)‖²/2, with qerr Simbody's position errors of every enabled constraint —
    s·f(q_indep) − q_dep per CoordinateCouplerConstraint (rad / m), q − q_default per locked
    coordinate without a coordinate task and q − f(t) per prescribed one (its PrescribedMotion
    constraint), x₂ − x₁ (m) per PointConstraint and, per WeldConstraint, Simbody's orientation
    error (:func:`_constraint_errors`) then x₂ − x₁. No coordinate is eliminated."""

    def __init__(self, model: Model, weight: float, couplers: list, pinned: np.ndarray, targets: np.ndarray,
                 items: list):
        self.kin = model.kinematics
        self.weight = float(weight)
        self.couplers = couplers    # _Coupler, as residuals
        self.pinned = pinned        # coordinate indices held near targets (locked / prescribed)
        self.targets = targets      # (T, len(pinned)) rad / m per frame
        self.items = items          # Point/WeldConstraints, as in _Loops

    def residual(self, Q: np.ndarray, frames: np.ndarray, jac: bool):
        """qerr (T, m) at Q (T, nc) for ``frames``, and with ``jac`` ∂qerr/∂q (T, m, nc)."""
        T, nc = Q.shape
        rows, jrows = [], []
        for cp in self.couplers:
            Xin = Q[:, cp.indep_idx]
            rows.append(cp.scale * np.asarray(cp.function.value_n(Xin), float).reshape(T, 1) - Q[:, [cp.dep_idx]])
            if jac:
                Jc = np.zeros((T, 1, nc))
                Jc[:, 0, cp.indep_idx] = cp.scale * np.asarray(cp.function.gradient_n(Xin), float).reshape(T, -1)
                Jc[:, 0, cp.dep_idx] -= 1.0
                jrows.append(Jc)
        if self.pinned.size:
            rows.append(Q[:, self.pinned] - self.targets[frames])
            if jac:
                Jp = np.zeros((T, self.pinned.size, nc))
                Jp[:, np.arange(self.pinned.size), self.pinned] = 1.0
                jrows.append(Jp)
        if self.items:
            c, Jg = _constraint_errors(self.kin, self.items, Q, jac, simbody_weld=True)
            rows.append(c)
            if jac:
                jrows.append(Jg)
        r = np.concatenate(rows, axis=1) if rows else np.zeros((T, 0))
        return r, ((np.concatenate(jrows, axis=1) if jrows else np.zeros((T, 0, nc))) if jac else None)

    def cost(self, Q: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """(T,) w·‖qerr‖²/2."""
        r, _ = self.residual(Q, frames, False)
        return 0.5 * self.weight * np.einsum("ti,ti->t", r, r)

    def add(self, Q: np.ndarray, frames: np.ndarray, cost: np.ndarray, g: np.ndarray, H: np.ndarray | None):
        """Add the penalty to J (T,), ∇J (T, nc) and the Gauss-Newton Hessian (T, nc, nc) in place
        (H may be None); returns cost."""
        r, Jr = self.residual(Q, frames, True)
        w = self.weight
        g += w * np.einsum("tmc,tm->tc", Jr, r)
        if H is not None:
            H += w * np.swapaxes(Jr, 1, 2) @ Jr
        return cost + 0.5 * w * np.einsum("ti,ti->t", r, r)


def _constraint_items(model: Model) -> list:
    """The enforced Point/WeldConstraints as (kind, (b1, R1, p1), (b2, R2, p2)): each side's base
    body, and its frame's rotation and origin in that body; a ModelError for an enforced
    constraint type osimlite does not evaluate."""
    for u in model.unsupported:
        if u.affects_kinematics and u.element.startswith("/constraintset"):
            raise ModelError(f"{u.kind} {u.name!r} ({u.element}, line {u.line}) is a valid OpenSim constraint that "
                             f"osimlite does not evaluate; osimlite enforces {', '.join(SUPPORTED_CONSTRAINTS)} "
                             "only, so its IK would differ from OpenSim's (disable the constraint with "
                             "<isEnforced>false</isEnforced> to solve without it)")
    kin = model.kinematics
    from ..model.kinematics import rotation_xyz
    items = []
    for c in model.constraints:
        if not c.enforced:
            continue
        sides = []
        for frame, loc, ori in ((c.frame1, c.location1, c.orientation1), (c.frame2, c.location2, c.orientation2)):
            b, R, p = kin.frame_in_base(frame)
            if c.kind == "PointConstraint":
                # OpenSim builds the Ball from the socket's mobilized body and location_body_N as it is:
                # the location is in the base body's frame, an offset frame's transform is not applied
                # (measured: with an offset socket, Simbody's qerr matches this, not the offset point)
                sides.append((b, np.eye(3), np.asarray(loc, float)))
            else:
                sides.append((b, R @ rotation_xyz(ori), p + R @ np.asarray(loc, float)))
        items.append((c.kind, sides[0], sides[1]))
    return items


def _compile_loops(model: Model, free: np.ndarray, notes: list) -> tuple[_Loops | None, np.ndarray]:
    """The enforced Point/WeldConstraints as a :class:`_Loops`, and the free coordinates left."""
    items = _constraint_items(model)
    if not items:
        return None, free
    q0 = model.default_coordinates()[None, :]
    probe = _Loops(model, items, np.zeros(0, dtype=int), 1)
    _, J = probe.residual(q0, True)
    J = J[0][:, free]
    clamped = np.array([model.coordinates[i].clamped for i in free], dtype=bool)
    import scipy.linalg

    def pivots(cols):
        if not cols.size:
            return 0, cols
        _, Rq, piv = scipy.linalg.qr(J[:, cols], pivoting=True, mode="economic")
        diag = np.abs(np.diag(Rq))
        rank = int((diag > 1e-9 * max(1.0, diag.max() if diag.size else 1.0)).sum())
        return rank, cols[piv[:rank]]

    rank, chosen = pivots(np.arange(len(free)))
    if rank == 0:
        raise ModelError("the enforced Point/WeldConstraints do not depend on any free coordinate")
    r_unc, c_unc = pivots(np.flatnonzero(~clamped))  # unclamped coordinates first: their range needs no care
    if r_unc == rank:
        chosen = c_unc
    dep = np.sort(free[chosen])
    clamped = clamped[chosen]
    piv = chosen
    if clamped.any():
        notes.append("constraints eliminate clamped coordinates "
                     f"{[model.coordinates[i].name for i in free[piv][clamped]]}: their range is not imposed")
    return _Loops(model, items, dep, 0), np.array([i for i in free if i not in set(dep)], dtype=int)


def _prescribed_values(model: Model, presc: list[int], times: np.ndarray) -> np.ndarray:
    """(T, p) values q(t) of the prescribed coordinates at the frame times (s)."""
    out = np.empty((len(times), len(presc)))
    for k, i in enumerate(presc):
        fn = model.coordinates[i].prescribed_function
        out[:, k] = np.broadcast_to(np.asarray(fn.value(np.asarray(times, float)), float), len(times))
    return out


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
    from ..model.functions import GCVSpline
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


