"""OpenSim's MarkerPlacer static pose as OpenSim computes it: Simbody's Assembler with its L-BFGS or
L-BFGS-B, stopped where OpenSim stops (accuracy 1e-4), not at the exact optimum.

MarkerPlacer (opensim-core ``Tools/MarkerPlacer.cpp``) solves one frame of IK with
``InverseKinematicsSolver::assemble`` at the AssemblySolver's default accuracy 1e-4, from the
default pose. For a model without constraint equations Simbody's ``Optimizer`` picks L-BFGS, or
L-BFGS-B when a coordinate is clamped (``Optimizer::constructOptimizerRep``; the optimizers are in
:mod:`.simbody_optimizers`), which stop at the first iterate where the *scaled* (projected)
gradient max_i |∂J/∂q_i|·max(1, |q_i|) / max(0.1, J) is at most the accuracy (L-BFGS-B also when
the relative reduction of J falls to 1e7·ε; ``opensim-semantics.md`` §6.6). On a static trial that
is well before the optimum on flat directions (lumbar bending, pelvis tilt: tenths of a degree),
and the markers MarkerPlacer then moves follow that pose. This module reproduces the solve:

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
  clamped ones bounded by their range (``restrictQ``);
* ``Assembler::assemble``'s short-circuit (no optimisation when J ≤ (accuracy/10)²), its keeping
  the optimizer's last iterate when the optimizer throws (no constraint can be violated), and its
  reverting to the start when the result is worse; memory 50 (``setLimitedMemoryHistory(50)``;
  ``setMaxIterations(3000)`` is read by neither optimizer).

Positions and Jacobians come from osimlite's kinematics (``model/kinematics.py``); the only
differences from OpenSim are in the last bits of the sums (``docs/scale.md``: what that does).

Models OpenSim solves with IPOPT are refused (:func:`emulation_applies` names why): any constraint
equation — an enforced coupler or other constraint, a locked coordinate without a coordinate task,
a prescribed coordinate.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from ..formats.trc import TRCData
from ..ik.problem import CoordinateTask, IKProblem, build_problem
from .simbody_optimizers import lbfgs, lbfgsb

#: the AssemblySolver's default accuracy, which MarkerPlacer does not change
MARKER_PLACER_ACCURACY = 1e-4


@dataclass
class AssemblerPose:
    """The result of :func:`assemble_like_opensim`.

    ``q``: (n_coords,) the pose (rad / m, CoordinateSet order); ``objective``: J there (the
    Assembler's goal: m² for the marker term, rad² / m² for coordinate tasks); ``iterations``:
    optimizer iterations run; ``evaluations``: objective-and-gradient evaluations; ``status``:
    ``converged``, ``converged at start``, ``short circuit`` (J ≤ (accuracy/10)² at the start),
    ``line search: …`` (the optimizer threw; its last iterate is kept, as the Assembler does) or
    ``reverted`` (the result was worse than the start, which the Assembler then returns);
    ``initial_objective``: J at the default pose; ``optimizer``: ``L-BFGS`` or ``L-BFGS-B``."""
    q: np.ndarray
    objective: float
    iterations: int
    evaluations: int
    status: str
    initial_objective: float
    optimizer: str = "L-BFGS"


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


def emulation_applies(problem: IKProblem, coordinate_tasks: Sequence[CoordinateTask] = ()) -> str | None:
    """None when OpenSim's Assembler would solve ``problem`` with L-BFGS or L-BFGS-B (what
    :func:`assemble_like_opensim` reproduces), else why not (``Optimizer::constructOptimizerRep``
    picks IPOPT for any constraint equation). ``coordinate_tasks``: the applied tasks (a locked
    coordinate with one is a variable removed by ``lockQ``; without one its lock is a constraint)."""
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
    if problem.free.size == 0:
        return "no free coordinate"
    return None


def assemble_like_opensim(problem: IKProblem, frame: int = 0, accuracy: float = 1e-4,
                          coordinate_tasks: Sequence[CoordinateTask] = ()) -> AssemblerPose | None:
    """Frame ``frame`` of ``problem`` solved as OpenSim's ``AssemblySolver::assemble`` solves it
    from the default pose at ``accuracy``; None when OpenSim would use IPOPT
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
        return AssemblerPose(goal.full(x0), f0, 0, goal.evaluations, "short circuit", f0, optimizer(problem))
    lo, hi = np.asarray(problem.lower, float), np.asarray(problem.upper, float)
    if optimizer(problem) == "L-BFGS-B":
        x, f, it, status = lbfgsb(goal, x0, lo, hi, accuracy)
    else:
        x, f, it, status = lbfgs(goal, x0, accuracy)
    f, _ = goal(x)
    if f > f0:                              # started feasible and got worse: the Assembler reverts
        x, f, status = x0, f0, "reverted"
    return AssemblerPose(goal.full(x), float(f), it, goal.evaluations, status, f0, optimizer(problem))


def optimizer(problem: IKProblem) -> str:
    """The optimizer Simbody picks for a problem without constraint equations: ``L-BFGS-B`` when a
    free coordinate is clamped (``restrictQ`` gives the Assembler parameter limits), else ``L-BFGS``."""
    return "L-BFGS-B" if np.any(np.isfinite(problem.lower) | np.isfinite(problem.upper)) else "L-BFGS"


def opensim_static_pose(model, marker_names: Sequence[str], observed: np.ndarray,
                        marker_weights: Mapping[str, float] | None, coordinate_tasks: Sequence[CoordinateTask] = (),
                        accuracy: float = 1e-4) -> AssemblerPose | None:
    """MarkerPlacer's static pose as OpenSim 4.6 computes it.

    ``marker_names`` with ``observed`` (m, 3) in ground (m; NaN = missing): the averaged static
    frame; ``marker_weights``: the applied marker tasks {name: weight} (None or empty: every
    marker, weight 1); ``coordinate_tasks``: the applied coordinate tasks. Returns None when
    OpenSim would solve it with IPOPT (:func:`emulation_applies`)."""
    trc = TRCData.from_arrays([0.0], list(marker_names), np.asarray(observed, float)[None], units="m")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = build_problem(model, trc, marker_weights, coordinate_tasks)
    return assemble_like_opensim(problem, 0, accuracy, coordinate_tasks)
