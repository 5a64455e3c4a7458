"""IK on S01 (trial S01_PSF_T06, its setup, 267 frames): OpenSim 4.6's InverseKinematicsTool,
osimlite's cold solve, the ratio, and a warm re-solve after moving one marker 1 mm.

    python benchmarks/bench_ik.py
"""
from __future__ import annotations

import os
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import osimlite
from osimlite.ik.solver import BatchSolver
from osimlite.ik.problem import build_problem
from osimlite.ik.tool import setup_tasks
from osimlite.ik.result import solve_ik
from osimlite.ik.setup import read_ik_setup
from _common import HAVE_OPENSIM, S01, best_of


def main() -> None:
    setup_path = S01 / "ik_setup" / "S01_PSF_T06_IK_Settings.xml"
    setup = read_ik_setup(setup_path)
    model = osimlite.read_model(setup.resolve_path(setup.model_file, "model_file"))
    trc = osimlite.read_trc(setup.resolve_path(setup.marker_file, "marker_file"))
    w, ct = setup_tasks(setup)
    solve_ik(model, trc, w, ct, setup.time_range)  # warm the caches of the interpreter, not of the solver
    t_cold = best_of(lambda: solve_ik(model, trc, w, ct, setup.time_range), 5)
    res = solve_ik(model, trc, w, ct, setup.time_range)
    print(f"osimlite IK cold solve: {len(res.times)} frames in {t_cold * 1e3:.1f} ms "
          f"(mean RMS {res.marker_error_rms.mean() * 1e3:.3f} mm)")
    pr = build_problem(model, trc, w, ct, setup.time_range)
    solver = BatchSolver(pr)
    Z_solved = solver.solve().copy()
    name = "R.Thigh.Lower.Ant"
    loc0 = model.marker_location(name)
    times = []
    for k in range(21):  # the refinement's pattern: from the solved trial, move one marker 1 mm, re-solve
        model.set_marker_location(name, loc0 + np.array([0.001 * (1 if k % 2 else -1), 0, 0]))
        t = time.perf_counter()
        solver.warm_resolve(Z_solved)
        times.append(time.perf_counter() - t)
    model.set_marker_location(name, loc0)
    # check the warm result against a full solve of the moved model
    model.set_marker_location(name, loc0 + np.array([0.001, 0, 0]))
    Z_warm = solver.warm_resolve(Z_solved)
    Z_full = BatchSolver(pr).solve()
    model.set_marker_location(name, loc0)
    print(f"osimlite IK warm re-solve after moving {name} 1 mm: {np.median(times[1:]) * 1e3:.1f} ms "
          f"(median of {len(times) - 1}; first call, which builds the cached Hessian, {times[0] * 1e3:.0f} ms; "
          f"max |Δq| vs a full solve {np.degrees(np.abs(Z_warm - Z_full).max()):.1e} deg)")
    if not HAVE_OPENSIM:
        print("OpenSim not installed (pip install 'osimlite[oracle]'): no ratio")
        return
    import opensim as osim
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(setup_path.parent)
        try:
            def run():
                tool = osim.InverseKinematicsTool(str(setup_path))
                tool.setResultsDir(tmp)
                tool.setOutputMotionFileName(str(Path(tmp) / "out.mot"))
                tool.run()
            t_os = best_of(run, 3)
        finally:
            os.chdir(cwd)
    print(f"OpenSim 4.6 InverseKinematicsTool: {t_os * 1e3:.0f} ms")
    print(f"ratio OpenSim/osimlite cold = {t_os / t_cold:.1f}x")


if __name__ == "__main__":
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        main()
