"""Marker-placement refinement (Price et al. 2019): move model markers in their body frames
(and optionally joint frames) to minimise IK tracking error over dynamic trials.

Two methods minimise the same bilevel objective (see :mod:`osimlite.refine.objective`):

* ``pattern`` — the paper's coordinate-wise search with fixed steps (1 mm, 0.005 rad), its
  no-effect rule and its convergence rule (``refinement-algorithm.md`` §2); no bound or
  prior unless asked for;
* ``gradient`` — L-BFGS on the objective with exact derivatives by implicit differentiation
  through every frame's IK optimum, plus a displacement prior and a per-marker bound
  (:mod:`osimlite.refine.gradient`) so that one trial's soft-tissue artefact is not fitted.

Validation trials are held out of the objective; their RMS is tracked during the search and
every trial is scored before and after (:mod:`osimlite.refine.validation`).

Entry point for labs: ``python -m osimlite.refine setup.xml`` (see ``docs/refine.md``).
"""
from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..errors import NumericalError
from ..ik.problem import IKWarning
from ..ik.result import solve_ik
from ..model.model import Model
from .objective import Penalty
from .gradient import gradient_search
from .pattern import pattern_search
from .problem import (NumericalWarning, RefineError, RefineResult, Refinement, Trial, TrialStats, build_params,
                      joint_frame_path)
from .validation import (EVALUATION, FITTED, VALIDATION, RefineWarning, TrialCheck, ValidationReport,
                         ValidationTracker, score_trials)

#: Defaults of the gradient method (docs/refine.md, "Why these defaults"): a prior
#: λ·(J₀/K)·Σ‖dᵢ‖²/(n·(10 mm)²) with λ = 0.02, and no marker moved more than 80 mm (the largest
#: move of the paper's exhaustive-search models, a head marker). ``pattern`` uses neither.
GRADIENT_REGULARIZATION = 0.02
GRADIENT_MAX_MOVE = 0.08
EARLY_STOPPING_PATIENCE = 5   # iterations without a better admissible validation iterate
#: With validation trials the prior's λ is chosen by validation along λ, λ/10, …, λ/10³
#: (docs/refine.md, "λ chosen by validation"); a stage must lower the best validation mean
#: RMS by more than 0.5 % for the path to go on.
REGULARIZATION_PATH_FACTOR = 10.0
REGULARIZATION_PATH_STEPS = 3
REGULARIZATION_PATH_RTOL = 5e-3


# ====================================================================== API
def evaluate_trials(model: Model, trials: Sequence[Trial]) -> list[TrialStats]:
    """IK on each trial: mean RMS and mean max marker error (mm), and mean error per marker."""
    out = []
    for tr in trials:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IKWarning)
            res = solve_ik(model, tr.markers, tr.marker_weights, tr.coordinate_tasks, tr.time_range)
        per = {n: float(res.marker_errors[:, i].mean() * 1000) for i, n in enumerate(res.marker_names)}
        out.append(TrialStats(tr.name, float(res.marker_error_rms.mean() * 1000),
                              float(res.marker_error_max.mean() * 1000), per))
    return out


def _as_trials(trials) -> list[Trial]:
    if isinstance(trials, (str, Path, Trial)):
        trials = [trials]
    return [t if isinstance(t, Trial) else Trial.from_setup(t) for t in trials]


def _trial_key(tr: Trial):
    """Identity of a trial: its marker file and time range (a setup listed twice, or two
    setups naming the same data and time range, are the same trial)."""
    m = tr.markers
    src = getattr(m, "path", None) if not isinstance(m, (str, Path)) else m
    src = str(Path(src).resolve()) if src else f"id:{id(m)}"
    tr_ = tuple(round(float(v), 6) for v in tr.time_range) if tr.time_range is not None else None
    return src, tr_


def check_trials(model: Model, roles: dict[str, list[Trial]]) -> None:
    """Refuse a trial listed twice (in one or two roles); errors name the IK setup file. Marker
    tasks for markers the model lacks are ignored with an :class:`IKWarning`, exactly as
    ``python -m osimlite.ik`` (and OpenSim's IK) ignore them."""
    seen: dict = {}
    for role, lst in roles.items():
        for tr in lst:
            where = str(tr.setup) if tr.setup else tr.name
            key = _trial_key(tr)
            if key in seen:
                raise RefineError(f"{where}: trial {tr.name!r} is listed twice (as {seen[key][0]} trial "
                                  f"{seen[key][1]} and as {role} trial); list each trial once")
            seen[key] = (role, where)
            missing = [n for n, w in tr.marker_weights.items() if w > 0 and n not in model.marker_names]
            if missing:  # as osimlite.ik and OpenSim's IK: tasks for markers not in the model are ignored
                warnings.warn(f"{where}: {role} trial {tr.name!r}: marker tasks name markers not in the model "
                              f"(ignored): {', '.join(missing)}", IKWarning, stacklevel=3)


def _numerical_note(notes: list, emit, msg: str) -> None:
    """A numerical guard acted: a NumericalWarning, a log line and a report note."""
    msg = f"refine: {msg}"
    notes.append(msg)
    emit(msg)
    warnings.warn(msg, NumericalWarning, stacklevel=3)


def _load_data(trials: Sequence[Trial]) -> None:
    from ..formats.markers import read_markers
    from ..formats.trc import TRCData
    for tr in trials:
        data = tr.markers if isinstance(tr.markers, TRCData) else read_markers(tr.markers)
        tr.markers = data
        if tr.time_range is not None:
            t0, t1 = tr.time_range
            if t1 < data.times[0] or t0 > data.times[-1] or t1 < t0:
                where = f"{tr.setup}: " if tr.setup else ""
                raise RefineError(f"{where}trial {tr.name}: time range {t0:g}..{t1:g} s lies outside the data "
                                  f"({data.times[0]:g}..{data.times[-1]:g} s)")


def _prior_function(ref: Refinement, u_start: np.ndarray, regularization: float, f0: float):
    """λ·(J₀/K)·Σᵢ‖dᵢ‖²/(n·(10 mm)²) over the searched markers (K fitted trials), as a function of the model
    (the pattern search's version of the gradient method's prior)."""
    from .gradient import PRIOR_SCALE_MM
    idx = [k for k, p in enumerate(ref.params) if p.kind == "marker" and not p.locked]
    n = max(1, len({ref.params[k].name for k in idx}))
    c = regularization * f0 / ref.n_trials / (n * PRIOR_SCALE_MM ** 2)

    def prior() -> float:
        d = (ref.values()[idx] - u_start[idx]) * 1000.0
        return c * float(d @ d)
    return prior


def _move_worst_to_fit(ref: Refinement, tracker: ValidationTracker, val_list, trial_list, z_before, u_start,
                       added: list, emit, objective, penalties, trim) -> float:
    """Move the tracked validation trial that got relatively most worse into the fitted
    trials (its IK warm-started from its manual-model solution). Returns its objective at the
    start point (added to the prior's normalisation)."""
    from .objective import TrialTerm
    last = tracker.history[-1]
    rel = (np.array(last["rms_mm"]) - tracker.initial) / tracker.initial
    k = int(np.argmax(rel))
    name = tracker.names[k]
    j = next(i for i, t in enumerate(val_list) if t.name == name)
    tr = val_list[j]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IKWarning)
        from ..ik.problem import build_problem
        pr = build_problem(ref.model, tr.markers, tr.marker_weights, tr.coordinate_tasks, tr.time_range)
    term = TrialTerm(pr, objective, penalties, trim, name=tr.name)
    u_now = ref.values()
    ref.set_values(u_start)
    term.solver.Z = term.Z = term.solver.solve(z_before[len(trial_list) + j])
    f_origin = term.evaluate().total
    ref.set_values(u_now)
    term.solve()
    ref.add_term(term)
    tracker.remove(k)
    added.append(name)
    emit(f"validation trial {name} got {100 * rel[k]:.1f} % worse: added to the fitted trials")
    return f_origin


def choose_regularization_by_halves(model: Model, trials: Sequence[Trial], fold_args: dict) -> tuple[float, dict]:
    """λ of the displacement prior chosen from the fitted trials themselves (no validation
    trials needed; ``regularization="auto"``): 2-fold cross-validation over each trial's two
    halves in time — fit the first halves with the second ones as validation trials (the λ path
    of "λ chosen by validation"), then the other way round — and take the geometric mean of the
    two folds' λ. Returns (λ, evidence for the report)."""
    from .problem import Trial as _T
    _load_data(trials)
    first, second = [], []
    for tr in trials:
        times = tr.markers.times
        t0, t1 = tr.time_range if tr.time_range is not None else (float(times[0]), float(times[-1]))
        mid = 0.5 * (t0 + t1)
        first.append(_T(f"{tr.name}_first_half", tr.markers, tr.marker_weights, tr.coordinate_tasks, (t0, mid),
                        tr.setup))
        second.append(_T(f"{tr.name}_second_half", tr.markers, tr.marker_weights, tr.coordinate_tasks,
                         (mid + 1e-9, t1), tr.setup))
    folds = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for fit, val in ((first, second), (second, first)):
            r = refine_markers(model, fit, validation_trials=val, regularization=GRADIENT_REGULARIZATION,
                               early_stopping=True, **fold_args)
            folds.append({"fitted": [t.name for t in fit], "regularization_chosen": r.settings["regularization_chosen"],
                          "validation_rms_mm": [c.rms_after_mm for c in r.validation.by_role(VALIDATION)],
                          "evaluations": r.evaluations, "seconds": r.seconds})
    lam = float(np.sqrt(np.prod([f["regularization_chosen"] for f in folds])))
    return lam, {"method": "2-fold cross-validation over the trials' halves in time", "folds": folds,
                 "regularization": lam}


def refine_markers(model: Model, trials, markers: Sequence[str] | None = None,
                   locked: Sequence[str] = ("Sternum x", "Sternum y", "Sternum z"),
                   objective: str = "toolbox", tilt_weight: float = 10.0, method: str = "gradient",
                   threshold: float = 0.005, step: float = 0.001, angle_step: float = 0.005,
                   joints: Sequence[str] = (), penalties: Sequence[Penalty] | None = None,
                   tilt_coordinate: str = "pelvis_tilt", max_move: float | None = None,
                   regularization: float | None = None, max_displacement: float | None = None,
                   validation_trials=(), evaluation_trials=(), early_stopping: bool | None = None,
                   validation_stride: int = 8, max_added_trials: int = 0, trim: tuple[int, int] = (3, 2),
                   log: Callable[[str], None] | None = None, progress: bool = False) -> RefineResult:
    """Refine marker locations (and optionally joint frames) of ``model`` on ``trials``.

    ``trials``: IK setup paths (or :class:`Trial`) the objective is summed over.
    ``markers``: names to refine in search order (default: every model marker with an applied
    IK task in some trial). ``locked``: "<marker> <axis>" entries that stay fixed.
    ``objective``: "toolbox" (Σ(1000·TSE)² over frames 3…N−3 + k·mean(tilt°²)) or
    "least_squares". ``tilt_weight``: k (0 disables the tilt penalty; ``penalties`` adds or
    replaces general coordinate penalties). ``method``: "gradient" or "pattern";
    ``threshold``: the pattern search's convergence threshold (m, compared with each
    coordinate's step count × ``step``).

    Safeguards against fitting one trial's artefact (docs/refine.md):
    ``regularization``: λ of the displacement prior λ·(J₀/K)·Σᵢ‖dᵢ‖²/(n·(10 mm)²) (J₀ the starting
    objective, K the fitted trials, n the searched markers, dᵢ in mm); ``max_move``: bound (m) on each marker's
    Euclidean displacement. None = the method's default: gradient λ = 0.02 and 0.08 m;
    pattern neither (the paper's search). 0 disables either. ``max_displacement``: an
    optional per-axis box bound (m) for the gradient method (the old default, 0.1 m).

    ``validation_trials``: IK setups held out of the objective; their RMS is tracked after
    every gradient iteration / pattern pass (on every ``validation_stride``-th frame) and
    scored before and after. ``early_stopping`` (default: on for gradient when validation
    trials are given): keep the tracked iterate with the lowest mean validation RMS among
    those where no validation trial is worse than with the manual model. With validation
    trials and early stopping the gradient method chooses λ by validation: ``regularization``
    starts a path λ, λ/10, λ/100, λ/1000, each stage continued from the best admissible
    iterate, stopped at the first stage that lowers the best mean validation RMS by ≤ 0.5 %
    (``result.settings["regularization_chosen"]``: the λ of the stage the result comes from).
    ``max_added_trials``: when the gradient search ends with a validation trial worse than
    at the start, move the worst one into the fitted trials and continue (at most this many
    times; the subject mode uses 2).
    ``evaluation_trials``: more IK setups only scored before and after.

    The input model is not modified: ``result.model`` is a refined copy. ``result.validation``
    has per-trial before/after RMS by role; ``result.worse_trials`` names every trial (fitted,
    validation or evaluation) whose RMS got worse — each also raises a :class:`RefineWarning`.
    """
    t_start = time.perf_counter()
    if isinstance(regularization, str):
        if regularization != "auto":
            raise RefineError(f"regularization must be a number ≥ 0 or 'auto', got {regularization!r}")
        fold_args = dict(markers=markers, locked=locked, objective=objective, tilt_weight=tilt_weight, method=method,
                         step=step, angle_step=angle_step, joints=joints, tilt_coordinate=tilt_coordinate,
                         max_move=max_move, max_displacement=max_displacement, validation_stride=validation_stride,
                         trim=trim, penalties=[p for p in (penalties or []) if p.frames is None])
        regularization, auto_evidence = choose_regularization_by_halves(model, _as_trials(trials), fold_args)
        if log is not None:
            log(f"regularization chosen from the trials' halves: λ = {regularization:.3g} ({auto_evidence})")
    else:
        auto_evidence = None
    if method not in ("gradient", "pattern"):
        raise RefineError(f"method must be 'gradient' or 'pattern', got {method!r}")
    if objective not in ("toolbox", "least_squares"):
        raise RefineError(f"objective must be 'toolbox' or 'least_squares', got {objective!r}")
    if max_move is None:
        max_move = GRADIENT_MAX_MOVE if method == "gradient" else 0.0
    if regularization is None:
        regularization = GRADIENT_REGULARIZATION if method == "gradient" else 0.0
    if max_move < 0 or regularization < 0:
        raise RefineError(f"max_move and regularization must be ≥ 0, got {max_move!r} and {regularization!r}")
    trial_list = _as_trials(trials)
    if not trial_list:
        raise RefineError("no trials given")
    val_list = _as_trials(validation_trials) if validation_trials else []
    eval_list = _as_trials(evaluation_trials) if evaluation_trials else []
    check_trials(model, {FITTED: trial_list, VALIDATION: val_list, EVALUATION: eval_list})
    if early_stopping is None:
        early_stopping = method == "gradient" and bool(val_list)
    work = model.copy()
    notes: list[str] = []
    applied = []
    for tr in trial_list:
        for n, w in tr.marker_weights.items():
            if n in work.marker_names and n not in applied:
                applied.append(n)
    if markers is None:
        markers = [n for n in work.marker_names if n in applied] if applied else list(work.marker_names)
    markers = list(markers)
    params = build_params(work, markers, locked, joints, step, angle_step)
    unsearched = sorted({e.rsplit(" ", 1)[0] for e in locked
                         if e.rsplit(" ", 1)[0] in work.marker_names and e.rsplit(" ", 1)[0] not in markers})
    if unsearched:
        notes.append(f"locks on markers that are not searched have no effect: {', '.join(unsearched)}")
    inert = [m for m in markers if applied and m not in applied]
    if inert:
        notes.append(f"markers without an applied IK task cannot move (no effect on IK): {', '.join(inert)}")
    if penalties is None:
        penalties = []
    penalties = list(penalties)
    if tilt_weight:
        if tilt_coordinate not in work.coordinate_names:
            raise RefineError(f"tilt penalty: model has no coordinate {tilt_coordinate!r}; set tilt_weight=0 or "
                              "tilt_coordinate")
        penalties.insert(0, Penalty(tilt_coordinate, tilt_weight))
    for pen in penalties:
        if pen.coordinate not in work.coordinate_names:
            raise RefineError(f"penalty names coordinate {pen.coordinate!r}, which is not in the model")
    _load_data(trial_list + val_list + eval_list)
    for n in notes:
        warnings.warn(n, IKWarning, stacklevel=2)
    logs: list[str] = []

    def emit(s: str):
        logs.append(s)
        if log is not None:
            log(s)

    bar = None
    if progress:   # on a terminal, shown after 2 s (osimlite/cli.py)
        from ..cli import progress_bar
        bar = progress_bar(True, f"refine ({method})", unit="eval")
    tick = (lambda n: bar.update(n)) if bar is not None else None
    everything = trial_list + val_list + eval_list
    roles = [FITTED] * len(trial_list) + [VALIDATION] * len(val_list) + [EVALUATION] * len(eval_list)
    t_scored = time.perf_counter()
    before, z_before = score_trials(model, everything)
    timing = {"scoring_before_s": time.perf_counter() - t_scored}
    tracker = (ValidationTracker(work, val_list, validation_stride, z_before[len(trial_list):len(trial_list) +
                                                                            len(val_list)])
               if val_list else None)
    stopped_at = None
    added: list[str] = []
    lam_chosen = regularization
    try:
        ref = Refinement(work, trial_list, params, objective, penalties, trim)
        ref.set_trial_solutions(z_before[:len(trial_list)])  # the manual model's IK, solved for the scores
        for t in ref.terms:                                    # just above, polished by each term's solver
            t.solver.Z = None
            t.Z = t.solver.solve(t.Z)
            t.H0inv = None
        ref.evaluations += 1
        f0 = ref.value()
        if not np.isfinite(f0):
            bad = [t.name for t in ref.terms if not np.isfinite(t.evaluate().total)]
            raise NumericalError(f"refine: the objective with the input model is not finite on trial(s) "
                                 f"{', '.join(bad)} (its IK did not converge to finite coordinates): a numerical "
                                 "failure, not an input error")
        comp0 = ref.components()
        u_start = ref.values()
        monitor = None
        run_start = [0]      # the tracked iteration the current search run started from
        runs: list[dict] = []   # one entry per search run: λ, iterations, why it stopped (the report's path)
        path_stop = None
        if tracker is not None:
            tracker.record(0, f0, u_start)
            emit(f"validation: start mean RMS {tracker.history[-1]['mean_rms_mm']:.4f} mm over {len(val_list)} trials")

            def monitor(iteration: int, f: float) -> bool:
                h = tracker.record(iteration, f, ref.values())
                emit(f"validation: iteration {iteration} mean RMS {h['mean_rms_mm']:.4f} mm, "
                     f"{h['n_worse']} trial(s) worse")
                if not early_stopping:
                    return False
                # stop when the best admissible iterate is 5 iterations old — counted from the start
                # of the current search run at the earliest: a λ-path stage or the run after a trial
                # joined the fit gets its own 5 iterations (L-BFGS restarts without curvature memory)
                best = tracker.best()
                since = tracker.history[getattr(tracker, "round_start", 0)]["iteration"]
                ref_it = since if best is None else best["iteration"]
                return iteration - max(ref_it, run_start[0]) >= EARLY_STOPPING_PATIENCE
        if method == "pattern":
            prior = _prior_function(ref, u_start, regularization, f0) if regularization else None
            passes, history = pattern_search(ref, threshold / step, emit, tick, max_move=max_move or None,
                                             prior=prior, monitor=monitor)
            f_final = ref.value()  # without the prior, as for gradient
        else:
            passes = 0
            history = []
            f_origin = f0
            # with validation (and early stopping) λ is chosen by validation: a continuation path
            # λ, λ/10, λ/100, λ/1000, each stage started from the best admissible iterate so far,
            # ended as soon as a stage does not improve the validation RMS (docs/refine.md)
            path = [regularization]
            if tracker is not None and early_stopping and regularization > 0:
                path += [regularization / REGULARIZATION_PATH_FACTOR ** k
                         for k in range(1, REGULARIZATION_PATH_STEPS + 1)]
            stage_starts = []   # (first tracked iteration of the stage - 1, λ)
            for stage, lam in enumerate(path):
                stage_starts.append((tracker.history[-1]["iteration"] if tracker else 0, lam))
                best_in = tracker.best() if tracker is not None else None
                if stage:
                    if best_in is None:
                        path_stop = f"no admissible iterate to continue the path from at λ = {lam:.3g}"
                        emit(f"regularization path: {path_stop}; stopping")
                        break
                    ref.set_values(best_in["_u"])
                    ref.solve()
                    emit(f"regularization path: λ = {lam:.3g} from iteration {best_in['iteration']} "
                         f"(validation mean RMS {best_in['mean_rms_mm']:.4f} mm)")
                while True:
                    run_start[0] = tracker.history[-1]["iteration"] if tracker else 0
                    info: dict = {}
                    ev0 = ref.evaluations
                    history += gradient_search(ref, max_move or None, emit, tick, regularization=lam,
                                               max_displacement=max_displacement, monitor=monitor, origin=u_start,
                                               f_origin=f_origin, notes=notes, info=info,
                                               iteration0=run_start[0])
                    run = {"stage": stage, "lambda": lam, "fitted_trials": ref.n_trials,
                           "first_iteration": run_start[0] + 1, "iterations": info.get("iterations", 0),
                           "evaluations": ref.evaluations - ev0, "stop": info.get("stop")}
                    if tracker is not None:
                        b = tracker.best()
                        run.update(best_iteration=None if b is None else b["iteration"],
                                   best_mean_rms_mm=None if b is None else b["mean_rms_mm"],
                                   last_mean_rms_mm=tracker.history[-1]["mean_rms_mm"],
                                   last_n_worse=tracker.history[-1]["n_worse"])
                    runs.append(run)
                    emit(f"search run: λ = {lam:.3g}, {run['iterations']} iterations, stopped: {run['stop']}")
                    if tracker is None or len(added) >= max_added_trials or not tracker.history[-1]["n_worse"]:
                        break
                    f_origin += _move_worst_to_fit(ref, tracker, val_list, trial_list, z_before, u_start, added,
                                                   emit, objective, penalties, trim)
                if stage == 0:
                    continue
                best_out = tracker.best()
                if len(tracker.names) != len(best_in["rms_mm"]):  # a trial joined the fit: a new
                    continue                                       # validation set, nothing to compare
                if (best_out is None or best_out["mean_rms_mm"] >
                        best_in["mean_rms_mm"] * (1.0 - REGULARIZATION_PATH_RTOL)):
                    path_stop = (f"λ = {lam:.3g} did not improve the validation RMS by "
                                 f"{100 * REGULARIZATION_PATH_RTOL:g} %")
                    emit(f"regularization path: {path_stop}; stopping")
                    break
            else:
                path_stop = "the path ended" if len(path) > 1 else None
            if tracker is not None and early_stopping:
                best = tracker.best()
                last = tracker.history[-1]
                if best is not None and best is not last and (last["n_worse"] or best["mean_rms_mm"] < last["mean_rms_mm"]):
                    ref.set_values(best["_u"])
                    stopped_at = best["iteration"]
                    emit(f"early stopping: keeping iteration {stopped_at} (validation mean RMS "
                         f"{best['mean_rms_mm']:.4f} mm, no validation trial worse)")
            if tracker is not None:  # the λ of the stage the kept iterate comes from
                kept = stopped_at if stopped_at is not None else tracker.history[-1]["iteration"]
                lam_chosen = next((lam for it0, lam in reversed(stage_starts) if kept > it0), path[0])
                if len(path) > 1:
                    emit(f"regularization chosen by validation: λ = {lam_chosen:.3g}")
            z_kept = [t.Z.copy() for t in ref.terms]
            with np.errstate(over="ignore", invalid="ignore"):
                f_final = ref.solve()  # polish the IK at the best point and report it
            if not np.isfinite(f_final):  # the full IK diverged: keep the search's own solution
                for t, z in zip(ref.terms, z_kept):
                    t.Z = z
                f_final = ref.value()
                _numerical_note(notes, emit, "the final IK polish gave a non-finite objective; kept the "
                                "search's IK solution")
            history.append(f_final)
            if not np.isfinite(f_final) or f_final > f0:  # never return something worse than the start
                ref.set_values(u_start)
                f_final = ref.solve()
    finally:
        if bar is not None:
            bar.close()
    comp1 = ref.components()
    bad = [m for m in work.marker_names if not np.isfinite(work.marker(m).location).all()]
    if bad or not np.isfinite(f_final):
        raise NumericalError(f"refine: the search ended with non-finite "
                             f"{'marker locations (' + ', '.join(bad) + ')' if bad else 'objective'}: a numerical "
                             "failure, not an input error; no model was written")
    disp = {}
    for mname in markers:
        d = work.marker(mname).location - model.marker(mname).location
        disp[mname] = d
    joint_changes = {}
    for spec in joints:
        jn, which = joint_frame_path(work, spec)
        path = work.joint(jn).parent_frame if which == "parent" else work.joint(jn).child_frame
        f1, f0_ = work.frames[path], model.frames[path]
        joint_changes[f"{jn}/{which}"] = np.concatenate([f1.translation - f0_.translation,
                                                         f1.orientation - f0_.orientation])
    t_scored = time.perf_counter()
    after, z_after = score_trials(work, everything, start=z_before)
    timing["scoring_after_s"] = time.perf_counter() - t_scored
    timing["search_s"] = t_scored - t_start - timing["scoring_before_s"]
    roles = [FITTED if tr.name in added and role == VALIDATION else role for tr, role in zip(everything, roles)]
    checks = [TrialCheck(b.name, role, b.rms_mm, a.rms_mm, b.max_mm, a.max_mm, str(tr.setup) if tr.setup else None,
                         b.peak_mm, a.peak_mm) for b, a, role, tr in zip(before, after, roles, everything)]
    report = ValidationReport(checks, tracker.public_history() if tracker else [], stopped_at)
    for c in checks:
        if c.worse:
            msg = f"{c.role} trial {c.trial} got worse with the refined model: {c.worse_reason}"
            notes.append(msg)
            warnings.warn(msg, RefineWarning, stacklevel=2)
    if not report.validated:
        notes.append("not validated: no validation trials were given")
    return RefineResult(model=work, displacements=disp, objective_initial=f0, objective_final=f_final,
                        evaluations=ref.evaluations, seconds=time.perf_counter() - t_start, method=method,
                        history=history, log=logs, passes=passes, joint_changes=joint_changes, before=before,
                        after=after, warnings=notes, components_initial=comp0, components_final=comp1,
                        validation=report, settings={"max_move_m": max_move, "regularization": regularization,
                                                     "regularization_chosen": lam_chosen,
                                                     "max_displacement_m": max_displacement,
                                                     "early_stopping": bool(early_stopping),
                                                     "search_runs": runs, "regularization_path_stop": path_stop,
                                                     "timing": timing, "regularization_auto": auto_evidence,
                                                     "validation_stride": validation_stride},
                        solutions={"trials": [tr.name for tr in everything], "before": z_before, "after": z_after})
