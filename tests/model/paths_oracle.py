"""OpenSim 4.6's path lengths and moment arms (the oracle), in a subprocess."""
from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from tests.oracle_util import run_opensim

PATHS_SCRIPT = """
import numpy as np
Q = np.load({q!r})
model = osim.Model({model!r})
s = model.initSystem()
cs = model.getCoordinateSet()
coords = [cs.get(i) for i in range(cs.getSize())]
paths, names = [], []
for f in model.getComponentsList():   # depth first: <components> forces, then the ForceSet's
    for cls in (osim.PathActuator, osim.Ligament, osim.PathSpring):
        o = cls.safeDownCast(f)
        if o is not None:
            paths.append(o.getPath() if hasattr(o, 'getPath') else o.getGeometryPath())
            names.append(f.getName())
            break
want_ma = {moment_arms!r}
L = np.zeros((len(Q), len(paths)))
MA = np.zeros((len(Q), len(paths), len(coords))) if want_ma else None
active = []
for t, q in enumerate(Q):
    for c, v in zip(coords, q):
        locked = c.getLocked(s)
        if locked:
            c.setLocked(s, False)
        c.setValue(s, float(v), False)
        if locked:
            c.setLocked(s, True)
    model.realizePosition(s)
    for k, p in enumerate(paths):
        L[t, k] = p.getLength(s)
        if want_ma:
            for j, c in enumerate(coords):
                MA[t, k, j] = p.computeMomentArm(s, c)
np.save({out!r}, L)
if want_ma:
    np.save({out_ma!r}, MA)
print(json.dumps({{"names": names, "coords": [c.getName() for c in coords]}}))
"""


def opensim_paths(model_file, Q, moment_arms: bool = True, timeout: float = 900):
    """(names, coordinate names, L (T, n_paths), MA (T, n_paths, n_coords) or None) from OpenSim,
    for every PathActuator (muscles), Ligament and PathSpring in ``Model.getComponentsList`` order
    (forces in ``<components>``, then the ForceSet's): each pose set with ``Coordinate.setValue`` (no assembly; locked coordinates unlocked for the
    call and locked again), ``GeometryPath.getLength`` and ``computeMomentArm``."""
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        np.save(d / "q.npy", np.atleast_2d(np.asarray(Q, float)))
        res = run_opensim(PATHS_SCRIPT.format(q=str(d / "q.npy"), model=str(model_file), moment_arms=moment_arms,
                                              out=str(d / "L.npy"), out_ma=str(d / "MA.npy")), timeout=timeout)
        L = np.load(d / "L.npy")
        MA = np.load(d / "MA.npy") if moment_arms else None
    return res["names"], res["coords"], L, MA


WRAPS_SCRIPT = """
import numpy as np
Q = np.load({q!r})
model = osim.Model({model!r})
s = model.initSystem()
cs = model.getCoordinateSet()
coords = [cs.get(i) for i in range(cs.getSize())]
paths = []
for f in model.getComponentsList():
    for cls in (osim.PathActuator, osim.Ligament, osim.PathSpring):
        o = cls.safeDownCast(f)
        if o is not None:
            paths.append(o.getPath() if hasattr(o, 'getPath') else o.getGeometryPath())
            break
out = []
for q in Q:
    for c, v in zip(coords, q):
        if c.getLocked(s):
            c.setLocked(s, False)
        c.setValue(s, float(v), False)
    model.realizePosition(s)
    row = []
    for p in paths:
        names = []
        row.append(names)
        p = osim.GeometryPath.safeDownCast(p)
        if p is None:        # a FunctionBasedPath has no points
            continue
        cp = p.getCurrentPath(s)
        for k in range(cp.getSize()):
            w = osim.PathWrapPoint.safeDownCast(cp.get(k))
            if w is not None:
                names.append(w.getWrapObject().getName())
    out.append(row)
print(json.dumps(out))
"""


def opensim_wrap_points(model_file, Q, timeout: float = 900) -> list:
    """Per pose, per path (as :func:`opensim_paths`): the wrap objects of OpenSim's current path,
    one name per wrap point in path order (``GeometryPath.getCurrentPath``)."""
    with tempfile.TemporaryDirectory() as d:
        np.save(Path(d) / "q.npy", np.atleast_2d(np.asarray(Q, float)))
        return run_opensim(WRAPS_SCRIPT.format(q=str(Path(d) / "q.npy"), model=str(model_file)), timeout=timeout)


def osimlite_wrap_points(model, Q) -> list:
    """As :func:`opensim_wrap_points`, from osimlite's current paths."""
    ps = model._path_evaluator()
    Q = np.atleast_2d(np.asarray(Q, float))
    R, p = ps.kin.evaluate(Q)
    X, A, _ = ps._points(Q, R, p, derivs=False)
    Rg, pg = ps._ground_ext(R, p)
    wrapped = set(ps.wrapped)
    return [[[ps.wraps[j][it.wrap].wo.name for it in ps._current_path(j, t, X, A, Rg, pg) if it.wrap >= 0]
             if j in wrapped else [] for j in range(len(ps.paths))] for t in range(len(Q))]


def random_poses(model, n: int, seed: int = 0) -> np.ndarray:
    """(n + 1, n_coords): the default pose, then ``n`` uniform draws inside every coordinate's range
    (ranges wider than ±π are drawn in ±π)."""
    rng = np.random.default_rng(seed)
    lo = np.array([max(c.range[0], -np.pi) for c in model.coordinates])
    hi = np.array([min(c.range[1], np.pi) for c in model.coordinates])
    hi = np.maximum(hi, lo)
    Q = lo + (hi - lo) * rng.random((n, len(lo)))
    return np.vstack([model.default_coordinates(), Q])


if __name__ == "__main__":  # pragma: no cover - a manual check
    import sys
    import osimlite
    m = osimlite.read_model(sys.argv[1])
    Q = random_poses(m, int(sys.argv[2]) if len(sys.argv) > 2 else 3)
    names, coords, L, MA = opensim_paths(sys.argv[1], Q)
    assert names == m.path_names, (names[:5], m.path_names[:5])
    L2, MA2 = m.path_lengths_and_moment_arms(Q, errors="nan")
    dL = np.nanmax(np.abs(L2 - L), axis=0)
    dM = np.nanmax(np.abs(MA2 - MA), axis=(0, 2))
    for k, n in enumerate(names):
        print(f"{n:20s} dL {dL[k]:.2e} dMA {dM[k]:.2e}")
    print(json.dumps({"dL": float(np.nanmax(dL)), "dMA": float(np.nanmax(dM)),
                      "unsupported": int(np.isnan(L2[0]).sum())}))
