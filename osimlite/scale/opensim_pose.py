"""OpenSim's MarkerPlacer static pose as OpenSim computes it: Simbody's Assembler with its L-BFGS,
stopped where OpenSim stops (accuracy 1e-4), not at the exact optimum.

MarkerPlacer (opensim-core ``Tools/MarkerPlacer.cpp``) solves one frame of IK with
``InverseKinematicsSolver::assemble`` at the AssemblySolver's default accuracy 1e-4, from the
default pose. For a model without constraint equations and without clamped coordinates, Simbody's
``Optimizer`` picks L-BFGS (``SimTKmath/Optimizers/src/lbfgs.cpp``: Nocedal's limited-memory
BFGS with the Moré–Thuente line search ``mcsrch``/``mcstep``), which stops at the first iterate
where the *scaled* gradient max_i |∂J/∂q_i|·max(1, |q_i|) / max(0.1, J) is at most the accuracy
(``opensim-semantics.md`` §6.6). On a static trial that is well before the optimum on flat
directions (lumbar bending, pelvis tilt: tenths of a degree), and the markers MarkerPlacer then
moves follow that pose. This module reproduces the iteration step by step:

* the objective as the Assembler sums it (``Simbody/src/Assembler.cpp`` ``objectiveFunc``): the
  goals in adoption order — one ``QValue`` per coordinate task, (q − v)²/2 with the task's weight
  (``OpenSim/Simulation/AssemblySolver.cpp`` ``setupGoals``), then the ``Markers`` goal with
  weight 1, Σ wᵢ‖pᵢ − xᵢ‖² / (2 Σ wᵢ) over the markers with a finite observation and wᵢ > 0
  (``AssemblyCondition_Markers.cpp``; weights from ``MarkersReference``). The system-constraints
  condition has weight ∞ and no equations, so it is neither a goal nor an error;
* its gradient analytic, as Simbody computes it (``Markers::calcGoalGradient`` through spatial
  forces and the system Jacobian — the exact ∂J/∂q; ``QValue::calcGoalGradient`` exact too: no
  goal here needs Simbody's numerical central difference);
* the free q's: every coordinate but locked ones with a coordinate task (``Assembler::lockQ``);
* ``Assembler::assemble``'s short-circuit (no optimisation when J ≤ (accuracy/10)²), its keeping
  the optimizer's last iterate when the line search throws (no constraint can be violated), and
  its reverting to the start when the result is worse;
* ``lbfgs_`` exactly: memory 50 (``setLimitedMemoryHistory(50)``; ``setMaxIterations(3000)`` is
  not read by this optimizer), first step 1/‖g‖₂ along −g, then unit steps along the two-loop
  direction with H₀ = (yᵀs / yᵀy)·I, line search ftol 1e-4, gtol 0.9, xtol = SignificantReal
  (ε^⅞), at most 20 evaluations per line search, stpmin 1e-20, stpmax 1e20, mcstep's 0.66 as the
  single-precision literal the source uses, and the convergence test above checked at the start
  and after every iteration.

Positions and Jacobians come from osimlite's kinematics (``model/kinematics.py``); the only
differences from OpenSim are in the last bits of the sums, which the iteration does not amplify
on the cases measured (``docs/scale.md``).

Models OpenSim solves with another optimizer are refused (:func:`emulation_applies` names why):
clamped free coordinates (L-BFGS-B), any constraint equation — an enforced coupler or other
constraint, a locked coordinate without a coordinate task, a prescribed coordinate (IPOPT).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from ..ik.problem import CoordinateTask, IKProblem

#: SimTK::SignificantReal for double, Eps^(7/8): LBFGSOptimizer's default xtol
SIGNIFICANT_REAL = float(np.finfo(float).eps) ** 0.875
#: float(0.66f): mcstep_ writes ``.66f``, a single-precision literal promoted to double
_F066 = float(np.float32(0.66))
_FTOL, _GTOL, _STPMIN, _STPMAX, _XTRAPF, _MAXFEV = 1e-4, 0.9, 1e-20, 1e20, 4.0, 20
HISTORY = 50
#: the AssemblySolver's default accuracy, which MarkerPlacer does not change
MARKER_PLACER_ACCURACY = 1e-4


@dataclass
class AssemblerPose:
    """The result of :func:`assemble_like_opensim`.

    ``q``: (n_coords,) the pose (rad / m, CoordinateSet order); ``objective``: J there (the
    Assembler's goal: m² for the marker term, rad² / m² for coordinate tasks); ``iterations``:
    L-BFGS iterations run; ``evaluations``: objective-and-gradient evaluations; ``status``:
    ``converged``, ``converged at start``, ``short circuit`` (J ≤ (accuracy/10)² at the start),
    ``line search: …`` (the optimizer threw; its last iterate is kept, as the Assembler does) or
    ``reverted`` (the result was worse than the start, which the Assembler then returns);
    ``initial_objective``: J at the default pose."""
    q: np.ndarray
    objective: float
    iterations: int
    evaluations: int
    status: str
    initial_objective: float


class _Goal:
    """The Assembler's objective on the free q's of one frame of an IK problem."""

    def __init__(self, problem: IKProblem, frame: int):
        model = problem.model
        self.kin = model.kinematics
        self.q0 = model.default_coordinates()
        self.free = np.asarray(problem.free, int)
        self.q0[problem.fixed] = problem.fixed_values
        obs = problem.observed[frame]
        w = np.asarray(problem.weights, float)
        use = np.all(np.isfinite(obs), axis=1) & (w > 0)
        self.markers = np.asarray(problem.marker_index, int)[use]
        self.obs = obs[use]
        self.w = w[use]
        self.wtot = float(self.w.sum())
        self.tc = np.asarray(problem.task_coords, int)
        self.tw = np.asarray(problem.task_weights, float)
        self.tv = np.asarray(problem.task_targets[frame], float) if self.tc.size else np.zeros(0)
        self.evaluations = 0

    def full(self, x: np.ndarray) -> np.ndarray:
        q = self.q0.copy()
        q[self.free] = x
        return q

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """J and ∂J/∂x at free coordinates x."""
        self.evaluations += 1
        q = self.full(x)
        f = 0.0
        g = np.zeros(q.size)
        for k in range(self.tc.size):          # QValue goals first, in adoption order
            d = q[self.tc[k]] - self.tv[k]
            f += self.tw[k] * (d * d / 2)
            g[self.tc[k]] += self.tw[k] * d
        if self.markers.size:
            X, J = self.kin.marker_positions_and_jacobian(q[None], self.markers)
            r = X[0] - self.obs                      # (m, 3)
            f += float(self.w @ np.einsum("ij,ij->i", r, r)) / (2 * self.wtot)
            g += np.einsum("i,ij,ijc->c", self.w, r, J[0]) / self.wtot
        return f, g[self.free]


def _converged(f: float, x: np.ndarray, g: np.ndarray, eps: float) -> bool:
    """lbfgs_'s test: the scaled infinity norm max |gᵢ|·max(1,|xᵢ|)/max(0.1,|f|) ≤ eps."""
    fscale = 1.0 / max(0.1, abs(f))
    return float(np.max(np.abs(g) * fscale * np.maximum(1.0, np.abs(x)))) <= eps


class LineSearchFailed(Exception):
    """mcsrch_ ended with info ≠ 1 (Simbody throws OptimizerFailed)."""

    def __init__(self, info: int):
        super().__init__(info)
        self.info = info


_INFO = {0: "improper input parameters", 2: "relative width of the interval of uncertainty is at most xtol",
         3: "more than 20 function evaluations were required at the present iteration",
         4: "the step is too small", 5: "the step is too large",
         6: "rounding errors prevent further progress", 7: "error in input parameters to mcsrch",
         8: "the search direction is not a descent direction", 9: "error in input parameters to mcstep"}


def _mcstep(stx, fx, dx, sty, fy, dy, stp, fp, dp, brackt, stpmin, stpmax):
    """Moré–Thuente's safeguarded step (lbfgs.cpp ``mcstep_``). Returns
    (stx, fx, dx, sty, fy, dy, stp, brackt, info)."""
    if ((brackt and (stp <= min(stx, sty) or stp >= max(stx, sty))) or dx * (stp - stx) >= 0.0
            or stpmax < stpmin):
        return stx, fx, dx, sty, fy, dy, stp, brackt, 9
    sgnd = dp * (dx / abs(dx))
    if fp > fx:
        info, bound = 1, True
        theta = (fx - fp) * 3 / (stp - stx) + dx + dp
        s = max(abs(theta), abs(dx), abs(dp))
        t = theta / s
        gamma = s * math.sqrt(t * t - dx / s * (dp / s))
        if stp < stx:
            gamma = -gamma
        p = gamma - dx + theta
        q = gamma - dx + gamma + dp
        r = p / q
        stpc = stx + r * (stp - stx)
        stpq = stx + dx / ((fx - fp) / (stp - stx) + dx) / 2 * (stp - stx)
        stpf = stpc if abs(stpc - stx) < abs(stpq - stx) else stpc + (stpq - stpc) / 2
        brackt = True
    elif sgnd < 0.0:
        info, bound = 2, False
        theta = (fx - fp) * 3 / (stp - stx) + dx + dp
        s = max(abs(theta), abs(dx), abs(dp))
        t = theta / s
        gamma = s * math.sqrt(t * t - dx / s * (dp / s))
        if stp > stx:
            gamma = -gamma
        p = gamma - dp + theta
        q = gamma - dp + gamma + dx
        r = p / q
        stpc = stp + r * (stx - stp)
        stpq = stp + dp / (dp - dx) * (stx - stp)
        stpf = stpc if abs(stpc - stp) > abs(stpq - stp) else stpq
        brackt = True
    elif abs(dp) < abs(dx):
        info, bound = 3, True
        theta = (fx - fp) * 3 / (stp - stx) + dx + dp
        s = max(abs(theta), abs(dx), abs(dp))
        t = theta / s
        gamma = s * math.sqrt(max(0.0, t * t - dx / s * (dp / s)))
        if stp > stx:
            gamma = -gamma
        p = gamma - dp + theta
        q = gamma + (dx - dp) + gamma
        r = p / q
        if r < 0.0 and gamma != 0.0:
            stpc = stp + r * (stx - stp)
        elif stp > stx:
            stpc = stpmax
        else:
            stpc = stpmin
        stpq = stp + dp / (dp - dx) * (stx - stp)
        if brackt:
            stpf = stpc if abs(stp - stpc) < abs(stp - stpq) else stpq
        else:
            stpf = stpc if abs(stp - stpc) > abs(stp - stpq) else stpq
    else:
        info, bound = 4, False
        if brackt:
            theta = (fp - fy) * 3 / (sty - stp) + dy + dp
            s = max(abs(theta), abs(dy), abs(dp))
            t = theta / s
            gamma = s * math.sqrt(t * t - dy / s * (dp / s))
            if stp > sty:
                gamma = -gamma
            p = gamma - dp + theta
            q = gamma - dp + gamma + dy
            r = p / q
            stpc = stp + r * (sty - stp)
            stpf = stpc
        elif stp > stx:
            stpf = stpmax
        else:
            stpf = stpmin
    if fp > fx:
        sty, fy, dy = stp, fp, dp
    else:
        if sgnd < 0.0:
            sty, fy, dy = stx, fx, dx
        stx, fx, dx = stp, fp, dp
    stpf = max(stpmin, min(stpmax, stpf))
    stp = stpf
    if brackt and bound:
        d = stx + (sty - stx) * _F066
        stp = min(d, stp) if sty > stx else max(d, stp)
    return stx, fx, dx, sty, fy, dy, stp, brackt, info


def _mcsrch(fun, x, f, g, s, stp, xtol):
    """The line search (lbfgs.cpp ``mcsrch_``) from x (f, g) along s with first trial step stp.

    Returns (x, f, g, stp, nfev) at the accepted point (info 1); raises
    :class:`LineSearchFailed` with (x, f, g) of the last trial point attached otherwise."""
    ftol, gtol = _FTOL, _GTOL
    if stp <= 0.0 or ftol < 0.0 or xtol < 0.0 or _MAXFEV <= 0:
        raise LineSearchFailed(7)
    dginit = float(g @ s)
    if dginit >= 0.0:
        raise LineSearchFailed(8)
    infoc = 1
    brackt = False
    stage1 = True
    nfev = 0
    finit = f
    dgtest = ftol * dginit
    width = _STPMAX - _STPMIN
    width1 = 2 * width
    wa = x.copy()
    stx, fx, dgx = 0.0, finit, dginit
    sty, fy, dgy = 0.0, finit, dginit
    while True:
        if brackt:
            stmin, stmax = min(stx, sty), max(stx, sty)
        else:
            stmin = stx
            stmax = stp + _XTRAPF * (stp - stx)
        stp = max(stp, _STPMIN)
        stp = min(stp, _STPMAX)
        if ((brackt and (stp <= stmin or stp >= stmax)) or nfev >= _MAXFEV - 1 or infoc == 0
                or (brackt and stmax - stmin <= xtol * stmax)):
            stp = stx
        x = wa + stp * s
        f, g = fun(x)
        info = 0
        nfev += 1
        dg = float(g @ s)
        ftest1 = finit + stp * dgtest
        if (brackt and (stp <= stmin or stp >= stmax)) or infoc == 0:
            info = 6
        if stp == _STPMAX and f <= ftest1 and dg <= dgtest:
            info = 5
        if stp == _STPMIN and (f > ftest1 or dg >= dgtest):
            info = 4
        if nfev >= _MAXFEV:
            info = 3
        if brackt and stmax - stmin <= xtol * stmax:
            info = 2
        if f <= ftest1 and abs(dg) <= gtol * (-dginit):
            info = 1
        if info != 0:
            if info == 1:
                return x, f, g, stp, nfev
            err = LineSearchFailed(info)
            err.point = (x, f, g, nfev)
            raise err
        if stage1 and f <= ftest1 and dg >= min(ftol, gtol) * dginit:
            stage1 = False
        if stage1 and f <= fx and f > ftest1:
            fm = f - stp * dgtest
            fxm = fx - stx * dgtest
            fym = fy - sty * dgtest
            dgm = dg - dgtest
            dgxm = dgx - dgtest
            dgym = dgy - dgtest
            stx, fxm, dgxm, sty, fym, dgym, stp, brackt, infoc = _mcstep(
                stx, fxm, dgxm, sty, fym, dgym, stp, fm, dgm, brackt, stmin, stmax)
            fx = fxm + stx * dgtest
            fy = fym + sty * dgtest
            dgx = dgxm + dgtest
            dgy = dgym + dgtest
        else:
            stx, fx, dgx, sty, fy, dgy, stp, brackt, infoc = _mcstep(
                stx, fx, dgx, sty, fy, dgy, stp, f, dg, brackt, stmin, stmax)
        if brackt:
            if abs(sty - stx) >= 0.66 * width1:
                stp = stx + (sty - stx) / 2
            width1 = width
            width = abs(sty - stx)


def lbfgs(fun, x0: np.ndarray, eps: float, m: int = HISTORY, xtol: float = SIGNIFICANT_REAL,
          max_iterations: int = 100000):
    """Simbody's ``LBFGSOptimizer::lbfgs_`` minimising ``fun`` (x -> (f, g)) from x0.

    Returns (x, f, iterations, status). ``max_iterations`` is a safety net only (Simbody's L-BFGS
    has no iteration limit); reaching it gives status ``iteration limit``."""
    x = np.array(x0, float)
    f, g = fun(x)
    if _converged(f, x, g, eps):
        return x, f, 0, "converged at start"
    n = x.size
    gnorm = math.sqrt(float(g @ g))
    stp1 = 1.0 / gnorm
    S = np.zeros((m, n))         # search steps, circular, slot ``point``
    Y = np.zeros((m, n))         # gradient differences
    rho = np.zeros(m)
    alpha = np.zeros(m)
    S[0] = -g
    point = 0
    it = 0
    while True:
        it += 1
        if it > max_iterations:
            return x, f, it - 1, "iteration limit"
        if it != 1:
            bound = min(it - 1, m)
            npt = (point - 1) % m                # the latest pair
            ys = float(Y[npt] @ S[npt])
            yy = float(Y[npt] @ Y[npt])
            diag = ys / yy
            rho[npt] = 1.0 / ys
            w = -g
            cp = point
            for _ in range(bound):
                cp = (cp - 1) % m
                sq = float(S[cp] @ w)
                alpha[cp] = rho[cp] * sq
                w = w - alpha[cp] * Y[cp]
            w = w * diag
            for _ in range(bound):
                yr = float(Y[cp] @ w)
                beta = alpha[cp] - rho[cp] * yr
                w = w + beta * S[cp]
                cp = (cp + 1) % m
            S[point] = w
        stp = stp1 if it == 1 else 1.0
        gold = g
        try:
            x, f, g, stp, _ = _mcsrch(fun, x, f, g, S[point], stp, xtol)
        except LineSearchFailed as e:
            if hasattr(e, "point"):
                x, f, g, _ = e.point
            return x, f, it, f"line search: {_INFO.get(e.info, e.info)} (info {e.info})"
        S[point] = S[point] * stp
        Y[point] = g - gold
        point = (point + 1) % m
        if _converged(f, x, g, eps):
            return x, f, it, "converged"


def emulation_applies(problem: IKProblem, coordinate_tasks: Sequence[CoordinateTask] = ()) -> str | None:
    """None when OpenSim's Assembler would solve ``problem`` with plain L-BFGS (what
    :func:`assemble_like_opensim` reproduces), else why not: which optimizer OpenSim uses
    (``Optimizer::constructOptimizerRep``: IPOPT for any constraint equation, L-BFGS-B for
    bounds). ``coordinate_tasks``: the applied tasks (a locked coordinate with one is a
    variable removed by ``lockQ``; without one its lock is a constraint)."""
    model = problem.model
    tasked = {t.name for t in coordinate_tasks}
    why = []
    n_cons = sum(1 for c in model.couplers if c.enforced) + sum(1 for c in model.constraints if c.enforced)
    if n_cons or problem.couplers or problem.loops is not None or problem.penalty is not None:
        why.append(f"{n_cons} enforced constraint(s)")
    if any(u.affects_kinematics and u.element.startswith("/constraintset") for u in model.unsupported):
        why.append("constraints of a type osimlite does not evaluate")
    pinned = [c.name for c in model.coordinates if c.locked and c.name not in tasked]
    if pinned:
        why.append(f"locked coordinates without a coordinate task, whose lock is a constraint: "
                   f"{', '.join(pinned[:4])}{' …' if len(pinned) > 4 else ''}")
    presc = [c.name for c in model.coordinates if c.prescribed and c.prescribed_function is not None
             and not c.locked]
    if presc:
        why.append(f"prescribed coordinates: {', '.join(presc[:4])}{' …' if len(presc) > 4 else ''}")
    if why:
        return "OpenSim solves it with IPOPT (" + "; ".join(why) + ")"
    clamped = [model.coordinates[i].name for i in problem.free if model.coordinates[i].clamped]
    if clamped:
        return (f"OpenSim solves it with L-BFGS-B (clamped coordinates: {', '.join(clamped[:4])}"
                f"{' …' if len(clamped) > 4 else ''})")
    if problem.free.size == 0:
        return "no free coordinate"
    return None


def assemble_like_opensim(problem: IKProblem, frame: int = 0, accuracy: float = 1e-4,
                          coordinate_tasks: Sequence[CoordinateTask] = ()) -> AssemblerPose | None:
    """Frame ``frame`` of ``problem`` solved as OpenSim's ``AssemblySolver::assemble`` solves it
    from the default pose at ``accuracy``; None when OpenSim would not use L-BFGS
    (:func:`emulation_applies`). ``coordinate_tasks``: the applied tasks as given (weight 0
    included: a task on a locked coordinate removes it from the variables)."""
    if not 0 < accuracy < 1:
        raise ValueError(f"accuracy must lie in (0, 1), got {accuracy!r}")
    if emulation_applies(problem, coordinate_tasks) is not None:
        return None
    goal = _Goal(problem, frame)
    if goal.wtot <= 0 and goal.tc.size == 0:
        return None
    x0 = goal.q0[goal.free].copy()
    f0, _ = goal(x0)
    tol = accuracy / 10                     # Assembler::getErrorToleranceInUse()
    if f0 <= tol * tol:
        return AssemblerPose(goal.full(x0), f0, 0, goal.evaluations, "short circuit", f0)
    x, f, it, status = lbfgs(goal, x0, accuracy)
    f, _ = goal(x)
    if f > f0:                              # started feasible and got worse: the Assembler reverts
        x, f, status = x0, f0, "reverted"
    return AssemblerPose(goal.full(x), float(f), it, goal.evaluations, status, f0)


def opensim_static_pose(model, marker_names: Sequence[str], observed: np.ndarray,
                        marker_weights: Mapping[str, float] | None, coordinate_tasks: Sequence[CoordinateTask] = (),
                        accuracy: float = 1e-4) -> AssemblerPose | None:
    """MarkerPlacer's static pose as OpenSim 4.6 computes it.

    ``marker_names`` with ``observed`` (m, 3) in ground (m; NaN = missing): the averaged static
    frame; ``marker_weights``: the applied marker tasks {name: weight} (None or empty: every
    marker, weight 1); ``coordinate_tasks``: the applied coordinate tasks. Returns None when
    OpenSim would solve it with L-BFGS-B or IPOPT (:func:`emulation_applies`)."""
    from ..formats.trc import TRCData
    from ..ik.problem import build_problem
    import warnings
    trc = TRCData.from_arrays([0.0], list(marker_names), np.asarray(observed, float)[None], units="m")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = build_problem(model, trc, marker_weights, coordinate_tasks)
    return assemble_like_opensim(problem, 0, accuracy, coordinate_tasks)
