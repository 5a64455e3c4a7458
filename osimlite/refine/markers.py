"""Marker-placement refinement (Price et al. 2019): move model markers in their body frames
(and optionally joint frames) to minimise IK tracking error over dynamic trials.

Two methods minimise the same bilevel objective (see :mod:`osimlite.refine.objective`):

* ``pattern`` — the paper's coordinate-wise search with fixed steps (1 mm, 0.005 rad), its
  no-effect rule and its convergence rule (``refinement-algorithm.md`` §2);
* ``gradient`` — a bounded trust-region least-squares (``scipy.optimize.least_squares``)
  on the residuals with exact derivatives by implicit differentiation through every
  frame's IK optimum.

Entry point for labs: ``python -m osimlite.refine setup.xml`` (see ``docs/refine.md``).
"""
from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..ik.problem import IKWarning
from ..ik.result import solve_ik
from ..model.model import Model
from .objective import Penalty
from .gradient import gradient_search
from .pattern import pattern_search
from .problem import (RefineError, RefineResult, Refinement, Trial, TrialStats, build_params,
                      joint_frame_path)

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


def refine_markers(model: Model, trials, markers: Sequence[str] | None = None,
                   locked: Sequence[str] = ("Sternum x", "Sternum y", "Sternum z"),
                   objective: str = "toolbox", tilt_weight: float = 10.0, method: str = "gradient",
                   threshold: float = 0.005, step: float = 0.001, angle_step: float = 0.005,
                   joints: Sequence[str] = (), penalties: Sequence[Penalty] | None = None,
                   tilt_coordinate: str = "pelvis_tilt", max_displacement: float = 0.1,
                   evaluation_trials=(), trim: tuple[int, int] = (3, 2), log: Callable[[str], None] | None = None,
                   progress: bool = False) -> RefineResult:
    """Refine marker locations (and optionally joint frames) of ``model`` on ``trials``.

    ``trials``: IK setup paths (or :class:`Trial`). ``markers``: names to refine in search
    order (default: every model marker with an applied IK task in some trial). ``locked``:
    "<marker> <axis>" entries that stay fixed. ``objective``: "toolbox" (Σ(1000·TSE)² over
    frames 3…N−3 + k·mean(tilt°²)) or "least_squares". ``tilt_weight``: k (0 disables the
    tilt penalty; ``penalties`` adds or replaces general coordinate penalties).
    ``method``: "gradient" or "pattern"; ``threshold``: the pattern search's convergence
    threshold (m, compared with each coordinate's step count × ``step``).
    ``max_displacement``: bound (m) on how far the gradient method may move a marker axis.
    ``evaluation_trials``: more IK setups scored before and after (RMS, max, per marker).
    The input model is not modified: ``result.model`` is a refined copy.
    """
    t_start = time.perf_counter()
    if method not in ("gradient", "pattern"):
        raise RefineError(f"method must be 'gradient' or 'pattern', got {method!r}")
    if objective not in ("toolbox", "least_squares"):
        raise RefineError(f"objective must be 'toolbox' or 'least_squares', got {objective!r}")
    trial_list = _as_trials(trials)
    if not trial_list:
        raise RefineError("no trials given")
    eval_list = _as_trials(evaluation_trials) if evaluation_trials else []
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
    for tr in trial_list:
        from ..formats.markers import read_markers
        from ..formats.trc import TRCData
        data = tr.markers if isinstance(tr.markers, TRCData) else read_markers(tr.markers)
        tr.markers = data
        if tr.time_range is not None:
            t0, t1 = tr.time_range
            if t1 < data.times[0] or t0 > data.times[-1] or t1 < t0:
                raise RefineError(f"trial {tr.name}: time range {t0:g}..{t1:g} s lies outside the data "
                                  f"({data.times[0]:g}..{data.times[-1]:g} s)")
    for n in notes:
        warnings.warn(n, IKWarning, stacklevel=2)
    logs: list[str] = []

    def emit(s: str):
        logs.append(s)
        if log is not None:
            log(s)

    bar = None
    if progress and sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(desc=f"refine ({method})", unit="eval", file=sys.stderr)
    tick = (lambda n: bar.update(n)) if bar is not None else None
    try:
        ref = Refinement(work, trial_list, params, objective, penalties, trim)
        f0 = ref.solve(cold=True)
        comp0 = ref.components()
        u_start = ref.values()
        if method == "pattern":
            passes, history = pattern_search(ref, threshold / step, emit, tick)
            f_final = history[-1]
        else:
            passes = 0
            history = gradient_search(ref, max_displacement, emit, tick)
            f_final = ref.solve()  # polish the IK at the best point and report it
            history.append(f_final)
            if f_final > f0:  # never return something worse than the start
                ref.set_values(u_start)
                f_final = ref.solve()
    finally:
        if bar is not None:
            bar.close()
    comp1 = ref.components()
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
    before = evaluate_trials(model, trial_list + eval_list)
    after = evaluate_trials(work, trial_list + eval_list)
    return RefineResult(model=work, displacements=disp, objective_initial=f0, objective_final=f_final,
                        evaluations=ref.evaluations, seconds=time.perf_counter() - t_start, method=method,
                        history=history, log=logs, passes=passes, joint_changes=joint_changes, before=before,
                        after=after, warnings=notes, components_initial=comp0, components_final=comp1)


