"""The refinement problem: trials, searched parameters (marker and joint-frame offsets),
the result, and :class:`Refinement`, the bilevel objective over all trials."""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import ModelError, OsimliteError
from ..ik.problem import IKWarning, build_problem
from ..ik.tool import setup_tasks
from ..ik.setup import read_ik_setup
from ..model.model import Model
from .objective import Penalty, TrialTerm

AXES = "xyz"
JOINT_PARAMS = ("tx", "ty", "tz", "rx", "ry", "rz")


class RefineError(OsimliteError, ValueError):
    """The refinement cannot be set up (unknown markers or locks, bad time range, ...)."""


class NumericalWarning(UserWarning):
    """A numerical guard acted: a search step was rejected (non-finite or out of range) or the
    search stopped at its best finite point; the message says why."""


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
        if st.marker_rotation:   # the setup's lab-to-model rotation (osimlite <marker_rotation>)
            from ..formats.markers import read_markers
            trc = read_markers(trc, rotate=st.marker_rotation)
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
    """One trial's IK marker errors (mm): ``rms_mm`` the mean over frames of the per-frame RMS,
    ``max_mm`` the mean over frames of the per-frame largest error ("mean max error"),
    ``peak_mm`` the largest error of any frame ("peak error"); per marker: mean error."""
    name: str
    rms_mm: float
    max_mm: float
    per_marker_mm: dict
    peak_mm: float = float("nan")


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
    validation: object = None           # ValidationReport: per-trial before/after by role
    settings: dict = field(default_factory=dict)
    #: {"trials": names, "before": [Z], "after": [Z]}: the scoring IK's free coordinates per
    #: trial (fitted, validation, evaluation) with the input and the refined model
    solutions: dict | None = field(default=None, repr=False)

    @property
    def worse_trials(self) -> list[str]:
        """Trials (fitted, validation or evaluation) whose mean RMS got worse."""
        return list(self.validation.worse_trials) if self.validation is not None else \
            [b.name for b, a in zip(self.before, self.after) if a.rms_mm > b.rms_mm]

    def report(self) -> dict:
        """JSON-ready report: displacements in mm (body frames), objectives, stats per trial."""
        def stats(lst):
            return [{"trial": s.name, "rms_mm": s.rms_mm, "max_mm": s.max_mm, "peak_mm": s.peak_mm,
                     "per_marker_mm": s.per_marker_mm} for s in lst]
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
            "settings": dict(self.settings),
            "validation": self.validation.as_dict() if self.validation is not None else {"status": "not validated"},
            "worse_trials": self.worse_trials,
            "n_worse_trials": len(self.worse_trials),
            "largest_move_mm": max((float(np.linalg.norm(d)) * 1000 for d in self.displacements.values()),
                                   default=0.0),
        }

    def summary(self) -> str:
        """A human summary: objective, biggest moves, before/after RMS per trial."""
        lines = [f"refine ({self.method}): objective {self.objective_initial:.6g} -> {self.objective_final:.6g} "
                 f"in {self.evaluations} evaluations, {self.seconds:.2f} s"]
        moved = sorted(self.displacements.items(), key=lambda kv: -np.linalg.norm(kv[1]))
        if moved:
            top = ", ".join(f"{k} {np.linalg.norm(v) * 1000:.1f} mm" for k, v in moved[:5])
            lines.append(f"largest marker moves: {top}")
        checks = self.validation.trials if self.validation is not None else []
        if not checks:
            for b, a in zip(self.before, self.after):
                change = 100.0 * (a.rms_mm - b.rms_mm) / b.rms_mm if b.rms_mm else 0.0
                lines.append(f"  {b.name}: RMS {b.rms_mm:.2f} -> {a.rms_mm:.2f} mm ({change:+.1f} %), "
                             f"mean max error {b.max_mm:.1f} -> {a.max_mm:.1f} mm, peak error {b.peak_mm:.1f} -> "
                             f"{a.peak_mm:.1f} mm")
        for role in ("fitted", "validation", "evaluation"):
            group = [c for c in checks if c.role == role]
            if not group:
                continue
            lines.append(f"{role} trials (mean RMS reduction {np.mean([c.change_percent for c in group]):.1f} %):")
            for c in group:
                lines.append(f"  {c.trial}: RMS {c.rms_before_mm:.2f} -> {c.rms_after_mm:.2f} mm "
                             f"({-c.change_percent:+.1f} %), mean max error {c.max_before_mm:.1f} -> "
                             f"{c.max_after_mm:.1f} mm, peak error {c.peak_before_mm:.1f} -> {c.peak_after_mm:.1f} mm"
                             + ("  WORSE" if c.worse else ""))
        if self.validation is not None and not self.validation.validated:
            lines.append("not validated: no validation trials (give <validation_trials> or use --subject)")
        worse = self.worse_trials
        lines.append(f"{len(worse)} trial(s) worse than with the input model" + (f": {', '.join(worse)}" if worse else ""))
        return "\n".join(lines)


# ====================================================================== parameters
def joint_frame_path(model: Model, spec: str) -> tuple[str, str]:
    joint, _, which = spec.partition("/")
    which = which or "child"
    j = model.joint(joint)
    path = j.parent_frame if which == "parent" else j.child_frame
    if path not in model.frames:
        raise RefineError(f"joint {joint!r}: its {which} frame {path} is a body, not an offset frame; it cannot be "
                          "placed")
    return joint, which


def _with_close(names, known) -> list[str]:
    """``names`` each followed by its close match among ``known`` (difflib), if any."""
    import difflib
    out = []
    for n in names:
        close = difflib.get_close_matches(n, list(known), n=1)
        out.append(f"{n!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    return out


def _lock_label(model: Model, entry: str) -> str:
    name, ax = entry.rsplit(" ", 1)
    if name not in set(model.marker_names) and "/" not in name:
        name += "/child"
    return f"{name} {ax}"


def lock_errors(model: Model, locked: Sequence[str]) -> list[tuple[str, str]]:
    """(entry, message) for every ``locked`` entry that names nothing of ``model`` (with a close
    match for a misspelt marker or joint): all of them, not only the first."""
    known = set(model.marker_names)
    out = []
    for entry in locked:
        parts = entry.rsplit(" ", 1)
        if len(parts) != 2:
            out.append((entry, f"locked entry {entry!r}: expected '<marker> <x|y|z>' or '<joint>/<side> <tx..rz>', "
                               f"got {entry!r}"))
            continue
        name, ax = parts
        if name in known:
            if ax not in AXES:
                out.append((entry, f"locked entry {entry!r}: expected axis x, y or z, got {ax!r}"))
        elif "/" in name or name in model.joint_names:
            try:
                joint_frame_path(model, name if "/" in name else name + "/child")
            except ModelError as exc:
                out.append((entry, f"locked entry {entry!r}: {exc}"))
                continue
            if ax not in JOINT_PARAMS:
                out.append((entry, f"locked entry {entry!r}: expected a joint parameter {', '.join(JOINT_PARAMS)}, "
                                   f"got {ax!r}"))
        else:
            out.append((entry, f"locked entry {entry!r}: expected a marker or a joint of the model, got "
                               f"{_with_close([name], known | set(model.joint_names))[0]}"))
    return out


def build_params(model: Model, markers: Sequence[str], locked: Sequence[str] = (), joints: Sequence[str] = (),
                 step: float = 0.001, angle_step: float = 0.005) -> list[Param]:
    """Search variables in order: markers (x, y, z each), then joint frames (tx..rz).

    ``locked`` entries are "<marker> <axis>" (axis x/y/z) or "<joint>/<parent|child> <tx..rz>";
    unknown names raise :class:`RefineError` listing what exists."""
    known = set(model.marker_names)
    bad = [m for m in markers if m not in known]
    if bad:
        raise RefineError(f"markers not in model {model.name!r}: {', '.join(_with_close(bad, known))}")
    problems = lock_errors(model, locked)
    if problems:
        raise RefineError("; ".join(msg for _, msg in problems))
    lockset = {_lock_label(model, e) for e in locked}
    params = []
    for mname in markers:
        for a in range(3):
            label = f"{mname} {AXES[a]}"
            params.append(Param("marker", mname, a, step, label, label in lockset))
    for spec in joints:
        joint, which = joint_frame_path(model, spec)
        key = f"{joint}/{which}"
        for k, pn in enumerate(JOINT_PARAMS):
            label = f"{key} {pn}"
            params.append(Param("joint", key, k, step if k < 3 else angle_step, label, label in lockset))
    return params


def get_param(model: Model, p: Param) -> float:
    if p.kind == "marker":
        return float(model.marker(p.name).location[p.index])
    joint, which = p.name.split("/")
    f = model.frames[model.joint(joint).parent_frame if which == "parent" else model.joint(joint).child_frame]
    return float((f.translation if p.index < 3 else f.orientation)[p.index % 3])


def set_param(model: Model, p: Param, value: float) -> None:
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
                 penalties: Sequence[Penalty], trim=(3, 2), stack: bool = True):
        """``stack``: trials of one model share one stacked term (:meth:`TrialTerm.stacked`)
        when their IK can be stacked (``refine.batch.stackable``); else one term per trial."""
        from .batch import stackable
        self.model = model
        self.params = params
        self.terms: list[TrialTerm] = []
        problems = []
        for tr in trials:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", IKWarning)
                problems.append(build_problem(model, tr.markers, tr.marker_weights, tr.coordinate_tasks,
                                              tr.time_range))
        if stack and stackable(problems):
            self.terms.append(TrialTerm.stacked(problems, objective, penalties, trim, [tr.name for tr in trials]))
        else:
            for tr, pr in zip(trials, problems):
                self.terms.append(TrialTerm(pr, objective, penalties, trim, name=tr.name))
        self.evaluations = 0

    @property
    def n_trials(self) -> int:
        """The number of fitted trials (a stacked term holds several)."""
        return sum(t.n_trials for t in self.terms)

    def add_term(self, term: TrialTerm) -> None:
        """Add a fitted trial's term (solved): restacked with the others into one term when
        they can all be stacked (same objective settings), else appended."""
        from .batch import stackable
        problems = [p for t in self.terms for p in t.trial_problems] + term.trial_problems
        if (self.terms and all(t._spec == term._spec and len(t.trial_problems) == t.n_trials for t in self.terms)
                and stackable(problems)):
            Zs = [z for t in self.terms for z in t.split()] + term.split()
            names = [n for t in self.terms for n in t.trial_names] + term.trial_names
            objective, penalties, trim = term._spec
            new = TrialTerm.stacked(problems, objective, penalties, trim, names)
            new.Z = np.vstack(Zs)
            new.solver.Z = new.Z
            self.terms = [new]
        else:
            self.terms.append(term)

    def set_trial_solutions(self, Zs: Sequence[np.ndarray]) -> None:
        """Each term's IK solution from the trials' own (in trial order) — without solving."""
        k = 0
        for t in self.terms:
            t.Z = np.vstack(Zs[k:k + t.n_trials]) if t.n_trials > 1 else np.asarray(Zs[k])
            k += t.n_trials

    def values(self) -> np.ndarray:
        return np.array([get_param(self.model, p) for p in self.params])

    def set_values(self, u: np.ndarray) -> None:
        """Set every parameter; a marker whose x, y or z changed is moved once (one kinematics
        update per marker, not per axis)."""
        moved: dict[str, np.ndarray] = {}
        for p, v in zip(self.params, u):
            if p.kind == "marker":
                loc = moved.get(p.name)
                if loc is None:
                    loc = self.model.marker(p.name).location
                if loc[p.index] != v:
                    if p.name not in moved:
                        loc = moved[p.name] = loc.copy()
                    loc[p.index] = float(v)
            elif get_param(self.model, p) != v:
                set_param(self.model, p, float(v))
        for name, loc in moved.items():
            self.model.set_marker_location(name, loc)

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
                "avg_rms_mm": float(sum(v.avg_rms_mm * t.n_trials for v, t in zip(vals, self.terms)) / self.n_trials)}

    def residuals(self) -> np.ndarray:
        return np.concatenate([t.evaluate().residuals for t in self.terms])


