"""Marker-placement refinement (Price et al. 2019): move model markers in their body frames
(and optionally joint frames) to minimise IK tracking error over dynamic trials.

Two methods minimise the same bilevel objective (see :mod:`osimlite.refine_objective`):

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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .errors import ModelError, OsimliteError
from .ik import IKWarning, build_problem, setup_tasks, solve_ik
from .ik_setup import read_ik_setup
from .model import Model
from .refine_objective import Penalty, TrialTerm

AXES = "xyz"
JOINT_PARAMS = ("tx", "ty", "tz", "rx", "ry", "rz")


class RefineError(OsimliteError, ValueError):
    """The refinement cannot be set up (unknown markers or locks, bad time range, ...)."""


@dataclass
class Trial:
    """A trial for the refinement: marker data, weights and time range (from an IK setup)."""
    name: str
    markers: object                     # TRCData or path
    marker_weights: dict
    coordinate_tasks: list = field(default_factory=list)
    time_range: tuple | None = None
    setup: Path | None = None

    @classmethod
    def from_setup(cls, path, time_range=None) -> "Trial":
        st = read_ik_setup(path)
        w, ct = setup_tasks(st)
        trc = st.resolve_path(st.marker_file, "marker_file")
        if trc is None:
            raise RefineError(f"{path}: the IK setup names no marker_file")
        return cls(st.name or Path(path).stem, trc, w, ct, time_range or st.time_range, Path(path))


@dataclass
class Param:
    """One search variable: a marker location component or a joint-frame parameter."""
    kind: str            # "marker" or "joint"
    name: str            # marker name or "<joint>/<parent|child>"
    index: int           # axis 0..2 (marker), 0..5 (joint: tx ty tz rx ry rz)
    step: float          # pattern step (m or rad)
    label: str           # e.g. "R.ASIS x", "socket/child rz"
    locked: bool = False


@dataclass
class TrialStats:
    name: str
    rms_mm: float
    max_mm: float
    per_marker_mm: dict


@dataclass
class RefineResult:
    """What the refinement did. Lengths in metres unless a name says mm."""
    model: Model
    displacements: dict
    objective_initial: float
    objective_final: float
    evaluations: int
    seconds: float
    method: str
    history: list = field(default_factory=list)
    log: list = field(default_factory=list)
    passes: int = 0
    joint_changes: dict = field(default_factory=dict)
    before: list = field(default_factory=list)
    after: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    components_initial: dict = field(default_factory=dict)
    components_final: dict = field(default_factory=dict)

    def report(self) -> dict:
        """JSON-ready report: displacements in mm (body frames), objectives, stats per trial."""
        def stats(lst):
            return [{"trial": s.name, "rms_mm": s.rms_mm, "max_mm": s.max_mm, "per_marker_mm": s.per_marker_mm}
                    for s in lst]
        return {
            "method": self.method,
            "objective_initial": self.objective_initial,
            "objective_final": self.objective_final,
            "components_initial": self.components_initial,
            "components_final": self.components_final,
            "evaluations": self.evaluations,
            "passes": self.passes,
            "seconds": self.seconds,
            "displacements_mm": {k: [round(float(v) * 1000, 6) for v in d] for k, d in self.displacements.items()},
            "joint_changes": {k: [float(v) for v in d] for k, d in self.joint_changes.items()},
            "objective_history": [float(h) for h in self.history],
            "before": stats(self.before),
            "after": stats(self.after),
            "warnings": list(self.warnings),
        }

    def summary(self) -> str:
        """A human summary: objective, biggest moves, before/after RMS per trial."""
        lines = [f"refine ({self.method}): objective {self.objective_initial:.6g} -> {self.objective_final:.6g} "
                 f"in {self.evaluations} evaluations, {self.seconds:.2f} s"]
        moved = sorted(self.displacements.items(), key=lambda kv: -np.linalg.norm(kv[1]))
        if moved:
            top = ", ".join(f"{k} {np.linalg.norm(v) * 1000:.1f} mm" for k, v in moved[:5])
            lines.append(f"largest marker moves: {top}")
        for b, a in zip(self.before, self.after):
            change = 100.0 * (a.rms_mm - b.rms_mm) / b.rms_mm if b.rms_mm else 0.0
            lines.append(f"  {b.name}: RMS {b.rms_mm:.2f} -> {a.rms_mm:.2f} mm ({change:+.1f} %), "
                         f"max {b.max_mm:.1f} -> {a.max_mm:.1f} mm")
        return "\n".join(lines)


# ====================================================================== parameters
def _joint_frame_path(model: Model, spec: str) -> tuple[str, str]:
    joint, _, which = spec.partition("/")
    which = which or "child"
    j = model.joint(joint)
    path = j.parent_frame if which == "parent" else j.child_frame
    if path not in model.frames:
        raise RefineError(f"joint {joint!r}: its {which} frame {path} is a body, not an offset frame; it cannot be "
                          "placed")
    return joint, which


def build_params(model: Model, markers: Sequence[str], locked: Sequence[str] = (), joints: Sequence[str] = (),
                 step: float = 0.001, angle_step: float = 0.005) -> list[Param]:
    """Search variables in order: markers (x, y, z each), then joint frames (tx..rz).

    ``locked`` entries are "<marker> <axis>" (axis x/y/z) or "<joint>/<parent|child> <tx..rz>";
    unknown names raise :class:`RefineError` listing what exists."""
    known = set(model.marker_names)
    bad = [m for m in markers if m not in known]
    if bad:
        raise RefineError(f"markers not in model {model.name!r}: {', '.join(bad)}")
    lockset = set()
    for entry in locked:
        parts = entry.rsplit(" ", 1)
        if len(parts) != 2:
            raise RefineError(f"locked entry {entry!r}: expected '<marker> <x|y|z>' or '<joint>/<side> <tx..rz>'")
        name, ax = parts
        if name in known:
            if ax not in AXES:
                raise RefineError(f"locked entry {entry!r}: axis must be x, y or z, got {ax!r}")
        elif "/" in name or name in model.joint_names:
            try:
                _joint_frame_path(model, name if "/" in name else name + "/child")
            except ModelError as exc:
                raise RefineError(f"locked entry {entry!r}: {exc}") from None
            if ax not in JOINT_PARAMS:
                raise RefineError(f"locked entry {entry!r}: joint parameter must be one of {', '.join(JOINT_PARAMS)}")
            name = name if "/" in name else name + "/child"
        else:
            raise RefineError(f"locked entry {entry!r}: {name!r} is neither a marker nor a joint of the model")
        lockset.add(f"{name} {ax}")
    params = []
    for mname in markers:
        for a in range(3):
            label = f"{mname} {AXES[a]}"
            params.append(Param("marker", mname, a, step, label, label in lockset))
    for spec in joints:
        joint, which = _joint_frame_path(model, spec)
        key = f"{joint}/{which}"
        for k, pn in enumerate(JOINT_PARAMS):
            label = f"{key} {pn}"
            params.append(Param("joint", key, k, step if k < 3 else angle_step, label, label in lockset))
    return params


def _get(model: Model, p: Param) -> float:
    if p.kind == "marker":
        return float(model.marker(p.name).location[p.index])
    joint, which = p.name.split("/")
    f = model.frames[model.joint(joint).parent_frame if which == "parent" else model.joint(joint).child_frame]
    return float((f.translation if p.index < 3 else f.orientation)[p.index % 3])


def _set(model: Model, p: Param, value: float) -> None:
    if p.kind == "marker":
        loc = model.marker(p.name).location.copy()
        loc[p.index] = value
        model.set_marker_location(p.name, loc)
        return
    joint, which = p.name.split("/")
    f = model.frames[model.joint(joint).parent_frame if which == "parent" else model.joint(joint).child_frame]
    t, o = f.translation.copy(), f.orientation.copy()
    (t if p.index < 3 else o)[p.index % 3] = value
    model.set_joint_frame(joint, which, t, o)


# ====================================================================== the problem
class Refinement:
    """The bilevel objective over several trials, evaluated on a working copy of the model."""

    def __init__(self, model: Model, trials: Sequence[Trial], params: list[Param], objective: str,
                 penalties: Sequence[Penalty], trim=(3, 2)):
        self.model = model
        self.params = params
        self.terms: list[TrialTerm] = []
        for tr in trials:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", IKWarning)
                pr = build_problem(model, tr.markers, tr.marker_weights, tr.coordinate_tasks, tr.time_range)
            self.terms.append(TrialTerm(pr, objective, penalties, trim, name=tr.name))
        self.evaluations = 0

    def values(self) -> np.ndarray:
        return np.array([_get(self.model, p) for p in self.params])

    def set_values(self, u: np.ndarray) -> None:
        for p, v in zip(self.params, u):
            if _get(self.model, p) != v:
                _set(self.model, p, float(v))

    def solve(self, cold=False) -> float:
        """Full IK on every trial (warm unless cold); returns the objective."""
        for t in self.terms:
            t.solve(cold=cold)
        self.evaluations += 1
        return self.value()

    def value(self) -> float:
        return float(sum(t.evaluate().total for t in self.terms))

    def components(self) -> dict:
        vals = [t.evaluate() for t in self.terms]
        return {"objective": float(sum(v.total for v in vals)), "marker_cost": float(sum(v.marker_cost for v in vals)),
                "penalty_cost": float(sum(v.penalty_cost for v in vals)),
                "avg_rms_mm": float(np.mean([v.avg_rms_mm for v in vals]))}

    def residuals(self) -> np.ndarray:
        return np.concatenate([t.evaluate().residuals for t in self.terms])


# ====================================================================== methods
def _pattern(ref: Refinement, threshold_steps: float, log: Callable[[str], None], progress=None,
             max_passes: int = 50) -> tuple[int, list]:
    """The paper's coordinate-wise pattern search (see module docstring). Returns (passes, history)."""
    model = ref.model
    f_best = ref.value()  # the caller solved the start point (evaluation 1)
    Zbest = [t.Z.copy() for t in ref.terms]
    history = [f_best]
    t0 = time.perf_counter()
    it = [1]

    def line(p: Param | None, steps: int, f: float, c: dict | None = None):
        c = ref.components() if c is None else c
        log(f" Iter: {it[0]} Obj: {f:.10g} Marker cost: {c['marker_cost']:.10g} Tilt cost: {c['penalty_cost']:.10g} "
            f"Avg RMS: {c['avg_rms_mm']:.6g} Marker coordinate: {p.label if p else ''} Steps from IC (mm): {steps} "
            f"time: {time.perf_counter() - t0:.4f}")

    line(None, 0, f_best)
    origin = {p.label: _get(model, p) for p in ref.params}

    inert = {p.name for p in ref.params if p.kind == "marker"
             and all(p.name not in t.problem.marker_names for t in ref.terms)}

    def evaluate(p: Param, value: float) -> float:
        _set(model, p, value)
        ref.evaluations += 1
        it[0] += 1
        if p.kind == "marker" and p.name in inert:
            f = f_best  # the IK does not use this marker: its objective is unchanged, exactly
            for t, zb in zip(ref.terms, Zbest):
                t.Z = zb
        else:
            for t, zb in zip(ref.terms, Zbest):
                t.quick_solve(zb)
                t.Z = t.solver.Z
            comps = ref.components()
            f = comps["objective"]
        line(p, int(round((value - origin[p.label]) / p.step)), f, comps if p.name not in inert else None)
        if progress is not None:
            progress(1)
        return f

    passes = 0
    accepted = 0
    while passes < max_passes:
        passes += 1
        scores = {}
        log(f"--- pass {passes} ---")
        for p in ref.params:
            log(f"{p.label}:")
            if p.locked:
                log(f"Marker coordinate {p.label} is locked.")
                continue
            start = _get(model, p)
            best_val = start
            f = evaluate(p, start + p.step)
            if f == f_best:
                log(f"Marker coordinate {p.label} has no effect on IK.")
                _set(model, p, start)
                scores[p.label] = 1
                continue
            direction = 1
            k = 1
            if f >= f_best:
                direction = -1
                f = evaluate(p, start - p.step)
                if f >= f_best:
                    _set(model, p, start)
                    scores[p.label] = -1
                    log(f"{p.label} converged at 0 mm from IC. Min obj: {f_best:.10g}")
                    continue
            while f < f_best:
                f_best, best_val = f, start + direction * k * p.step
                Zbest = [t.Z.copy() for t in ref.terms]
                history.append(f_best)
                accepted += 1
                k += 1
                f = evaluate(p, start + direction * k * p.step)
            scores[p.label] = direction * k
            _set(model, p, best_val)
            for t, zb in zip(ref.terms, Zbest):
                t.Z = zb.copy()
            log(f"{p.label} converged at {int(round((best_val - origin[p.label]) / p.step))} mm from IC. "
                f"Min obj: {f_best:.10g}")
        worst = max((abs(v) for v in scores.values()), default=0)
        log(f"--- end of pass {passes}: max|convScore| = {worst}, f_min = {f_best:.10g} ---")
        if worst <= threshold_steps:
            break
    for t, zb in zip(ref.terms, Zbest):
        t.Z = zb
    return passes, history


def _gradient(ref: Refinement, max_displacement: float, log: Callable[[str], None], progress=None,
              max_iterations: int = 150, rtol: float = 5e-3, window: int = 10) -> list:
    """L-BFGS-B on the objective with exact gradients (one adjoint per frame, implicit
    differentiation through IK); bounds keep each variable within ``max_displacement`` of its
    start (joint orientations within the same number of "rad per 0.1 m" x 0.0873, i.e. 5°
    per 10 cm). Markers without an applied IK task are left out (they cannot move).

    Stops when the best objective improved by less than ``rtol`` (relative, 0.5 %) over the last
    ``window`` iterations, or after ``max_iterations``: the objective of these problems has
    long shallow valleys (markers sliding against compensating poses) where further
    iterations change the markers by fractions of a millimetre."""
    from scipy.optimize import minimize
    inuse = set()
    for t in ref.terms:
        inuse |= set(t.problem.marker_names)
    free = [i for i, p in enumerate(ref.params) if not p.locked and (p.kind == "joint" or p.name in inuse)]
    u_all = ref.values()
    if not free:
        ref.solve()
        return [ref.value()]
    u0 = u_all[free]
    width = np.array([max_displacement if ref.params[i].kind == "marker" or ref.params[i].index < 3
                      else 0.0873 * max_displacement / 0.1 for i in free])
    bounds = list(zip(-1000.0 * width, 1000.0 * width))
    marker_cols = [j for j, i in enumerate(free) if ref.params[i].kind == "marker"]
    joint_cols = [j for j, i in enumerate(free) if ref.params[i].kind == "joint"]
    mparams = [(ref.model.marker_index(ref.params[free[j]].name), ref.params[free[j]].index) for j in marker_cols]
    history = []
    best = {"f": np.inf, "u": u0.copy(), "Z": [t.Z.copy() for t in ref.terms]}

    def set_u(u):
        full = u_all.copy()
        full[free] = u
        ref.set_values(full)

    def solve_at(u):
        set_u(u)
        for t, zb in zip(ref.terms, best["Z"]):  # warm start from the best point: a wild trial
            t.Z = t.quick_solve(zb, "gauss-newton")  # step must not leave IK in a poor basin
        ref.evaluations += 1

    def fg(x):  # x in mm (and mrad): L-BFGS-B's first step has unit length in these units
        u = u0 + x / 1000.0
        solve_at(u)
        f, g = 0.0, np.zeros(len(u))
        for t in ref.terms:
            ft, gt = t.gradient(mparams)
            f += ft
            g[marker_cols] += gt
        if joint_cols:  # joint-frame parameters: central differences of F with warm re-solves
            Z0 = [t.Z.copy() for t in ref.terms]
            for j in joint_cols:
                h = 1e-6
                vals = []
                for sgn in (1, -1):
                    uu = u.copy()
                    uu[j] += sgn * h
                    set_u(uu)
                    vals.append(sum(t.evaluate(t.quick_solve(z, "gauss-newton")).total
                                    for t, z in zip(ref.terms, Z0)))
                g[j] = (vals[0] - vals[1]) / (2 * h)
            set_u(u)
            for t, z in zip(ref.terms, Z0):
                t.Z = z
        history.append(f)
        if f < best["f"]:
            best.update(f=f, u=u.copy(), Z=[t.Z.copy() for t in ref.terms])
        log(f" Eval: {ref.evaluations} Obj: {f:.10g} |grad|: {np.abs(g).max():.3g}")
        if progress is not None:
            progress(1)
        return f, g / 1000.0

    bests = []

    def stop_when_flat(intermediate_result=None):
        bests.append(best["f"])
        if len(bests) > window and bests[-window - 1] - bests[-1] <= rtol * abs(bests[-1]):
            raise StopIteration

    res = minimize(fg, np.zeros(len(u0)), jac=True, method="L-BFGS-B", bounds=bounds, callback=stop_when_flat,
                   options=dict(maxiter=max_iterations, ftol=1e-12, gtol=1e-10, maxcor=30))
    log(f"L-BFGS-B: {res.message} after {res.nit} iterations")
    set_u(best["u"])
    for t, z in zip(ref.terms, best["Z"]):
        t.Z = z
    return history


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
        from .formats.trc import TRCData, read_markers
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
            passes, history = _pattern(ref, threshold / step, emit, tick)
            f_final = history[-1]
        else:
            passes = 0
            history = _gradient(ref, max_displacement, emit, tick)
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
        jn, which = _joint_frame_path(work, spec)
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


if __name__ == "__main__":  # python -m osimlite.refine
    from osimlite.refine_cli import main
    raise SystemExit(main())
