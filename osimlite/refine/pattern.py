"""The paper's coordinate-wise pattern search (``refinement-algorithm.md`` §2): fixed steps
(1 mm, 0.005 rad), its no-effect rule and its convergence rule."""
from __future__ import annotations

import time

import numpy as np
from typing import Callable
from .problem import Param, Refinement, get_param, set_param



# ====================================================================== methods
def pattern_search(ref: Refinement, threshold_steps: float, log: Callable[[str], None], progress=None,
                   max_passes: int = 50, max_move: float | None = None, prior: Callable[[], float] | None = None,
                   monitor: Callable[[int, float], bool] | None = None) -> tuple[int, list]:
    """The paper's coordinate-wise pattern search (see module docstring). Returns (passes, history).

    Only when asked for (not in the paper): ``max_move`` (m) rejects a step that would move a
    marker farther than that from its start (Euclidean), as if it were worse; ``prior()`` is
    added to every objective value. ``monitor(pass, f_best)`` is called after every pass
    (validation tracking); returning True ends the search."""
    model = ref.model
    extra = prior if prior is not None else (lambda: 0.0)
    f_best = ref.value() + extra()  # the caller solved the start point (evaluation 1)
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
    origin = {p.label: get_param(model, p) for p in ref.params}

    inert = {p.name for p in ref.params if p.kind == "marker"
             and all(p.name not in t.problem.marker_names for t in ref.terms)}

    start_loc = {m.name: m.location.copy() for m in model.markers}

    def too_far(p: Param) -> bool:
        if max_move is None or p.kind != "marker":
            return False
        return float(np.linalg.norm(model.marker(p.name).location - start_loc[p.name])) > max_move + 1e-12

    def evaluate(p: Param, value: float) -> float:
        set_param(model, p, value)
        if too_far(p):
            log(f" {p.label}: a step to {int(round((value - origin[p.label]) / p.step))} mm would move the marker "
                f"more than max_move; treated as worse")
            return np.inf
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
            with np.errstate(over="ignore", invalid="ignore"):
                comps = ref.components()
                f = comps["objective"] + extra()
            if not np.isfinite(f):  # a diverged IK: the step is rejected (treated as worse)
                log(f" {p.label}: the IK at this step gave a non-finite objective; treated as worse")
                f = np.inf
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
            start = get_param(model, p)
            best_val = start
            f = evaluate(p, start + p.step)
            if f == f_best:
                log(f"Marker coordinate {p.label} has no effect on IK.")
                set_param(model, p, start)
                scores[p.label] = 1
                continue
            direction = 1
            k = 1
            if f >= f_best:
                direction = -1
                f = evaluate(p, start - p.step)
                if f >= f_best:
                    set_param(model, p, start)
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
            set_param(model, p, best_val)
            for t, zb in zip(ref.terms, Zbest):
                t.Z = zb.copy()
            log(f"{p.label} converged at {int(round((best_val - origin[p.label]) / p.step))} mm from IC. "
                f"Min obj: {f_best:.10g}")
        worst = max((abs(v) for v in scores.values()), default=0)
        log(f"--- end of pass {passes}: max|convScore| = {worst}, f_min = {f_best:.10g} ---")
        if monitor is not None and monitor(passes, f_best):
            log(f"stopped by validation after pass {passes}")
            break
        if worst <= threshold_steps:
            break
    for t, zb in zip(ref.terms, Zbest):
        t.Z = zb
    return passes, history


