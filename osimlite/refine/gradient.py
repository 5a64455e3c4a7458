"""Gradient refinement: the same objective minimised with exact derivatives (implicit
differentiation through every frame's IK optimum)."""
from __future__ import annotations

from typing import Callable

import numpy as np
from .problem import Refinement


def gradient_search(ref: Refinement, max_displacement: float, log: Callable[[str], None], progress=None,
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


