"""The IK result with OpenSim's reported errors, :func:`solve_ik` (one trial solved to its
optimum, every frame at once, by :class:`osimlite.ik.solver.BatchSolver`) and
:func:`solve_ik_many` (several trials of one model in one batched solve)."""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from ..model.model import ROTATIONAL, Model
from .problem import CoordinateTask, IKProblem, IKWarning, build_problem
from .solver import BatchSolver, SolverOptions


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
    # runs of frames the solver found in a wrong basin (a probe started afresh at a later frame
    # reached a lower J) and solved again: see :func:`_basin_reports`; written by the tool as
    # ``<name>_ik_basins.json`` when not empty
    basins: list[dict] = field(default_factory=list)
    # clamped coordinates resting on a bound that the markers pull them beyond by enough to lower
    # J by more than 1 % on some frame (see :func:`_bound_pulls`); also in ``<name>_ik_basins.json``
    bound_pulls: list[dict] = field(default_factory=list)

    @property
    def basin_flags(self) -> np.ndarray:
        """(T,) bool: frames of a run that was found in a wrong basin (and re-solved)."""
        flags = np.zeros(len(self.times), dtype=bool)
        for b in self.basins:
            flags[(self.times >= b["t_first"]) & (self.times <= b["t_last"])] = True
        return flags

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

    def coordinates_table(self, in_degrees: bool = True) -> tuple[list[str], np.ndarray]:
        """(labels, values): ``time`` (s) + coordinates (m, rotational ones in degrees if
        ``in_degrees``, else rad): OpenSim's .mot columns."""
        vals = self.coordinates.copy()
        if in_degrees:
            rot = self.motion_types == ROTATIONAL
            vals[:, rot] = np.rad2deg(vals[:, rot])
        return ["time", *self.coordinate_names], np.column_stack([self.times, vals])

    def errors_table(self) -> tuple[list[str], np.ndarray]:
        """(labels, values) of OpenSim's ``_ik_marker_errors.sto``: time (s), total squared
        error (m²), marker error RMS and max (m)."""
        return (["time", "total_squared_error", "marker_error_RMS", "marker_error_max"],
                np.column_stack([self.times, self.total_squared_error, self.marker_error_rms, self.marker_error_max]))

    def per_marker_table(self) -> tuple[list[str], np.ndarray]:
        """(labels, values): time (s) + each marker's error (m)."""
        return ["time", *self.marker_names], np.column_stack([self.times, self.marker_errors])

    def locations_table(self) -> tuple[list[str], np.ndarray]:
        """(labels, values) of OpenSim's ``_ik_model_marker_locations.sto``: time (s) + each
        model marker's ground position (m) as ``<name>_tx``, ``_ty``, ``_tz``."""
        labels = ["time", *(f"{n}_{ax}" for n in self.marker_names for ax in ("tx", "ty", "tz"))]
        return labels, np.column_stack([self.times, self.marker_positions.reshape(len(self.times), -1)])

    @staticmethod
    def _frame(table: tuple[list[str], np.ndarray]):
        import pandas as pd
        labels, values = table
        return pd.DataFrame(values, columns=labels)

    def to_dataframe(self, in_degrees: bool = True):
        """``time`` + coordinates; rotational ones in degrees if ``in_degrees`` (OpenSim's .mot)."""
        df = self._frame(self.coordinates_table(in_degrees))
        df.attrs["inDegrees"] = in_degrees
        return df

    def errors_dataframe(self):
        return self._frame(self.errors_table())

    def per_marker_dataframe(self):
        return self._frame(self.per_marker_table())

    def locations_dataframe(self):
        return self._frame(self.locations_table())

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
                f"{rms.mean():.2f} mm (peak {rms.max():.2f} mm), max error mean {mx.mean():.1f} mm (peak "
                f"{mx.max():.1f} mm); worst markers (mean error): {w}.{skipped}")   # names: docs/ik.md


def _basin_reports(problem: IKProblem, solver: BatchSolver, offset: int = 0, stop: int | None = None,
                   name: str = "") -> tuple[list[dict], list[str]]:
    """The solver's wrong-basin finds (``solver.basins``) for this problem's frames
    ``offset:stop`` of the solved (maybe stacked) problem, as JSON-ready dicts — times, the
    frames re-solved, J before and after at a probe frame and the coordinates that moved by
    more than 5° (5 mm) there, in degrees (metres) — and one warning line each."""
    out, msgs = [], []
    stop = problem.n_frames + offset if stop is None else stop
    names = problem.model.coordinate_names
    rot = problem.model.motion_types() == ROTATIONAL
    for b in solver.basins:
        a, z = b["run"]
        if a < offset or a >= stop:
            continue
        coords = []
        for zi in np.flatnonzero(np.abs(b["z_after"] - b["z_before"]) > np.deg2rad(5.0)):
            c = int(problem.free[zi])
            f = np.degrees if rot[c] else float
            coords.append({"coordinate": names[c], "before": float(f(b["z_before"][zi])),
                           "after": float(f(b["z_after"][zi])), "unit": "deg" if rot[c] else "m"})
        t = problem.times
        rep = {"t_first": float(t[a - offset]), "t_last": float(t[z - offset]),
               "frames_resolved": [int(problem.rows[f - offset]) for f in b["frames"]],
               "probe_time": float(t[b["probe"] - offset]), "J_before": b["J_before"], "J_after": b["J_after"],
               "coordinates": coords}
        out.append(rep)
        moved = ", ".join(f"{c['coordinate']} {c['before']:.4g} -> {c['after']:.4g} {c['unit']}" for c in coords[:6])
        msgs.append(f"frames {rep['t_first']:.5g}–{rep['t_last']:.5g} s{f' of trial {name}' if name else ''} were in a "
                    f"wrong basin: a fresh start at t = {rep['probe_time']:.5g} s reached J = {b['J_after']:.4g} "
                    f"instead of {b['J_before']:.4g}; re-solved from it ({moved or 'no coordinate moved > 5°'})")
    return out, msgs


BOUND_PULL = 0.01   # a bound-held coordinate whose release would lower J by more than this (relative)


def _bound_pulls(problem: IKProblem, solver: BatchSolver, Z: np.ndarray, frames: np.ndarray,
                 name: str = "") -> tuple[list[dict], list[str]]:
    """Clamped coordinates held on a bound at the solution while the markers pull them beyond it
    (the gradient points out of the range) by enough that freeing the coordinate alone would
    lower J by more than :data:`BOUND_PULL` (Newton's estimate g²/2H along it): a possible wrong
    basin (an elbow held straight while the humerus turned to compensate, issue 24) or a range
    too narrow for the subject. One normal-equation evaluation of the frames with a coordinate
    on a bound; nothing when none is."""
    lo, hi = problem.lower, problem.upper
    if not len(frames) or not (np.isfinite(lo) | np.isfinite(hi)).any():
        return [], []
    at_lo, at_hi = np.abs(Z - lo) <= 1e-9, np.abs(Z - hi) <= 1e-9
    rows = np.flatnonzero((at_lo | at_hi).any(axis=1))
    if rows.size == 0:
        return [], []
    J, g, H = solver.normal_equations(Z[rows], frames[rows])
    d = np.maximum(np.diagonal(H, axis1=1, axis2=2), 1e-300)
    out = (at_lo[rows] & (g > 0)) | (at_hi[rows] & (g < 0))
    frac = np.where(out, g * g / (2 * d), 0.0) / np.maximum(J, 1e-300)[:, None]
    names, rot = problem.model.coordinate_names, problem.model.motion_types() == ROTATIONAL
    reps, msgs = [], []
    for zi in np.flatnonzero((frac > BOUND_PULL).any(axis=0)):
        hit = rows[frac[:, zi] > BOUND_PULL]
        c = int(problem.free[zi])
        t = problem.times[frames[hit]]
        bound = float(Z[hit[0], zi])
        unit, shown = ("deg", float(np.degrees(bound))) if rot[c] else ("m", bound)
        rep = {"coordinate": names[c], "bound": shown, "unit": unit, "t_first": float(t[0]), "t_last": float(t[-1]),
               "frames": int(hit.size), "max_fraction": float(frac[:, zi].max())}
        reps.append(rep)
        msgs.append(f"{names[c]}{f' (trial {name})' if name else ''} rests on its bound {shown:.4g} {unit} at "
                    f"{hit.size} frame(s) (t = {t[0]:.5g}–{t[-1]:.5g} s) while the markers pull it beyond: freeing it "
                    f"would lower J by up to {100 * rep['max_fraction']:.3g} %; a possible wrong basin, or a range "
                    "too narrow for the subject")
    return reps, msgs


def _result(problem: IKProblem, solver: BatchSolver, Z: np.ndarray, seconds: float, name: str = "",
            positions=None, accuracy: float | None = None, basins=None) -> IKResult:
    """The IKResult of ``problem`` solved at free coordinates ``Z`` (T, nz; NaN rows: skipped).
    ``positions(Zs, frames, Q)``: the (n, m, 3) positions of the problem's markers at those
    frames, if the caller has them (else from the solver's last check, or forward kinematics).
    ``accuracy``: the setup's, for the closure check of Point/Weld loops (:func:`_check_closure`)."""
    ok = np.all(np.isfinite(Z), axis=1) if Z.shape[1] else solver._w.sum(axis=1) > 0
    Zs = Z[ok]
    frames = np.flatnonzero(ok)
    Q, _ = problem.expand(Zs, frames=frames)
    notes = _check_closure(problem, frames, accuracy, name)
    found, msgs = basins if basins is not None else _basin_reports(problem, solver, name=name)
    pulls, pull_msgs = _bound_pulls(problem, solver, Zs, frames, name)
    msgs = msgs + pull_msgs
    for msg in msgs:
        warnings.warn(msg, IKWarning, stacklevel=4)
    X = (solver.marker_positions_at if positions is None else positions)(Zs, frames, Q)
    obs = problem.observed[ok]
    err = np.sqrt(((X - obs) ** 2).sum(axis=2))
    err = np.where(np.isfinite(err), err, 0.0)
    obj = solver.objective(Zs, frames, Q, X) if len(frames) else np.zeros(0)
    return IKResult(times=problem.times[ok], coordinates=Q, coordinate_names=problem.model.coordinate_names,
                    motion_types=problem.model.motion_types(), marker_names=list(problem.marker_names),
                    marker_errors=err, marker_positions=X, objective=obj, rows=problem.rows[ok],
                    skipped_times=problem.times[~ok], seconds=seconds, name=name,
                    warnings=list(problem.warnings) + notes + msgs, basins=found, bound_pulls=pulls)


def _check_closure(problem: IKProblem, frames: np.ndarray, accuracy: float | None, name: str) -> list[str]:
    """After the final expansion of ``frames``: frames whose Point/Weld loops did not close.

    OpenSim's assembler (Simbody ``Assembler::track``) accepts a frame whose largest constraint
    error is at most its tolerance, accuracy/10, and otherwise throws ("Unable to achieve required
    assembly error tolerance"), which ends the InverseKinematicsTool's run with nothing written.
    osimlite does the same: an :class:`IKError` naming the first such frame (and how many there
    are) when an error exceeds accuracy/10; errors above :data:`problem.CLOSED` (1e-10) but within
    OpenSim's tolerance give a warning (returned, and issued) naming the frames."""
    loops = problem.loops
    if loops is None or loops.open is None or not len(frames):
        return []
    from .problem import CLOSED, IKError
    tol = (1e-5 if accuracy is None else accuracy) / 10
    gap = loops.gap
    bad = np.flatnonzero(gap > tol)
    trial = f" of trial {name}" if name else ""
    if bad.size:
        i = bad[0]
        raise IKError(f"the constraints cannot be satisfied at marker-file row {int(problem.rows[frames[i]])}{trial} "
                      f"(t = {problem.times[frames[i]]:.6g} s): largest constraint error {gap[i]:.3g} > OpenSim's "
                      f"assembly tolerance accuracy/10 = {tol:.3g} ({bad.size} frame(s) in all); OpenSim 4.6 stops "
                      "the run there too (Simbody: 'Unable to achieve required assembly error tolerance') — the "
                      "markers pull the model away from any closed configuration")
    near = np.flatnonzero(gap > CLOSED)
    msg = (f"the constraints close only to {gap[near].max():.3g} (m / rad) at {near.size} frame(s){trial} "
           f"(t = {', '.join(f'{problem.times[frames[i]]:.5g}' for i in near[:5])}{', …' if near.size > 5 else ''}): "
           f"within OpenSim's assembly tolerance accuracy/10 = {tol:.3g}, so accepted as OpenSim accepts them")
    warnings.warn(msg, IKWarning, stacklevel=4)
    return [msg]


def solve_ik(model: Model, markers, marker_weights: Mapping[str, float] | None = None,
             coordinate_tasks: Sequence[CoordinateTask] = (), time_range=None, accuracy: float | None = None,
             coordinate_data=None, name: str = "", options: SolverOptions | None = None,
             progress: bool = False, constraint_weight: float = math.inf) -> IKResult:
    """Inverse kinematics over a marker trial, solved to the optimum.

    ``markers``: TRCData or .trc path; ``marker_weights``: {marker: weight} of the applied
    marker tasks (None: all markers, weight 1); ``coordinate_tasks``: :class:`CoordinateTask`
    list; ``time_range``: (start, end) s, None = whole file; ``accuracy``: accepted for
    compatibility with OpenSim setups — osimlite always converges to the optimum (its
    tolerance is ``options.xtol``). Frames where no weighted marker is observed are skipped
    with a warning. ``progress``: a tqdm bar on stderr for long trials (> 2000 frames) when
    stderr is a terminal. ``constraint_weight``: Inf (default) enforces the model's constraints
    exactly; a finite w ≥ 0 turns them into the penalty w·‖qerr‖²/2, as OpenSim's
    InverseKinematicsSolver does with that weight (see :func:`build_problem`; 0 ignores them).
    """
    t0 = time.perf_counter()
    problem = build_problem(model, markers, marker_weights, coordinate_tasks, time_range, coordinate_data,
                            constraint_weight=constraint_weight)
    return _solve_alone(problem, options, name, t0, progress, accuracy)


def _solve_alone(problem: IKProblem, options: SolverOptions | None, name: str, t0: float,
                 progress: bool = False, accuracy: float | None = None) -> IKResult:
    """Solve one trial's problem (``t0``: when its work started, for ``seconds``)."""
    solver = BatchSolver(problem, options)
    bar = None
    if progress:   # on a terminal, shown after 2 s (osimlite/cli.py)
        from ..cli import progress_bar
        bar = progress_bar(True, f"IK {name}".strip(), problem.n_frames, "frame")
    try:
        Z = solver.solve(progress=bar.update if bar is not None else None)
    finally:
        if bar is not None:
            bar.close()
    return _warn_skipped(_result(problem, solver, Z, time.perf_counter() - t0, name, accuracy=accuracy))


def _warn_skipped(res: IKResult, stacklevel: int = 4) -> IKResult:
    """Warn (and record in ``res.warnings``) when frames with no observed weighted marker were
    skipped; returns ``res``. ``stacklevel``: that of the public function's caller."""
    if len(res.skipped_times):
        msg = (f"{len(res.skipped_times)} frame(s) {f'of trial {res.name} ' if res.name else ''}have no observed "
               f"weighted marker and were skipped (OpenSim would abort the whole run): "
               f"t = {', '.join(f'{t:.5g}' for t in res.skipped_times[:10])}")
        warnings.warn(msg, IKWarning, stacklevel=stacklevel)
        res.warnings.append(msg)
    return res


@dataclass
class IKTrial:
    """One trial for :func:`solve_ik_many`: the arguments :func:`solve_ik` takes besides the model."""
    markers: object
    marker_weights: Mapping[str, float] | None = None
    coordinate_tasks: Sequence[CoordinateTask] = ()
    time_range: tuple[float, float] | None = None
    coordinate_data: object = None
    name: str = ""


def _stack_problems(problems: list[IKProblem]):
    """One problem holding every trial's frames (markers: the union of the trials' markers in
    use; a marker or coordinate task a trial does not use has weight 0 in its frames), with the
    per-frame weights and the trials' frame ranges."""
    p0 = problems[0]
    for p in problems[1:]:
        if not (np.array_equal(p.free, p0.free) and np.array_equal(p.fixed, p0.fixed)):
            raise ValueError("solve_ik_many: the trials must use one model (same free coordinates)")
    mk = list(dict.fromkeys(int(i) for p in problems for i in p.marker_index))
    tc = list(dict.fromkeys(int(i) for p in problems for i in p.task_coords))
    T = sum(p.n_frames for p in problems)
    observed = np.full((T, len(mk), 3), np.nan)
    w = np.zeros((T, len(mk)))
    targets = np.zeros((T, len(tc)))
    tw = np.zeros((T, len(tc)))
    segments = []
    t0 = 0
    for p in problems:
        t1 = t0 + p.n_frames
        cols = [mk.index(int(i)) for i in p.marker_index]
        observed[t0:t1, cols] = p.observed
        w[t0:t1, cols] = p.frame_weights()
        tcols = [tc.index(int(i)) for i in p.task_coords]
        targets[t0:t1, tcols] = p.task_targets
        tw[t0:t1, tcols] = p.task_weights
        segments.append((t0, t1))
        t0 = t1
    model = p0.model
    stacked = IKProblem(model=model, times=np.concatenate([p.times for p in problems]),
                        rows=np.concatenate([p.rows for p in problems]),
                        marker_names=[model.markers[i].name for i in mk], marker_index=np.array(mk, dtype=int),
                        weights=np.ones(len(mk)), observed=observed, task_coords=np.array(tc, dtype=int),
                        task_weights=np.ones(len(tc)), task_targets=targets, free=p0.free, fixed=p0.fixed,
                        fixed_values=p0.fixed_values, couplers=p0.couplers, lower=p0.lower, upper=p0.upper)
    return stacked, w, tw, segments


def solve_ik_many(model: Model, trials: Sequence[IKTrial | Mapping], options: SolverOptions | None = None,
                  constraint_weight: float = math.inf) -> list[IKResult]:
    """Inverse kinematics of several trials of one model in one batched solve.

    ``trials``: :class:`IKTrial` objects (or mappings with the same keys: ``markers``,
    ``marker_weights``, ``coordinate_tasks``, ``time_range``, ``coordinate_data``, ``name``).
    Every trial is solved as :func:`solve_ik` would solve it alone (each from its own first
    frame, with its own markers, weights and tasks; equal to the solver's tolerance) — the
    frames of all trials only share the batched array operations, which amortises their
    per-call cost. Returns one
    :class:`IKResult` per trial, in order (``seconds``: the batch's time split evenly).
    ``constraint_weight`` as in :func:`solve_ik`. Models with Point/WeldConstraints or
    prescribed coordinates, and a finite constraint weight, are solved trial by trial (their
    per-frame constraint state is not batched): the same results, without the batching gain.
    """
    t0 = time.perf_counter()
    trials = [t if isinstance(t, IKTrial) else IKTrial(**t) for t in trials]
    if not trials:
        return []
    problems = [build_problem(model, t.markers, t.marker_weights, t.coordinate_tasks, t.time_range,
                              t.coordinate_data, constraint_weight=constraint_weight) for t in trials]
    if any(p.loops is not None or p.penalty is not None or p.prescribed.size for p in problems):
        # Point/Weld constraints, penalties and prescribed coordinates carry per-frame state
        # the stacked problem does not hold: each trial is solved alone (same results, no batching)
        return [_solve_alone(p, options, t.name, time.perf_counter()) for t, p in zip(trials, problems)]
    stacked, w, tw, segments = _stack_problems(problems)
    solver = BatchSolver(stacked, options, frame_weights=w, task_weights=tw, segments=segments)
    Z = solver.solve()
    seconds = (time.perf_counter() - t0) / len(trials)
    out = []
    col = {int(i): k for k, i in enumerate(stacked.marker_index)}
    for t, p, (a, b) in zip(trials, problems, segments):
        cols = np.array([col[int(i)] for i in p.marker_index], dtype=int)

        def positions(Zs, frames, Q, a=a, cols=cols):  # the stacked solve's, this trial's markers
            return solver.marker_positions_at(Zs, frames + a, Q)[:, cols]
        out.append(_warn_skipped(_result(p, BatchSolver(p, options), Z[a:b], seconds, t.name, positions,
                                         basins=_basin_reports(p, solver, a, b, t.name)), stacklevel=3))
    return out
