"""MarkerPlacer: the static pose by IK on the time-averaged static trial, then every marker that
is not ``fixed`` moved onto its averaged experimental position in its parent frame
(opensim-core ``Tools/MarkerPlacer.cpp``).

Two averages, as in OpenSim: the IK sees the rows with t0 ≤ t ≤ t1 averaged (a marker missing
in any of them is missing; ``TimeSeriesTable::averageRow``), the markers are moved to the average
over the frames from the last at or before t0 to the first at or after t1 with NaN frames skipped
per marker (``MarkerData::averageFrames``, which also warns when a marker moves more than
``max_marker_movement`` in any axis). The time range is clipped to the file. Model markers absent
from the static trial are deleted first. The IK is OpenSim's problem (marker and coordinate tasks,
constraints exact) from the default pose, solved by default as OpenSim solves it: Simbody's
Assembler and its L-BFGS (L-BFGS-B with clamped coordinates) stopped at MarkerPlacer's accuracy
1e-4 (:mod:`.opensim_pose`), so the pose and the markers placed from it are OpenSim's, not the
exact optimum's (up to 0.6° and 9 mm apart on gait2392 subject01). Where OpenSim would use IPOPT
(constraint equations), or with ``exact=True``, the pose is the exact optimum.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelError
from ..formats.trc import TRCData
from ..ik.problem import CoordinateTask, IKProblem, build_problem
from ..ik.result import IKResult, _result, _warn_skipped
from ..ik.solver import BatchSolver
from ..model.model import Model
from .factors import ScaleWarning, frame_range
from .markerset import delete_unused_markers
from .opensim_pose import MARKER_PLACER_ACCURACY, AssemblerPose, assemble_like_opensim, emulation_applies
from .setup import MarkerPlacerSetup


@dataclass
class Placement:
    """The result of :func:`place_markers`.

    ``model``: the model with its markers moved (and unused ones deleted); ``pose``: (n_coords,)
    the static pose (rad / m); ``ik``: the one-frame IK result (its errors are the static pose's
    *before* the markers move, as OpenSim logs them); ``time``: the IK frame's time (s);
    ``moved``: marker → displacement (m) of its location in its frame; ``deleted``: markers
    removed because the static trial lacks them. ``method``: ``opensim`` (the pose OpenSim's
    Assembler reaches, :mod:`.opensim_pose`) or ``exact`` (the optimum); ``emulation``: the
    emulated solve (None with ``exact``, or where OpenSim uses another optimizer: ``note`` says
    why); ``exact_objective``: the IK objective at the exact optimum, ``objective`` at ``pose``."""
    model: Model
    pose: np.ndarray
    ik: IKResult
    time: float
    moved: dict[str, float] = field(default_factory=dict)
    deleted: list[str] = field(default_factory=list)
    frames: tuple[int, int] = (0, 0)
    method: str = "exact"
    objective: float = float("nan")
    exact_objective: float = float("nan")
    exact_pose: np.ndarray | None = None
    emulation: AssemblerPose | None = None
    note: str = ""

    @property
    def total_squared_error(self) -> float:
        return float(self.ik.total_squared_error[0])

    @property
    def rms(self) -> float:
        return float(self.ik.marker_error_rms[0])

    @property
    def max_error(self) -> float:
        return float(self.ik.marker_error_max[0])

    @property
    def worst_marker(self) -> str:
        return self.ik.worst_marker[0]

    def log_line(self) -> str:
        """The static pose's errors, worded as OpenSim's MarkerPlacer logs them."""
        return (f"Frame at (t = {self.time:g}):\t total squared error = {self.total_squared_error!r}, marker error: "
                f"RMS = {self.rms!r}, max = {self.max_error!r} ({self.worst_marker})")

    def pose_line(self) -> str:
        """How the static pose was solved, with both IK objectives (osimlite's own log line)."""
        if self.method == "opensim" and self.emulation is not None:
            e = self.emulation
            dq = np.abs(self.pose - self.exact_pose) if self.exact_pose is not None else np.zeros(1)
            return (f"Static pose: OpenSim's Assembler ({e.optimizer}, accuracy {MARKER_PLACER_ACCURACY:g}) reproduced, "
                    f"{e.iterations} iterations ({e.status}): IK objective = {self.objective!r}; exact optimum "
                    f"objective = {self.exact_objective!r} (max |dq| {float(dq.max()):.3g} rad / m)")
        why = f"; {self.note}, which osimlite does not reproduce" if self.note and self.note != "exact=True" else ""
        return f"Static pose: the exact IK optimum{why}: IK objective = {self.objective!r}"


def averaged_rows(trc: TRCData, t0: float, t1: float) -> np.ndarray:
    """(M, 3) TimeSeriesTable::averageRow over t0 ≤ t ≤ t1 (NaN propagates)."""
    sel = (trc.times >= t0) & (trc.times <= t1)
    if not np.any(sel):
        raise ModelError(f"{trc.path}: no frame lies in the time range {t0:g}..{t1:g} s")
    return trc.positions[sel].sum(axis=0) / int(sel.sum())


def averaged_frames(trc: TRCData, t0: float, t1: float, threshold: float = -1.0,
                    where: str = "") -> tuple[np.ndarray, tuple[int, int]]:
    """(M, 3) MarkerData::averageFrames (NaN frames skipped per marker), and the frame range used."""
    s, e = frame_range(trc.times, t0, t1)
    block = trc.positions[s:e + 1]
    ok = np.all(np.isfinite(block), axis=2)
    n = ok.sum(axis=0)
    total = np.where(ok[..., None], block, 0.0).sum(axis=0)
    avg = np.where(n[:, None] > 0, total / np.maximum(n, 1)[:, None], np.nan)
    if threshold > 0:
        for j, name in enumerate(trc.marker_names):
            if n[j] == 0:
                warnings.warn(f"{where}: marker {name} is missing in frames {s + 1} to {e + 1} of {trc.path}; its "
                              "coordinates are set to NaN", ScaleWarning, stacklevel=3)
                continue
            span = block[ok[:, j], j].max(axis=0) - block[ok[:, j], j].min(axis=0)
            if np.any(span > threshold):
                warnings.warn(f"{where}: movement of marker {name} in {trc.path} is {span.max():g} m "
                              f"(max_marker_movement = {threshold:g})", ScaleWarning, stacklevel=3)
    return avg, (s, e)


def place_markers(model: Model, trc: TRCData, mp: MarkerPlacerSetup, coordinate_data=None,
                  where: str = "", exact: bool = False) -> Placement:
    """MarkerPlacer on ``model`` (not changed) with the static trial ``trc``.

    The static pose is the one OpenSim's MarkerPlacer reaches (its Assembler's L-BFGS or L-BFGS-B
    at accuracy 1e-4 from the default pose, :func:`.opensim_pose.assemble_like_opensim`); the exact
    optimum with ``exact=True`` or for models OpenSim solves with IPOPT (``Placement.note`` says
    why). Both objectives are in the result."""
    if mp.time_range is None:
        raise ModelError(f"{where}: MarkerPlacer <time_range> is unspecified")
    t0, t1 = mp.time_range
    t0, t1 = max(t0, float(trc.times[0])), min(t1, float(trc.times[-1]))
    if not t1 > t0:
        raise ModelError(f"{where}: MarkerPlacer time_range {mp.time_range[0]:g}..{mp.time_range[1]:g} s lies "
                         f"outside the marker data {trc.path} ({trc.times[0]:g}..{trc.times[-1]:g} s), or is empty")
    ik_row = averaged_rows(trc, t0, t1)
    move_to, frames = averaged_frames(trc, t0, t1, mp.max_marker_movement, where)
    model, deleted = delete_unused_markers(model, trc.marker_names)
    static = TRCData.from_arrays([t0], trc.marker_names, ik_row[None], units=trc.units)
    static.path = trc.path
    weights = mp.marker_weights()
    ctasks = [CoordinateTask(t.name, t.weight, t.value_type, t.value) for t in mp.coordinate_tasks if t.apply]
    for t in ctasks:
        model.coordinate(t.name)   # a task on an unknown coordinate: ModelError naming it
    t_solve = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        problem = build_problem(model, static, weights, ctasks, None, coordinate_data)
        emulated, note = None, "exact=True"
        if not exact:
            note = emulation_applies(problem, ctasks) or ""
            if not note:
                emulated = assemble_like_opensim(problem, 0, MARKER_PLACER_ACCURACY, ctasks)
                if emulated is None:
                    note = "no weighted marker observed"
        # the exact optimum: from OpenSim's pose when there is one (the optimum of its basin, a few
        # Gauss-Newton steps away), else from the default pose and its perturbations (solve_ik's starts)
        solver = BatchSolver(problem)
        Z = solver.solve(emulated.q[problem.free][None] if emulated is not None else None)
        ik = _warn_skipped(_result(problem, solver, Z, time.perf_counter() - t_solve, "static pose"), stacklevel=3)
        q_exact = np.asarray(ik.coordinates[0], float)
    exact_objective = float(ik.objective[0]) if len(ik.objective) else float("nan")
    if emulated is not None:
        q = emulated.q
        ik = _result_at(problem, q, ik, emulated.objective)
    else:
        q = q_exact
    placed = model.copy()
    kin = model.kinematics   # the frames are the same: only markers move
    moved = {}
    for m in list(placed.markers):
        if m.fixed:
            continue
        if m.name not in trc.marker_names:
            continue
        p = move_to[trc.marker_names.index(m.name)]
        if not np.all(np.isfinite(p)):
            warnings.warn(f"{where}: marker {m.name} has no valid coordinates in {trc.path}; it is not moved",
                          ScaleWarning, stacklevel=2)
            continue
        X = kin.frame_transform(m.parent_frame, q)
        loc = X[:3, :3].T @ (p - X[:3, 3])
        moved[m.name] = float(np.linalg.norm(loc - m.location))
        placed.set_marker_location(m.name, loc)
    return Placement(placed, q, ik, t0, moved, deleted, frames, method="opensim" if emulated is not None else "exact",
                     objective=emulated.objective if emulated is not None else exact_objective,
                     exact_objective=exact_objective, exact_pose=q_exact, emulation=emulated, note=note)


def _result_at(problem: IKProblem, q: np.ndarray, like: IKResult, objective: float) -> IKResult:
    """The one-frame IKResult of ``problem`` at pose ``q`` (n_coords,): marker errors and
    positions there (``like``: the exact solve's result, for names and types)."""
    X = problem.model.kinematics.marker_positions(q[None], problem.marker_index)
    err = np.sqrt(((X - problem.observed) ** 2).sum(axis=2))
    err = np.where(np.isfinite(err), err, 0.0)
    from dataclasses import replace
    return replace(like, coordinates=q[None].copy(), marker_errors=err, marker_positions=X,
                   objective=np.full(1, objective), skipped_times=np.zeros(0))
