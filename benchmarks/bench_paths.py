"""Muscle-tendon lengths and moment arms: osimlite against OpenSim 4.6 through its API, in one run.

Usage (from the repository root)::

    python benchmarks/bench_paths.py [--trial S01_PSF_T06] [--frames N] [--repeat 3]

The Price S01 manual model (gait2392-based, 92 Thelen2003Muscles, 23 coordinates, a 3.x file) and
one of its OpenSim 4.6 IK motions (S01_PSF_T06: 267 frames). osimlite: ``read_model`` once, then
(timed, best of ``--repeat``) the poses from the motion (``analyze.poses_from_motion``) and
``Model.path_lengths_and_moment_arms(Q)`` — every muscle's length and its moment arm about every
coordinate at every frame. OpenSim: the same model loaded and ``initSystem`` done once (not timed),
then (timed) for every frame each coordinate set with ``Coordinate.setValue(s, q, False)``,
``realizePosition``, and for every muscle ``GeometryPath.getLength(s)`` and
``GeometryPath.computeMomentArm(s, coordinate)`` for every coordinate — what MuscleAnalysis calls.
Prints both times, the ratio, and the largest differences (m).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from _common import HAVE_OPENSIM, S01

import osimlite
from osimlite.analyze import poses_from_motion
from osimlite.formats.storage import read_mot

MODEL = S01 / "models" / "S01_RRA_Model_newmass.osim"


def run_osimlite(model, df, repeat):
    best, cpu, out = float("inf"), float("inf"), None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        _, Q = poses_from_motion(model, df)
        out = model.path_lengths_and_moment_arms(Q)
        best = min(best, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return best, cpu, Q, out


def run_opensim(Q, n_paths):
    import opensim as osim
    osim.Logger.setLevelString("error")
    m = osim.Model(str(MODEL))
    s = m.initSystem()
    cs = m.getCoordinateSet()
    coords = [cs.get(i) for i in range(cs.getSize())]
    muscles = m.getMuscles()
    paths = [muscles.get(i).getGeometryPath() for i in range(muscles.getSize())]
    for c in coords:            # the oracle sets every coordinate (MuscleAnalysis's AnalyzeTool assembles)
        c.setLocked(s, False)
    L = np.empty((len(Q), len(paths)))
    MA = np.empty((len(Q), len(paths), len(coords)))
    t0, c0 = time.perf_counter(), time.process_time()
    for t, q in enumerate(Q):
        for c, v in zip(coords, q):
            c.setValue(s, float(v), False)
        m.realizePosition(s)
        for k, p in enumerate(paths):
            L[t, k] = p.getLength(s)
            for j, c in enumerate(coords):
                MA[t, k, j] = p.computeMomentArm(s, c)
    return time.perf_counter() - t0, time.process_time() - c0, L, MA


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trial", default="S01_PSF_T06")
    ap.add_argument("--frames", type=int, default=0, help="only the first N frames (0: all)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    motion = S01 / "reference" / "opensim-4.6" / "manual" / f"{args.trial}_ik.mot"
    model = osimlite.read_model(MODEL)
    df = read_mot(motion)
    if args.frames:
        df = df.iloc[:args.frames]
        df.attrs.update(read_mot(motion).attrs)
    model.path_lengths_and_moment_arms(model.default_coordinates())   # compile once (not timed)
    t_ours, c_ours, Q, (L, MA) = run_osimlite(model, df, args.repeat)
    n_m = sum(1 for p in model.paths if "Muscle" in p.kind)
    print(f"model {MODEL.name}: {n_m} muscles, {model.n_coordinates} coordinates; motion {motion.name}: {len(Q)} frames")
    print(f"osimlite: lengths + moment arms of {n_m} muscles x {model.n_coordinates} coordinates x {len(Q)} frames: "
          f"{t_ours * 1e3:.1f} ms wall, {c_ours * 1e3:.1f} ms CPU (best of {args.repeat}, poses from the motion "
          "included)")
    if not HAVE_OPENSIM:
        print("OpenSim not installed: no comparison")
        return 0
    t_os, c_os, L0, MA0 = run_opensim(Q, n_m)
    print(f"OpenSim 4.6 API (setValue + realizePosition, GeometryPath.getLength, computeMomentArm per coordinate): "
          f"{t_os:.2f} s wall, {c_os:.2f} s CPU")
    print(f"ratio: {t_os / t_ours:.0f}x wall, {c_os / c_ours:.0f}x CPU   max |dL| {np.abs(L - L0).max():.1e} m, "
          f"max |dMA| {np.abs(MA - MA0).max():.1e} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
