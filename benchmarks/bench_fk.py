"""Marker positions for the 267 frames of S01_PSF_T06's time range on the S01 manual model:
osimlite vs OpenSim (set the state, getLocationInGround for every marker and frame).

    python benchmarks/bench_fk.py
"""
# ruff: noqa: I001
from __future__ import annotations

import warnings

import numpy as np

from _common import HAVE_OPENSIM, S01, best_of  # first: puts this checkout on sys.path
import osimlite
from osimlite.formats.storage import read_mot
from osimlite.model.model import ROTATIONAL


def main() -> None:
    model_path = S01 / "models" / "S01_RRA_Model_newmass.osim"
    model = osimlite.read_model(model_path)
    mot = read_mot(S01 / "reference" / "opensim-4.6" / "manual" / "S01_PSF_T06_ik.mot")
    Q = mot[model.coordinate_names].to_numpy(float).copy()
    rot = model.motion_types() == ROTATIONAL
    Q[:, rot] = np.deg2rad(Q[:, rot])
    T = len(Q)
    model.marker_positions(Q)
    t_ours = best_of(lambda: model.marker_positions(Q), 20)
    print(f"osimlite FK: {T} frames x {len(model.markers)} markers in {t_ours * 1e3:.3f} ms")
    if not HAVE_OPENSIM:
        print("OpenSim not installed (pip install 'osimlite[oracle]'): no ratio")
        return
    import opensim as osim
    m = osim.Model(str(model_path))
    s = m.initSystem()
    cs = m.getCoordinateSet()
    coords = [cs.get(i) for i in range(cs.getSize())]
    markers = [m.getMarkerSet().get(i) for i in range(m.getMarkerSet().getSize())]

    def opensim_fk():
        out = np.empty((T, len(markers), 3))
        for k in range(T):
            for c, v in zip(coords, Q[k]):
                c.setValue(s, float(v), False)
            m.realizePosition(s)
            for j, mk in enumerate(markers):
                p = mk.getLocationInGround(s)
                out[k, j] = (p.get(0), p.get(1), p.get(2))
        return out

    ref = opensim_fk()
    t_os = best_of(opensim_fk, 3)
    err = np.abs(ref - model.marker_positions(Q)).max()
    print(f"OpenSim FK : {T} frames x {len(markers)} markers in {t_os * 1e3:.1f} ms")
    print(f"ratio OpenSim/osimlite = {t_os / t_ours:.0f}x (max difference {err:.1e} m)")


if __name__ == "__main__":
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        main()
