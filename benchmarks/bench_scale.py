"""osimlite's Scale tool against OpenSim 4.6's ScaleTool on the same setup, in one run.

In-process: ``osimlite.run_scale_setup`` vs ``opensim.ScaleTool(setup).run()`` (both read the
generic model, marker set and static trial and write every output), best of N. Fresh processes:
``python -m osimlite.scale SETUP`` vs ``python -c "import opensim; opensim.ScaleTool(SETUP).run()"``
(start-up included; median of 3 after one untimed run, bytecode cached as after ``pip install``).
Prints the times, the ratios, where osimlite's time goes, and the floors under it: what starting
Python with NumPy and lxml costs, and what OpenSim's static pose costs to reproduce (its L-BFGS
needs one forward-kinematics-and-Jacobian evaluation after another; their number and the best
time of one).
"""
from __future__ import annotations

import os
import shutil
import sys
import tempfile
import warnings
from pathlib import Path

from _common import HAVE_OPENSIM, REPO, SHARED, best_of, fresh_wall

CASE = SHARED / "opensim-scale" / "gait2392_subject01"


def copy_case(root: Path, tag: str) -> Path:
    d = root / tag
    shutil.copytree(CASE, d, ignore=shutil.ignore_patterns("reference"))
    s = d / "scale_setup.xml"
    s.write_text(s.read_text().replace("reference/opensim-4.6/", f"out_{tag}/"))
    return s


def one_evaluation(result) -> float:
    """Best time (s) of the forward kinematics and Jacobian of the static pose's markers at one
    pose, as each step of the replayed L-BFGS evaluates them."""
    import numpy as np
    model = result.scaled.model if result.scaled is not None else result.model
    kin = model.kinematics
    q = model.default_coordinates()[None]
    idx = np.arange(len(model.markers))
    return best_of(lambda: [kin.marker_positions_and_jacobian(q, idx) for _ in range(20)], 15) / 20


def main(repeat: int = 5) -> None:
    import osimlite
    root = Path(tempfile.mkdtemp())
    ours = copy_case(root, "osimlite")
    box = {}

    def run_ours():
        shutil.rmtree(ours.parent / "out_osimlite", ignore_errors=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            box["r"] = osimlite.run_scale_setup(ours)
    t_ours = best_of(run_ours, repeat)
    res = box["r"]
    print("gait2392 subject01 ScaleTool setup (92 muscles, 39 markers)")
    print(f"  osimlite in-process: {t_ours * 1e3:8.1f} ms (best of {repeat}): "
          + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in res.timings.items()) + " (last run)")
    f_ours = fresh_wall([sys.executable, "-m", "osimlite.scale", str(ours), "-q"], REPO)
    print(f"  osimlite fresh process: {f_ours:6.2f} s")
    f_py = fresh_wall([sys.executable, "-c", "import numpy, lxml.etree"], REPO)
    ev = res.placement.emulation.evaluations if res.placement is not None and res.placement.emulation else 0
    t_ev = one_evaluation(res)
    print(f"  floors: python + numpy + lxml start {f_py:5.2f} s; OpenSim's static pose replayed: {ev} sequential "
          f"evaluations x {t_ev * 1e6:.0f} us = {ev * t_ev * 1e3:.0f} ms")
    if not HAVE_OPENSIM:
        print("  (opensim not installed: no ratio)")
        return
    import opensim as osim
    osim.Logger.setLevelString("Off")
    theirs = copy_case(root, "opensim")
    (theirs.parent / "out_opensim").mkdir(exist_ok=True)
    here = os.getcwd()
    os.chdir(theirs.parent)   # OpenSim resolves the outputs against the working directory here

    def run_theirs():
        tool = osim.ScaleTool(str(theirs))
        tool.run()
    try:
        t_theirs = best_of(run_theirs, repeat)
    finally:
        os.chdir(here)
    print(f"  OpenSim in-process:  {t_theirs * 1e3:8.1f} ms   ratio {t_theirs / t_ours:5.1f}x (goal 20x: "
          f"{t_theirs / 20 * 1e3:.0f} ms)")
    f_theirs = fresh_wall([sys.executable, "-c", f"import opensim as o; o.Logger.setLevelString('Off'); "
                           f"o.ScaleTool({str(theirs)!r}).run()"], theirs.parent)
    print(f"  OpenSim fresh process: {f_theirs:6.2f} s   ratio {f_theirs / f_ours:5.1f}x (goal 5x: "
          f"{f_theirs / 5:.2f} s)")


if __name__ == "__main__":
    main()
