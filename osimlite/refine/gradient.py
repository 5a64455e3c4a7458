"""Gradient refinement: the same objective minimised with exact derivatives (implicit
differentiation through every frame's IK optimum), with the two safeguards that keep a
one-trial fit from chasing that trial's soft-tissue artefact (see ``docs/refine.md``):

* a prior on the marker displacements, ``regularization`` λ: the objective becomes
  J(u) + λ·(J(u₀)/K)·Σᵢ‖dᵢ‖²/(n·(10 mm)²) over K fitted trials — λ = 1 means that moving
  every searched marker by 10 mm costs as much as an average trial's starting objective,
  whatever the trial's length or error level (J scales as frames × error⁴, so an absolute λ
  would not transfer between subjects); the prior does not grow with the number of trials
  (it describes the markers, not the data);
* a per-marker Euclidean bound ``max_move`` (m) on ‖dᵢ‖, enforced exactly by a radial
  reparametrisation dᵢ = R·tanh(‖vᵢ‖/R)·vᵢ/‖vᵢ‖ (≈ vᵢ for small moves).
"""
from __future__ import annotations

import warnings
from typing import Callable

import numpy as np

from ..errors import NumericalError
from .problem import NumericalWarning, Refinement

PRIOR_SCALE_MM = 10.0
#: The numerical guards (docs/refine.md, "Numerical guards"): a search vector further than
#: SEARCH_CAP_FACTOR·R from the origin (tanh = 1 to double precision long before) or, without a
#: bound, than SEARCH_CAP_MM, is rejected as a step; so is any step whose displacement, IK
#: solution, objective or gradient is not finite. After MAX_REJECTED_STEPS rejected steps in a
#: row the search stops at its best finite point.
SEARCH_CAP_FACTOR = 50.0
SEARCH_CAP_MM = 1.0e6
MAX_REJECTED_STEPS = 8
#: the IK re-solves' step tolerance (rad / m) during the search (the solver's is 1e-7; the result is
#: polished and scored with it): S01/S02 give the same refined models with 10 % fewer IK iterations
SEARCH_XTOL = 1e-6


class _Diverged(Exception):
    """Raised inside the L-BFGS-B callback chain to stop at the best finite point."""


def gradient_search(ref: Refinement, max_move: float | None, log: Callable[[str], None], progress=None,
                    max_iterations: int = 150, rtol: float = 5e-3, window: int = 10,
                    regularization: float = 0.0, max_displacement: float | None = None,
                    monitor: Callable[[int, float], bool] | None = None, origin: np.ndarray | None = None,
                    f_origin: float | None = None, iteration0: int = 0, notes: list | None = None,
                    info: dict | None = None) -> list:
    """L-BFGS on the objective with exact gradients (one adjoint per frame, implicit
    differentiation through IK). ``max_move``: bound (m) on each marker's Euclidean
    displacement (None = unbounded); ``max_displacement``: an optional box bound (m) per axis
    (joint orientations within 5° per 10 cm; joint-frame parameters get 0.1 m and 5° when it
    is None). ``regularization``: λ of the displacement prior
    (module docstring). ``monitor(iteration, objective)`` is called after every iteration at
    the best point so far (validation tracking); returning True stops the search.
    Markers without an applied IK task are left out (they cannot move). ``origin`` (all
    parameters, default: the current values) is where the prior and bounds are centred and
    ``f_origin`` the objective there (default: the objective at the start of this search):
    a search continued after adding a trial keeps the first search's prior.

    Stops when the best objective improved by less than ``rtol`` (relative, 0.5 %) over the last
    ``window`` iterations, or after ``max_iterations``: the objective of these problems has
    long shallow valleys (markers sliding against compensating poses) where further
    iterations change the markers by fractions of a millimetre.

    Numerical guards: a step whose search vector is out of range (module constants) or whose
    displacement, IK solution, objective or gradient is not finite is rejected — L-BFGS-B sees
    a large finite objective there and shrinks its step — with a :class:`NumericalWarning`
    saying why (also appended to ``notes``); after ``MAX_REJECTED_STEPS`` rejections in a row
    the search stops at its best finite point. A non-finite objective at the start raises
    :class:`NumericalError`.

    ``info`` (a dict, filled in): ``iterations`` and ``stop`` — why the search ended:
    ``"validation"`` (``monitor`` said so), ``"flat"`` (the objective criterion above),
    ``"numerical"`` (the guards) or ``"L-BFGS-B: <message>"``."""
    from scipy.optimize import minimize
    inuse = set()
    for t in ref.terms:
        inuse |= set(t.problem.marker_names)
    free = [i for i, p in enumerate(ref.params) if not p.locked and (p.kind == "joint" or p.name in inuse)]
    u_all = ref.values()
    if not free:
        ref.solve()
        return [ref.value()]
    u0 = (u_all if origin is None else np.asarray(origin, float))[free]
    x_start = (u_all[free] - u0) * 1000.0
    # the optional per-axis box; joint-frame parameters always have one (0.1 m and 5° unless
    # max_displacement says otherwise): the prior and max_move concern markers only
    joint_box = 0.1 if max_displacement is None else max_displacement
    bounds = []
    for i in free:
        p = ref.params[i]
        if p.kind == "marker":
            w = max_displacement
        else:
            w = joint_box if p.index < 3 else 0.0873 * joint_box / 0.1
        bounds.append((None, None) if w is None else (-1000.0 * w, 1000.0 * w))
    if all(b == (None, None) for b in bounds):
        bounds = None
    marker_cols = [j for j, i in enumerate(free) if ref.params[i].kind == "marker"]
    joint_cols = [j for j, i in enumerate(free) if ref.params[i].kind == "joint"]
    mparams = [(ref.model.marker_index(ref.params[free[j]].name), ref.params[free[j]].index) for j in marker_cols]
    groups: dict[str, list[int]] = {}
    for j in marker_cols:
        groups.setdefault(ref.params[free[j]].name, []).append(j)
    groups_idx = [np.array(g) for g in groups.values()]
    n_markers = max(1, len(groups_idx))
    radius = None if max_move is None else 1000.0 * float(max_move)
    f_start = [f_origin]
    history = []
    best = {"f": np.inf, "u": u_all[free].copy(), "Z": [t.Z.copy() for t in ref.terms]}

    def squash(x):
        """Search vector x (mm) → displacement d (mm) and the per-marker radial factors."""
        d = x.copy()
        if radius is None:
            return d, None
        fac = []
        for g in groups_idx:
            rho = float(np.linalg.norm(x[g]))
            if rho < 1e-12:
                fac.append((1.0, 0.0, rho))
                continue
            th = np.tanh(rho / radius)
            s = radius * th / rho
            ds = (radius * (1 - th * th) / radius * rho - radius * th) / (rho * rho)  # d s / d rho
            d[g] = s * x[g]
            fac.append((s, ds, rho))
        return d, fac

    def unsquash_grad(x, gd, fac):
        if fac is None:
            return gd
        gx = gd.copy()
        for g, (s, ds, rho) in zip(groups_idx, fac):
            if rho < 1e-12:
                continue
            gx[g] = s * gd[g] + (ds / rho) * x[g] * float(x[g] @ gd[g])
        return gx

    def set_u(u):
        full = u_all.copy()
        full[free] = u
        ref.set_values(full)

    def solve_at(u):
        set_u(u)
        for t, zb in zip(ref.terms, best["Z"]):  # warm start from the best point: a wild trial
            t.Z = t.newton_solve(zb, SEARCH_XTOL)  # step must not leave IK in a poor basin
        ref.evaluations += 1

    def prior(d):
        """λ·J₀·Σ‖dᵢ‖²/(n·(10 mm)²) and its gradient in d (mm)."""
        if not regularization or not marker_cols:
            return 0.0, 0.0
        c = regularization * f_start[0] / ref.n_trials / (n_markers * PRIOR_SCALE_MM ** 2)
        dm = np.zeros_like(d)
        dm[marker_cols] = d[marker_cols]
        return c * float(dm @ dm), 2.0 * c * dm

    guard = {"rejected": 0, "total": 0, "gx": None, "reasons": []}

    def say(msg: str, stacklevel: int) -> None:
        """A numerical guard's message: in the log, as a NumericalWarning and in ``notes``."""
        log(msg)
        warnings.warn(msg, NumericalWarning, stacklevel=stacklevel + 1)
        if notes is not None:
            notes.append(msg)

    def out_of_range(x) -> str | None:
        if not np.isfinite(x).all():
            return "the step is not finite"
        if radius is not None and groups_idx:
            rho = max(float(np.linalg.norm(x[g])) for g in groups_idx)
            if rho > SEARCH_CAP_FACTOR * radius:
                return (f"the search vector ran {rho:.3g} mm out, past {SEARCH_CAP_FACTOR:g}× the "
                        f"{radius:g} mm bound (a marker pushed against its bound)")
        if np.abs(x).max(initial=0.0) > SEARCH_CAP_MM:
            return f"the step is {np.abs(x).max():.3g} mm long"
        return None

    def reject(why: str, x):
        """A step L-BFGS-B must not take: a large finite objective (it shrinks the step) with
        the gradient of the best point; stop after MAX_REJECTED_STEPS in a row."""
        guard["rejected"] += 1
        guard["total"] += 1
        if why not in guard["reasons"]:
            guard["reasons"].append(why)
            msg = (f"refine (gradient): step rejected: {why}; the search shrinks its step and keeps the best "
                   f"finite point")
            say(msg, 3)
        if best["f"] == np.inf:
            raise NumericalError(f"refine (gradient): the objective at the start is not finite ({why}): "
                                 "a numerical failure, not an input error")
        if guard["rejected"] >= MAX_REJECTED_STEPS:
            raise _Diverged(why)
        fb = best["f"]
        gx = guard["gx"] if guard["gx"] is not None else np.zeros_like(x)
        return fb + 10.0 * abs(fb) + 1.0, gx.copy()

    def fg(x):  # x in mm (and mrad): L-BFGS's first step has unit length in these units
        why = out_of_range(x)
        if why is not None:
            return reject(why, x)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            d, fac = squash(x)
        if not np.isfinite(d).all():
            return reject("the displacement is not finite", x)
        u = u0 + d / 1000.0
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                solve_at(u)
                if not all(np.isfinite(t.Z).all() for t in ref.terms):
                    return reject("the IK solution at the step is not finite", x)
                f, g = 0.0, np.zeros(len(u))
                for t in ref.terms:
                    ft, gt = t.gradient(mparams)
                    f += ft
                    g[marker_cols] += gt
        except (np.linalg.LinAlgError, FloatingPointError, ValueError) as exc:
            return reject(f"the IK or its gradient failed at the step ({exc})", x)
        if not (np.isfinite(f) and np.isfinite(g).all()):
            return reject("the objective or its gradient is not finite at the step", x)
        if f_start[0] is None:
            f_start[0] = f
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
        gd = g / 1000.0
        pf, pg = prior(d)
        f_total = f + pf
        gd = gd + pg
        with np.errstate(over="ignore", invalid="ignore"):
            gx = unsquash_grad(x, gd, fac)
        if not (np.isfinite(f_total) and np.isfinite(gx).all()):
            return reject("the gradient in the search variables overflows (a squashed marker far past its bound)", x)
        guard["rejected"] = 0
        history.append(f_total)
        if f_total < best["f"]:
            best.update(f=f_total, u=u.copy(), Z=[t.Z.copy() for t in ref.terms], x=x.copy())
            guard["gx"] = gx.copy()
        elif guard["gx"] is None:
            guard["gx"] = gx.copy()
        log(f" Eval: {ref.evaluations} Obj: {f_total:.10g} (prior {pf:.6g}) |grad|: {np.abs(g).max():.3g}")
        if progress is not None:
            progress(1)
        return f_total, gx

    bests = []

    info = {} if info is None else info
    info.update(iterations=0, stop=None)

    def stop_when_flat(intermediate_result=None):
        bests.append(best["f"])
        info["iterations"] = len(bests)
        if monitor is not None:
            set_u(best["u"])
            if monitor(iteration0 + len(bests), best["f"]):
                log(f"stopped by validation after {len(bests)} iterations")
                info["stop"] = "validation"
                raise StopIteration
        if len(bests) > window and bests[-window - 1] - bests[-1] <= rtol * abs(bests[-1]):
            info["stop"] = "flat"
            log(f"stopped: the objective improved by less than {100 * rtol:g} % over {window} iterations")
            raise StopIteration

    if radius is not None:  # the search vector whose squashed image is the current displacement
        for g in groups_idx:
            rho = float(np.linalg.norm(x_start[g]))
            if rho > 0:
                x_start[g] *= radius * np.arctanh(min(rho / radius, 1 - 1e-9)) / rho
    try:
        res = minimize(fg, x_start, jac=True, method="L-BFGS-B", bounds=bounds, callback=stop_when_flat,
                       options=dict(maxiter=max_iterations, ftol=1e-12, gtol=1e-10, maxcor=30))
        log(f"L-BFGS-B: {res.message} after {res.nit} iterations")
        if info["stop"] is None:
            info["stop"] = f"L-BFGS-B: {res.message}"
        if guard["rejected"]:   # it gave up on a line search that met only rejected steps
            msg = (f"refine (gradient): stopped at the best finite point (objective {best['f']:.10g}): the "
                   f"last {guard['rejected']} step(s) were rejected ({guard['reasons'][-1]}) and L-BFGS-B "
                   f"ended ({res.message})")
            say(msg, 2)
        if guard["rejected"]:
            info["stop"] = "numerical"
    except _Diverged as exc:
        info["stop"] = "numerical"
        msg = (f"refine (gradient): stopped at the best finite point after {guard['rejected']} rejected "
               f"steps in a row ({exc}); keeping it (objective {best['f']:.10g})")
        say(msg, 2)
    if guard["total"]:
        log(f"numerical guard: {guard['total']} step(s) rejected")
    set_u(best["u"])
    for t, z in zip(ref.terms, best["Z"]):
        t.Z = z
    return history
