"""osimlite's Scale tool against OpenSim 4.6's ScaleTool on the same setup, in one run.

In-process: ``osimlite.run_scale_setup`` vs ``opensim.ScaleTool(setup).run()`` (both read the
generic model, marker set and static trial and write every output), best of N. Fresh processes:
``python -m osimlite.scale SETUP`` vs ``python -c "import opensim; opensim.ScaleTool(SETUP).run()"``
(start-up included). Prints the times and the ratios.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

from _common import HAVE_OPENSIM, SHARED, best_of

CASE = SHARED / "opensim-scale" / "gait2392_subject01"


def copy_case(root: Path, tag: str) -> Path:
    d = root / tag
    shutil.copytree(CASE, d, ignore=shutil.ignore_patterns("reference"))
    s = d / "scale_setup.xml"
    s.write_text(s.read_text().replace("reference/opensim-4.6/", f"out_{tag}/"))
    return s


def main(repeat: int = 5) -> None:
    import osimlite
    root = Path(tempfile.mkdtemp())
    ours = copy_case(root, "osimlite")

    def run_ours():
        shutil.rmtree(ours.parent / "out_osimlite", ignore_errors=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            osimlite.run_scale_setup(ours)
    t_ours = best_of(run_ours, repeat)
    print(f"gait2392 subject01 ScaleTool setup (92 muscles, 39 markers)")
    print(f"  osimlite in-process: {t_ours * 1e3:8.1f} ms (best of {repeat})")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "osimlite.scale", str(ours), "-q"], check=True, capture_output=True,
                   cwd=str(Path(__file__).resolve().parents[1]))
    f_ours = time.perf_counter() - t0
    print(f"  osimlite fresh process: {f_ours:6.2f} s")
    if not HAVE_OPENSIM:
        print("  (opensim not installed: no ratio)")
        return
    import opensim as osim
    osim.Logger.setLevelString("Off")
    theirs = copy_case(root, "opensim")

    (theirs.parent / "out_opensim").mkdir(exist_ok=True)
    import os
    os.chdir(theirs.parent)   # OpenSim resolves the outputs against the working directory here

    def run_theirs():
        tool = osim.ScaleTool(str(theirs))
        tool.run()
    t_theirs = best_of(run_theirs, repeat)
    print(f"  OpenSim in-process:  {t_theirs * 1e3:8.1f} ms   ratio {t_theirs / t_ours:5.1f}x")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", f"import opensim as o; o.Logger.setLevelString('Off'); "
                    f"o.ScaleTool({str(theirs)!r}).run()"], check=True, capture_output=True, cwd=str(theirs.parent))
    f_theirs = time.perf_counter() - t0
    print(f"  OpenSim fresh process: {f_theirs:6.2f} s   ratio {f_theirs / f_ours:5.1f}x")


if __name__ == "__main__":
    main()
