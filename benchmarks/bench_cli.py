"""What a user waits for: ``python -m osimlite.ik SETUP`` against OpenSim 4.6's
InverseKinematicsTool, each in a fresh process (interpreter start, imports, reading the model
and the markers, the solve and writing the files all included), on the same setup file.

For every setup: the median wall time of 3 runs of each (after one untimed run that leaves the
bytecode caches as an installed package has them), the ratio, and the objective check on
the two motions written (max over frames of J(osimlite) − J(OpenSim), ``opensim-semantics.md``
§6.4; ≤ 0 means osimlite reached OpenSim's optimum or a better one on every frame).

    python benchmarks/bench_cli.py                 S01_PSF_T06 and the opensim-pipelines cases
    python benchmarks/bench_cli.py SETUP.xml ...   any IK setups, e.g. your lab's (each is run
                                                   from its own folder, as OpenSim resolves
                                                   model_file against the working directory)
"""
# ruff: noqa: I001
from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

from _common import HAVE_OPENSIM, REPO, S01, SHARED, fresh_wall  # first: puts this checkout on sys.path
from bench_ik import Case
import numpy as np
from osimlite.formats.storage import read_mot
from osimlite.ik.solver import BatchSolver
from osimlite.model.model import ROTATIONAL

OPENSIM_RUN = """
import sys
import opensim as osim
osim.Logger.setLevelString("Off")
tool = osim.InverseKinematicsTool(sys.argv[1])
tool.setResultsDir(sys.argv[2])
tool.setOutputMotionFileName(sys.argv[3])
sys.exit(0 if tool.run() else 1)
"""


wall = fresh_wall   # one fresh-process timer for every benchmark (benchmarks/_common.py)


def bench(setup: Path, out: Path) -> str:
    setup = setup.resolve()
    name = setup.parent.name if setup.name == "ik_setup.xml" else f"{setup.parent.name}_{setup.stem}"
    ours_mot, os_mot = out / f"{name}_osimlite.mot", out / f"{name}_opensim.mot"
    t_ours = wall([sys.executable, "-m", "osimlite.ik", str(setup), "--output", str(ours_mot),
                   "--results-dir", str(out / f"{name}_osimlite"), "-q"], setup.parent)
    line = f"{name:40s} osimlite {t_ours:6.2f} s"
    if HAVE_OPENSIM:
        t_os = wall([sys.executable, "-c", OPENSIM_RUN, str(setup), str(out / f"{name}_opensim"), str(os_mot)],
                    setup.parent)
        case = Case(setup, name=name)
        excess = float((objective_of(case, ours_mot) - objective_of(case, os_mot)).max())
        line += f", OpenSim {t_os:6.2f} s, ratio {t_os / t_ours:5.1f}x, J check {excess:+.1e}"
    return line


def objective_of(case: Case, mot: Path) -> np.ndarray:
    """J per frame (``opensim-semantics.md`` §6.4) of the motion in ``mot`` on the case's problem."""
    ref = read_mot(mot)
    Q = ref[case.model.coordinate_names].to_numpy(float).copy()
    rot = case.model.motion_types() == ROTATIONAL
    Q[:, rot] = np.deg2rad(Q[:, rot])
    pr = case.problem()
    return BatchSolver(pr).objective(Q[:, pr.free], np.arange(len(Q)))


def floor() -> str:
    """What every fresh ``python -m osimlite.ik`` pays before its first line of work: the
    interpreter, NumPy (one OpenBLAS thread, as the CLI starts it), and all of the tool's imports."""
    env = {"OPENBLAS_NUM_THREADS": "1"}
    codes = (("python", "pass"), ("+ numpy", "import numpy"),
             ("+ the tool's imports", ("import osimlite.ik.tool, osimlite.formats.osim, osimlite.formats.markers, "
                                       "osimlite.formats.storage, osimlite.ik.setup, osimlite.cli")))
    parts = [(name, wall([sys.executable, "-c", code], REPO, extra_env=env)) for name, code in codes]
    return "floor (fresh process, median of 3): " + ", ".join(f"{n} {t:.2f} s" for n, t in parts) + \
        f"; load average {os.getloadavg()[0]:.1f}"


def main(argv: list[str]) -> None:
    setups = [Path(a) for a in argv] or [S01 / "ik_setup" / "S01_PSF_T06_IK_Settings.xml",
                                         *sorted((SHARED / "opensim-pipelines").glob("*/ik_setup.xml"))]
    out = Path(tempfile.mkdtemp(prefix="bench_cli_"))
    print("fresh process per run (start-up, imports, reading, solve, writing), median of 3:")
    for s in setups:
        print(" ", bench(s, out), flush=True)
    print(" ", floor())
    if not HAVE_OPENSIM:
        print("OpenSim not installed (pip install 'osimlite[oracle]'): no ratios")


if __name__ == "__main__":
    main(sys.argv[1:])
