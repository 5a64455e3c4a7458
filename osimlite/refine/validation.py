"""Validation of a refinement: per-trial before/after scores of the fitted and the held-out
(validation) trials, the worse-trial flag, and the validation RMS tracked during the search.

A trial is *worse* when its mean IK marker RMS with the refined model exceeds the manual
model's (both scored by a full osimlite IK of the trial's time range). The tracked RMS is a
cheaper estimate — a warm re-solve on every ``stride``-th frame after each iteration (gradient)
or pass (pattern) — used for early stopping; the reported before/after values are full IK runs.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..ik.problem import IKWarning, build_problem, select_rows
from ..ik.solver import BatchSolver
from ..model.model import Model

FITTED, VALIDATION, EVALUATION = "fitted", "validation", "evaluation"
TRACK_TOLERANCE_MM = 0.005   # a tracked trial counts as worse above its start + this (warm re-solve noise)


class RefineWarning(UserWarning):
    """A refinement finished but made something worse (a validation or fitted trial)."""


PEAK_WORSE_MM = 5.0
"""A trial is also *worse* when its peak marker error grows by more than this (mm) ..."""
PEAK_WORSE_FRACTION = 0.20
"""... and by more than this fraction of the manual model's peak (both must hold: one marker
in one frame moving by a few mm is noise; 19 -> 33 mm is not)."""


@dataclass
class TrialCheck:
    """One trial's IK marker errors (mm) before and after refinement, named as in every tool:
    *RMS* the mean over frames of the per-frame marker RMS; *mean max error* the mean over
    frames of the per-frame largest marker error; *peak error* the largest marker error of any
    frame."""
    trial: str
    role: str                      # "fitted", "validation" or "evaluation"
    rms_before_mm: float
    rms_after_mm: float
    max_before_mm: float           # mean max error
    max_after_mm: float
    setup: str | None = None
    peak_before_mm: float = float("nan")
    peak_after_mm: float = float("nan")

    @property
    def change_percent(self) -> float:
        """RMS reduction in percent of the manual model's RMS (positive = better)."""
        return 100.0 * (self.rms_before_mm - self.rms_after_mm) / self.rms_before_mm if self.rms_before_mm else 0.0

    @property
    def peak_worse(self) -> bool:
        """The peak error grew by more than PEAK_WORSE_MM and PEAK_WORSE_FRACTION of its value."""
        d = self.peak_after_mm - self.peak_before_mm
        return bool(d > PEAK_WORSE_MM and d > PEAK_WORSE_FRACTION * self.peak_before_mm)

    @property
    def worse(self) -> bool:
        """RMS higher than with the manual model, or the peak error much higher (:attr:`peak_worse`)."""
        return self.rms_after_mm > self.rms_before_mm or self.peak_worse

    @property
    def worse_reason(self) -> str:
        """What made the trial worse ("" if it is not)."""
        parts = []
        if self.rms_after_mm > self.rms_before_mm:
            parts.append(f"RMS {self.rms_before_mm:.2f} -> {self.rms_after_mm:.2f} mm ({-self.change_percent:+.1f} %)")
        if self.peak_worse:
            parts.append(f"peak error {self.peak_before_mm:.1f} -> {self.peak_after_mm:.1f} mm (more than "
                         f"{PEAK_WORSE_MM:g} mm and {100 * PEAK_WORSE_FRACTION:g} % higher)")
        return "; ".join(parts)

    def as_dict(self) -> dict:
        return {"trial": self.trial, "role": self.role, "setup": self.setup,
                "rms_before_mm": self.rms_before_mm, "rms_after_mm": self.rms_after_mm,
                "max_before_mm": self.max_before_mm, "max_after_mm": self.max_after_mm,
                "peak_before_mm": self.peak_before_mm, "peak_after_mm": self.peak_after_mm,
                "rms_reduction_percent": self.change_percent, "worse": self.worse, "worse_reason": self.worse_reason}


def _stats(problem, solver, Z):
    from ..ik.result import _result
    from .problem import TrialStats
    res = _result(problem, solver, Z, 0.0)
    per = {n: float(res.marker_errors[:, i].mean() * 1000) for i, n in enumerate(res.marker_names)}
    return TrialStats("", float(res.marker_error_rms.mean() * 1000), float(res.marker_error_max.mean() * 1000), per,
                      float(res.marker_error_max.max() * 1000) if res.marker_error_max.size else float("nan"))


def score_trials(model: Model, trials: Sequence, start: Sequence | None = None):
    """Full IK of every trial on ``model`` (cold, or warm from ``start``, each trial's
    solution at a nearby model; all trials in one batched solve, :class:`TrialStack`):
    ([TrialStats], [Z]) with mean RMS / max / per-marker errors in mm, the numbers
    :func:`osimlite.solve_ik` gives."""
    from .batch import TrialStack
    problems = []
    for tr in trials:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IKWarning)
            problems.append(build_problem(model, tr.markers, tr.marker_weights, tr.coordinate_tasks, tr.time_range))
    stack = TrialStack(problems)
    sols = [np.array(z) for z in stack.solve(start)]
    stats = []
    for tr, pr, Z in zip(trials, problems, sols):
        st = _stats(pr, BatchSolver(pr), Z)
        st.name = tr.name
        stats.append(st)
    return stats, sols


class ValidationTracker:
    """The validation trials' IK kept warm on the working model during the search.

    ``record()`` re-solves every trial (chord-Newton from its last solution, on every
    ``stride``-th IK frame; all trials in one batched solve, :class:`~osimlite.refine.batch.TrialStack`,
    with a kept Newton inverse, :class:`~osimlite.refine.resolve.NewtonResolve`) and stores
    the mean RMS per trial (mm) with the current search vector, so that the search can be
    stopped early and rolled back to the best iterate."""

    def __init__(self, model: Model, trials: Sequence, stride: int = 8, start: Sequence | None = None):
        """``start``: each trial's full-frame IK solution at the current model (from
        :func:`score_trials`), subsampled here instead of a cold solve."""
        from .batch import TrialStack
        self.names = [t.name for t in trials]
        stride = max(1, int(stride))
        problems = []
        for tr in trials:
            rows = select_rows(tr.markers.times, tr.time_range)[::stride]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", IKWarning)
                problems.append(build_problem(model, tr.markers, tr.marker_weights, tr.coordinate_tasks, rows=rows))
        self.stack = TrialStack(problems)
        starts = [None if start is None or start[k] is None else np.asarray(start[k])[::stride]
                  for k in range(len(problems))]
        self.stack.solve(starts)
        self.initial = self._rms()
        self.history: list[dict] = []

    def _rms(self) -> np.ndarray:
        out = []
        for k, pr in enumerate(self.stack.problems):
            Q, _ = pr.expand(self.stack.Z(k))
            X = pr.model.kinematics.marker_positions(Q, pr.marker_index)
            e = X - pr.observed
            e2 = np.where(np.isfinite(e).all(axis=2), (e * e).sum(axis=2), 0.0)
            out.append(float(np.sqrt(e2.sum(axis=1) / max(1, len(pr.marker_names))).mean() * 1000.0))
        return np.array(out)

    def record(self, iteration: int, objective: float, u: np.ndarray | None = None) -> dict:
        """Re-solve at the model's current markers; returns and stores the entry."""
        ok = [True] * len(self.names)
        if self.history:  # the first entry is the start: nothing to re-solve
            # a diverged re-solve keeps the last finite solution (the trial is then scored as worse)
            from .gradient import SEARCH_XTOL   # the search's IK tolerance: tracking is an estimate
            ok = self.stack.warm_resolve(SEARCH_XTOL)
        rms = self._rms()
        for k in range(len(rms)):  # a non-finite score counts as worse than the start
            if not ok[k] or not np.isfinite(rms[k]):
                rms[k] = np.inf
        entry = {"iteration": int(iteration), "objective": float(objective),
                 "rms_mm": [float(v) for v in rms], "mean_rms_mm": float(rms.mean()) if rms.size else 0.0,
                 "n_worse": int((rms > self.initial + TRACK_TOLERANCE_MM).sum())}
        if u is not None:
            entry["_u"] = np.array(u, dtype=float)
        self.history.append(entry)
        return entry

    def remove(self, k: int) -> None:
        """Stop tracking trial ``k`` (it joined the fitted trials); earlier entries are
        closed off (a new round starts)."""
        del self.names[k]
        self.stack.remove(k)
        self.initial = np.delete(self.initial, k)
        self.round_start = len(self.history)
        h = dict(self.history[-1])
        rms = np.delete(np.array(h["rms_mm"]), k)
        h.update(rms_mm=[float(v) for v in rms], mean_rms_mm=float(rms.mean()) if rms.size else 0.0,
                 n_worse=int((rms > self.initial + TRACK_TOLERANCE_MM).sum()))
        self.history.append(h)

    def best(self) -> dict | None:
        """The tracked iterate with the lowest mean validation RMS among those with no
        validation trial worse than at the start (None if there is none)."""
        ok = [h for h in self.history[getattr(self, "round_start", 0):] if h["n_worse"] == 0]
        return min(ok, key=lambda h: h["mean_rms_mm"]) if ok else None

    def public_history(self) -> list[dict]:
        """The history without the search vectors; a non-finite tracked RMS (a diverged
        re-solve, counted as worse) is null in the report."""
        def clean(v):
            if isinstance(v, float) and not np.isfinite(v):
                return None
            if isinstance(v, list):
                return [clean(x) for x in v]
            return v
        return [{k: clean(v) for k, v in h.items() if not k.startswith("_")} for h in self.history]


@dataclass
class ValidationReport:
    """What the result says about generalisation (``RefineResult.validation``)."""
    trials: list = field(default_factory=list)        # TrialCheck, fitted then validation then evaluation
    history: list = field(default_factory=list)       # tracked validation RMS per iteration/pass
    stopped_early_at: int | None = None               # iteration/pass kept by early stopping

    @property
    def validated(self) -> bool:
        return any(t.role == VALIDATION for t in self.trials)

    @property
    def worse_trials(self) -> list[str]:
        return [t.trial for t in self.trials if t.worse]

    def by_role(self, role: str) -> list[TrialCheck]:
        return [t for t in self.trials if t.role == role]

    def as_dict(self) -> dict:
        def mean(role):
            v = [t.change_percent for t in self.by_role(role)]
            return float(np.mean(v)) if v else None
        return {
            "status": "validated" if self.validated else "not validated",
            "fitted": [t.as_dict() for t in self.by_role(FITTED)],
            "validation": [t.as_dict() for t in self.by_role(VALIDATION)],
            "evaluation": [t.as_dict() for t in self.by_role(EVALUATION)],
            "mean_rms_reduction_percent": {"fitted": mean(FITTED), "validation": mean(VALIDATION),
                                           "evaluation": mean(EVALUATION),
                                           "all": float(np.mean([t.change_percent for t in self.trials]))
                                           if self.trials else None},
            "worse_trials": self.worse_trials,
            "n_worse_trials": len(self.worse_trials),
            "history": self.history,
            "stopped_early_at": self.stopped_early_at,
        }
