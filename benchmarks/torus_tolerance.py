"""How far OpenSim's WrapTorus iteration stops from the exact closest circle point, and how much that
moves the path lengths — measured against OpenSim 4.6 itself.

Usage (from the repository root)::

    python benchmarks/torus_tolerance.py MODEL.osim [MODEL.osim ...] [--poses 20]

For each model (default pose + ``--poses`` random poses; for ``formats/paths/torus_edge_cases.osim``
also its θ grid) the lengths of every path with a WrapTorus are computed four ways and compared with
OpenSim's ``GeometryPath.getLength``:

* ``as-opensim``: osimlite (``model/wrap_torus.py``: OpenSim's lmdif followed step by step);
* ``exact-root``: the same, with each lmdif run continued from where OpenSim stops, at
  tolerances 1e-15 — the point OpenSim's iteration is heading for;
* ``scipy-lm``: SciPy's MINPACK (``scipy.optimize.least_squares(method='lm')``, default tolerances)
  from the same start u = 0;
* and, for the residual itself, |u_opensim − u_exact| (m along the segment) over every call.

The gap between ``exact-root`` (or ``scipy-lm``) and OpenSim is the tolerance OpenSim's own iteration
reaches; ``as-opensim`` shows that following the iteration removes it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from _common import REPO  # noqa: F401  (puts this checkout first on sys.path)

import osimlite
from osimlite.model import wrap_torus as wt
from tests.model.paths_oracle import opensim_paths, random_poses

_lmdif = wt.lmdif1
DU: list[float] = []


def _polished(fcn, x=0.0, **kw):
    """OpenSim's iteration, then the same iteration continued from where it stopped with
    tolerances at machine precision: the point it converges to."""
    u, info, nfev = _lmdif(fcn, x, **kw)
    v, _, _ = _lmdif(fcn, u, ftol=1e-15, xtol=1e-15)
    DU.append(abs(v - u))
    return v, info, nfev


def _scipy(fcn, x=0.0, **kw):
    from scipy.optimize import least_squares
    r = least_squares(lambda u: [fcn(float(u[0]))], [x], method="lm")
    return float(r.x[0]), 0, r.nfev


def lengths(m, Q, variant):
    wt.lmdif1 = {"as-opensim": _lmdif, "exact-root": _polished, "scipy-lm": _scipy}[variant]
    try:
        fresh = osimlite.read_model(m.path)
        return fresh.path_lengths(Q, errors="nan")
    finally:
        wt.lmdif1 = _lmdif


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="+", type=Path)
    ap.add_argument("--poses", type=int, default=20)
    a = ap.parse_args(argv)
    for f in a.models:
        m = osimlite.read_model(f)
        Q = random_poses(m, a.poses, seed=7)
        if f.name == "torus_edge_cases.osim":
            g = np.linspace(-1, 1, 81)
            Q = np.vstack([Q, np.c_[g, 0 * g], np.c_[g, 0 * g + 0.1]])
        tor = {n for n, w in m.wrap_objects.items() if w.kind == "WrapTorus"}
        cols = [j for j, p in enumerate(m.paths) if any(w.wrap_object in tor for w in p.wraps)]
        _, _, L0, _ = opensim_paths(f, Q, moment_arms=False)
        print(f"{f}  ({len(cols)} paths over a WrapTorus, {len(Q)} poses)")
        for v in ("as-opensim", "exact-root", "scipy-lm"):
            DU.clear()
            L = lengths(m, Q, v)
            d = np.abs(L[:, cols] - L0[:, cols])
            line = f"  {v:11s} worst |L - L_opensim| {np.nanmax(d):.2e} m, median {np.nanmedian(d):.1e} m"
            if v == "exact-root" and DU:
                line += (f"; |u_opensim - u_exact| worst {np.nanmax(DU):.2e} m, median {float(np.nanmedian(DU)):.1e} m "
                         f"over {len(DU)} lmdif calls")
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
