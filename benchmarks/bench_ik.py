"""IK speed, osimlite vs OpenSim 4.6, in one run:

* S01_PSF_T06 (its setup, 267 frames): OpenSim's InverseKinematicsTool vs osimlite's cold
  ``solve_ik`` (model and marker file already read; median of 5 each); then the whole tool run
  (``run_ik_setup``: read, solve, write) against ``InverseKinematicsTool.run()``, alternately, and
  the times of reading the .osim and the .trc and of writing the four outputs;
* all 15 S01 trials: OpenSim one after the other vs osimlite sequentially (``solve_ik`` per
  trial) and batched (``solve_ik_many``, one solve for the 15);
* each case of ``../shared/data/opensim-pipelines`` (median of 3 for OpenSim, 5 for osimlite);
* evaluations per frame, and the objective check: osimlite's J ≤ J of OpenSim's output (at the
  setup's accuracy, written by the runs above) + 1e-9 on every frame;
* the warm re-solve of the refinement after moving one marker 1 mm.

    python benchmarks/bench_ik.py [--quick]      (--quick: S01_PSF_T06 only)
"""
# ruff: noqa: I001
from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from _common import HAVE_OPENSIM, S01, SHARED  # first: puts this checkout on sys.path
import osimlite
from osimlite.formats.storage import read_mot
from osimlite.ik.problem import build_problem
from osimlite.ik.setup import read_ik_setup
from osimlite.ik.solver import BatchSolver
from osimlite.ik.tool import setup_tasks
from osimlite.model.model import ROTATIONAL


def median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


class Case:
    """One IK setup: the model, the markers and the tasks read once (imports and file reading
    are not timed)."""

    def __init__(self, setup_path: Path, name: str | None = None):
        self.setup_path = setup_path
        st = read_ik_setup(setup_path)
        self.name = name or st.name
        self.setup = st
        self.model = osimlite.read_model(st.resolve_path(st.model_file, "model_file"))
        self.trc = osimlite.read_trc(st.resolve_path(st.marker_file, "marker_file"))
        self.weights, self.tasks = setup_tasks(st)
        self.time_range = st.effective_time_range  # OpenSim's frames, also without <time_range>

    def trial(self) -> osimlite.IKTrial:
        return osimlite.IKTrial(self.trc, self.weights, self.tasks, self.time_range, name=self.name)

    def solve(self):
        return osimlite.solve_ik(self.model, self.trc, self.weights, self.tasks, self.time_range)

    def problem(self):
        return build_problem(self.model, self.trc, self.weights, self.tasks, self.time_range)

    def evaluations(self) -> tuple[float, float]:
        """Normal-equation and J-only evaluations per frame of one cold solve."""
        pr = self.problem()
        s = BatchSolver(pr)
        s.solve()
        return s.evaluations / pr.n_frames, s.cost_evaluations / pr.n_frames

    def opensim(self, out_dir: Path, repeat: int) -> tuple[float, Path]:
        """Median wall time of OpenSim's InverseKinematicsTool on the setup (run from its folder,
        as OpenSim resolves model_file against the working directory); the motion it wrote."""
        import opensim as osim
        mot = out_dir / f"{self.name}_opensim_ik.mot"
        cwd = os.getcwd()
        os.chdir(self.setup_path.parent)
        try:
            def run():
                tool = osim.InverseKinematicsTool(str(self.setup_path))
                tool.setResultsDir(str(out_dir))
                tool.setOutputMotionFileName(str(mot))
                tool.run()
            t = median_time(run, repeat)
        finally:
            os.chdir(cwd)
        return t, mot

    def excess_over(self, mot: Path, result) -> float:
        """max over frames of J(osimlite) − J(OpenSim's output)."""
        pr = self.problem()
        ref = read_mot(mot)
        Q = ref[self.model.coordinate_names].to_numpy(float).copy()
        rot = self.model.motion_types() == ROTATIONAL
        Q[:, rot] = np.deg2rad(Q[:, rot])
        J_os = BatchSolver(pr).objective(Q[:, pr.free], np.arange(len(Q)))
        return float((result.objective - J_os).max())


def tool_run(case: Case, out_dir: Path, repeat: int = 5) -> None:
    """What ``run_ik_setup`` costs against OpenSim's ``InverseKinematicsTool.run()``, both reading
    the same setup, model and marker file and writing their outputs, run alternately in this
    process (median of ``repeat`` each), each run writing into a new folder; and its stages
    (median of 9 each, wall and CPU time):
    reading the setup, the .osim and the marker file, the solve, writing the files the setup asks
    for and all four outputs."""
    from osimlite.formats.markers import read_markers
    from osimlite.formats.osim import read_model
    from osimlite.ik.result import solve_ik
    from osimlite.ik.tool import run_ik_setup, write_ik_outputs
    st = case.setup
    mpath, tpath = st.resolve_path(st.model_file, "model_file"), st.resolve_path(st.marker_file, "marker_file")
    res_dir = out_dir / "tool_run"
    res_dir.mkdir(exist_ok=True)
    fresh = iter(range(10 ** 6))

    def new_dir() -> Path:   # a new folder per call: a first run's files (replacing existing files costs more
        d = res_dir / f"new{next(fresh)}"   # on some file systems, e.g. ext4 mounted with discard: 'write 4 over')
        d.mkdir()
        return d

    def ours():    # each run into a new folder, as a user's first run (both tools alike, see theirs)
        d = new_dir()
        run_ik_setup(case.setup_path, output=d / "ik.mot", results_dir=d)
    ours()
    model, trc = read_model(mpath), read_markers(tpath)
    res = case.solve()
    stages = [("setup", lambda: read_ik_setup(case.setup_path)), (".osim", lambda: read_model(mpath)),
              (".trc", lambda: read_markers(tpath)),
              ("solve", lambda: solve_ik(model, trc, case.weights, case.tasks, st.time_range, st.accuracy, None,
                                         name=st.name)),
              ("write 3", lambda d=None: write_ik_outputs(res, (d := new_dir()) / "w.mot", d, "w", True, False)),
              ("write 4", lambda d=None: write_ik_outputs(res, (d := new_dir()) / "w.mot", d, "w", True, True)),
              ("write 4 over", lambda: write_ik_outputs(res, res_dir / "w.mot", res_dir, "w", True, True))]
    wall, cpu = {}, {}
    for name, fn in stages:
        w, c = [], []
        for _ in range(9):
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            w.append(time.perf_counter() - t0)
            c.append(time.process_time() - c0)
        wall[name], cpu[name] = statistics.median(w) * 1e3, statistics.median(c) * 1e3
    n_markers = len(trc.marker_names)
    print(f"  read .osim ({len(case.model.bodies)} bodies, {len(case.model.coordinates)} coordinates): "
          f"{wall['.osim']:.1f} ms; read .trc ({len(trc.times)} frames x {n_markers} markers): {wall['.trc']:.1f} ms "
          f"({wall['.trc'] * 300 / len(trc.times):.1f} ms per 300 frames); write the 4 outputs: {wall['write 4']:.1f} ms "
          f"({wall['write 4 over']:.1f} ms over existing files) (median of 9)")
    print("  run_ik_setup stages, ms wall (CPU), median of 9: " + ", ".join(
        f"{k} {wall[k]:.1f} ({cpu[k]:.1f})" for k, _ in stages))
    if not HAVE_OPENSIM:
        print(f"  run_ik_setup {median_time(ours, repeat) * 1e3:.1f} ms (median of {repeat})")
        return
    import opensim as osim
    cwd = os.getcwd()

    def theirs():
        d = new_dir()
        os.chdir(case.setup_path.parent)
        try:
            tool = osim.InverseKinematicsTool(str(case.setup_path))
            tool.setResultsDir(str(d))
            tool.setOutputMotionFileName(str(d / "os.mot"))
            tool.run()
        finally:
            os.chdir(cwd)
    theirs()
    t_us, t_os, c_us = [], [], []
    for _ in range(repeat):   # alternately, so that both see the same load
        c0 = time.process_time()
        t_us.append(median_time(ours, 1))
        c_us.append(time.process_time() - c0)
        t_os.append(median_time(theirs, 1))
    a, b = statistics.median(t_us), statistics.median(t_os)
    print(f"  run_ik_setup (read, solve, write) {a * 1e3:7.1f} ms ({statistics.median(c_us) * 1e3:.1f} ms CPU) vs "
          f"OpenSim InverseKinematicsTool.run() {b * 1e3:7.1f} ms (alternating, new folders, median of {repeat}): ratio "
          f"{b / a:.1f}x (goal >= 20x); load average {os.getloadavg()[0]:.1f}")


def warm_resolve(case: Case) -> None:
    """The refinement's pattern: from the solved trial, move one marker 1 mm, re-solve."""
    pr = case.problem()
    solver = BatchSolver(pr)
    Z_solved = solver.solve().copy()
    model, name = case.model, "R.Thigh.Lower.Ant"
    loc0 = model.marker_location(name)
    times = []
    for k in range(21):
        model.set_marker_location(name, loc0 + np.array([0.001 * (1 if k % 2 else -1), 0, 0]))
        t = time.perf_counter()
        solver.warm_resolve(Z_solved)
        times.append(time.perf_counter() - t)
    model.set_marker_location(name, loc0 + np.array([0.001, 0, 0]))
    Z_warm = solver.warm_resolve(Z_solved)
    Z_full = BatchSolver(pr).solve()
    model.set_marker_location(name, loc0)
    print(f"warm re-solve after moving {name} 1 mm ({pr.n_frames} frames): {np.median(times[1:]) * 1e3:.1f} ms "
          f"(median of {len(times) - 1}; the first call, which builds the cached Hessian, {times[0] * 1e3:.0f} ms); "
          f"max |Δq| vs a full solve {np.degrees(np.abs(Z_warm - Z_full).max()):.1e} deg")


def main(quick: bool = False) -> None:
    if HAVE_OPENSIM:
        import opensim as osim
        osim.Logger.setLevelString("Off")
    tmp = Path(tempfile.mkdtemp(prefix="bench_ik_"))
    t06 = Case(S01 / "ik_setup" / "S01_PSF_T06_IK_Settings.xml")
    t06.solve()  # warm the interpreter's caches (imports, lazily built tables), not the solver
    t_ours = median_time(t06.solve, 5)
    res = t06.solve()
    ev, cev = t06.evaluations()
    print(f"S01_PSF_T06: {len(res.times)} frames, {len(t06.model.coordinates)} coordinates, "
          f"{len(res.marker_names)} markers")
    print(f"  osimlite cold solve_ik  {t_ours * 1e3:8.1f} ms (median of 5); {ev:.2f} normal-equation "
          f"+ {cev:.2f} J-only evaluations per frame")
    if HAVE_OPENSIM:
        t_os, mot = t06.opensim(tmp, 5)
        print(f"  OpenSim 4.6 IK tool     {t_os * 1e3:8.1f} ms (median of 5)")
        print(f"  ratio OpenSim/osimlite  {t_os / t_ours:8.1f}x")
        print(f"  objective check: max_frame J(osimlite) - J(OpenSim) = {t06.excess_over(mot, res):.2e} "
              f"(must be <= 1e-9)")
    tool_run(t06, tmp)
    warm_resolve(t06)
    if quick:
        return

    cases = [Case(p) for p in sorted((S01 / "ik_setup").glob("*_IK_Settings.xml"))]
    frames = 0
    for c in cases:
        frames += len(c.solve().times)  # also warms each
    t_seq = median_time(lambda: [c.solve() for c in cases], 3)
    model = cases[0].model
    trials = [c.trial() for c in cases]
    osimlite.solve_ik_many(model, trials)
    t_many = median_time(lambda: osimlite.solve_ik_many(model, trials), 3)
    batched = osimlite.solve_ik_many(model, trials)
    print(f"\nS01, all {len(cases)} trials ({frames} frames):")
    print(f"  osimlite sequential     {t_seq * 1e3:8.1f} ms ({t_seq / len(cases) * 1e3:.1f} ms per trial; median of 3)")
    print(f"  osimlite solve_ik_many  {t_many * 1e3:8.1f} ms ({t_many / len(cases) * 1e3:.1f} ms per trial; median of 3)")
    if HAVE_OPENSIM:
        t_os = 0.0
        worst = -np.inf
        for c, r in zip(cases, batched):
            t, mot = c.opensim(tmp, 1)
            t_os += t
            worst = max(worst, c.excess_over(mot, r))
        print(f"  OpenSim 4.6 sequential  {t_os * 1e3:8.1f} ms ({t_os / len(cases) * 1e3:.1f} ms per trial; one run each)")
        print(f"  ratio OpenSim/osimlite  sequential {t_os / t_seq:.1f}x, batched {t_os / t_many:.1f}x per trial")
        print(f"  objective check (batched): max over trials and frames J(osimlite) - J(OpenSim) = {worst:.2e}")

    pipes = sorted((SHARED / "opensim-pipelines").glob("*/ik_setup.xml"))
    if pipes:
        print("\nopensim-pipelines (OpenSim median of 3, osimlite median of 5):")
    for p in pipes:
        c = Case(p, name=p.parent.name)
        r = c.solve()
        t_ours = median_time(c.solve, 5)
        ev, cev = c.evaluations()
        line = (f"  {c.name:16s} {len(r.times):4d} frames {len(c.model.coordinates):3d} coords "
                f"{len(r.marker_names):3d} markers: osimlite {t_ours * 1e3:7.1f} ms ({ev:.2f} + {cev:.2f} evals/frame)")
        if HAVE_OPENSIM:
            t_os, mot = c.opensim(tmp, 3)
            line += f", OpenSim {t_os * 1e3:7.1f} ms, ratio {t_os / t_ours:5.1f}x, check {c.excess_over(mot, r):.1e}"
        print(line)
    if not HAVE_OPENSIM:
        print("OpenSim not installed (pip install 'osimlite[oracle]'): no ratios")


if __name__ == "__main__":
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        main(quick="--quick" in sys.argv)
