"""IK from any start time (issue 24, item 2): short windows starting every 0.1 s of a trial.

Each window (5 frames) is solved as its own trial, from its own first frame, as a lab would solve
a window cut anywhere. Criterion: on every frame of every window the objective is at most OpenSim's
+ 1e-9 relative (J_ours ≤ J_OpenSim·(1 + 1e-9) + 1e-15):

* fast (default run): against OpenSim's stored solution of the whole trial (shared references) on
  S01_PSF_T06, arm26 and the gait2392 subject01 walk — a window that fell into another basin than
  OpenSim's whole-trial run shows up there;
* ``slow`` + ``oracle`` (run with ``OSIMLITE_SLOW=1``): against OpenSim 4.6 solving the same windows (its InverseKinematicsTool per
  window, each from the default pose, at the setup's accuracy; the model's forces removed, which
  IK does not use), on every trial named by the issue: the Price S01/S02 trials (manual models),
  every opensim-pipelines case, the gait2392 subject01 walk, arm26 and LaPrè A01's strides.
  Windows where osimlite is lower than OpenSim by more than 0.1 % on some frame are counted and
  printed: there a lower basin than OpenSim's exists.
"""
from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

import osimlite
from osimlite.formats.markers import read_markers
from osimlite.formats.osim import read_model
from osimlite.formats.storage import read_mot
from osimlite.ik.problem import build_problem
from osimlite.ik.setup import read_ik_setup
from osimlite.ik.solver import BatchSolver
from osimlite.ik.tool import setup_tasks
from osimlite.model.model import ROTATIONAL
from tests.conftest import SHARED, oracle, requires_shared
from tests.oracle_util import run_opensim

STEP = 0.1      # s between window starts
FRAMES = 5      # frames per window
REL = 1e-9      # J_ours <= J_OpenSim * (1 + REL) + 1e-15


class Trial:
    """A setup read once: model, markers, tasks, the frames of its time range."""

    def __init__(self, setup: Path, model: Path | None = None):
        self.setup_path = setup
        self.setup = st = read_ik_setup(setup)
        self.model_path = model or st.resolve_path(st.model_file, "model_file")
        self.model = read_model(self.model_path)
        self.trc = read_markers(st.resolve_path(st.marker_file, "marker_file"))
        self.weights, self.tasks = setup_tasks(st)
        self.coord_data = None
        if any(t.value_type == "from_file" for t in self.tasks):
            self.coord_data = read_mot(st.resolve_path(st.coordinate_file, "coordinate_file"))
        t0, t1 = st.time_range if st.time_range is not None else (self.trc.times[0], self.trc.times[-1])
        t = self.trc.times
        self.times = t[(t >= t0 - 1e-9) & (t <= t1 + 1e-9)]

    def windows(self) -> list[tuple[float, float]]:
        """(start, end) s of windows of FRAMES frames starting every STEP s (frame times)."""
        t = self.times
        out, k = [], 0
        while k + FRAMES <= len(t):
            out.append((float(t[k]), float(t[k + FRAMES - 1])))
            nxt = np.searchsorted(t, t[k] + STEP - 1e-9)
            k = max(int(nxt), k + 1)
        return out

    def solve(self, windows):
        trials = [osimlite.IKTrial(self.trc, self.weights, self.tasks, w, self.coord_data, name=f"w{i}")
                  for i, w in enumerate(windows)]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return osimlite.solve_ik_many(self.model, trials)

    def objective(self, window, Q: np.ndarray) -> np.ndarray:
        """J per frame of the window's problem at full coordinates Q (rad / m)."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pr = build_problem(self.model, self.trc, self.weights, self.tasks, window, self.coord_data)
        return BatchSolver(pr).objective(Q[:, pr.free], np.arange(len(Q)))


def _mot_coordinates(model, path: Path) -> tuple[np.ndarray, np.ndarray]:
    ref = read_mot(path)
    Q = ref[model.coordinate_names].to_numpy(float).copy()
    rot = model.motion_types() == ROTATIONAL
    Q[:, rot] = np.deg2rad(Q[:, rot])
    return ref["time"].to_numpy(float), Q


def _check(trial: Trial, windows, results, reference) -> tuple[int, int]:
    """Assert J_ours <= J_ref per frame of every window; ``reference(i, times)`` gives OpenSim's
    coordinates at those times. Returns (windows checked, windows where ours is lower by > 1e-3 on
    some frame: another, lower basin than OpenSim's)."""
    lower = 0
    for i, (w, res) in enumerate(zip(windows, results)):
        Q_os = reference(i, res.times)
        J_os = trial.objective(w, Q_os)
        J = res.objective
        bad = J > J_os * (1 + REL) + 1e-15
        assert not bad.any(), (f"{trial.setup_path.name} window {w}: J above OpenSim's at t = "
                               f"{res.times[bad]} by {(J - J_os)[bad] / J_os[bad]} (relative)")
        lower += bool((J < J_os * (1 - 1e-3)).any())
    return len(windows), lower


FAST = [("price2019/S01/ik_setup/S01_PSF_T06_IK_Settings.xml", None,
         "price2019/S01/reference/opensim-4.6/manual/S01_PSF_T06_ik.mot"),
        ("opensim-models/arm26/arm26_Setup_InverseKinematics.xml", None,
         "opensim-models/arm26/reference/opensim-4.6/arm26_elbow_flex_ik.mot"),
        ("opensim-models/gait2392_simbody/subject01_Setup_IK.xml", None,
         "opensim-models/gait2392_simbody/reference/opensim-4.6/subject01_walk1_ik.mot")]


@requires_shared
@pytest.mark.parametrize("setup,model,ref", FAST, ids=lambda v: Path(v).stem if isinstance(v, str) else "")
def test_windows_from_every_start_are_not_above_opensims_whole_trial(setup, model, ref):
    if not (SHARED / ref).exists():
        refs = sorted((SHARED / ref).parent.glob("*_ik.mot"))
        if not refs:
            pytest.skip(f"no reference for {setup}")
        ref = refs[0].relative_to(SHARED)
    trial = Trial(SHARED / setup)
    windows = trial.windows()
    assert len(windows) >= 5
    t_ref, Q_ref = _mot_coordinates(trial.model, SHARED / ref)

    def reference(i, times):
        at = np.array([int(np.argmin(np.abs(t_ref - t))) for t in times])
        assert np.abs(t_ref[at] - times).max() < 1e-6
        return Q_ref[at]
    _check(trial, windows, trial.solve(windows), reference)


# ---------------------------------------------------------------------------------- oracle
OPENSIM_WINDOWS = """
model = osim.Model({model!r})
model.updForceSet().clearAndDestroy()   # IK uses no force; initSystem is then quick
tool = osim.InverseKinematicsTool({setup!r})
tool.setModel(model)
tool.set_report_errors(False)
for i, (t0, t1) in enumerate({windows!r}):
    tool.setStartTime(t0)
    tool.setEndTime(t1)
    tool.setResultsDir({out!r})
    tool.setOutputMotionFileName({out!r} + "/w%d.mot" % i)
    tool.run()
print(json.dumps({{"ok": True}}))
"""


def oracle_cases() -> list[tuple[str, Path, Path | None]]:
    """Every trial issue 24 names: (id, setup, model or None for the setup's)."""
    out = []
    for sdir in sorted((SHARED / "price2019").glob("S*")) if SHARED.is_dir() else []:
        manual = sdir / json.loads((sdir / "manifest.json").read_text())["models"]["manual"]["file"]
        out += [(f"{sdir.name}-{s.stem}", s, manual) for s in sorted((sdir / "ik_setup").glob("*_IK_Settings.xml"))]
    out += [(p.parent.name, p, None) for p in sorted((SHARED / "opensim-pipelines").glob("*/ik_setup.xml"))]
    for s in ("opensim-models/gait2392_simbody/subject01_Setup_IK.xml",
              "opensim-models/arm26/arm26_Setup_InverseKinematics.xml"):
        if (SHARED / s).exists():
            out.append((Path(s).stem, SHARED / s, None))
    out += [(s.stem, s, None) for s in sorted((SHARED / "lapre2017" / "A01" / "ik_setup").glob("*.xml"))]
    return out


SLOW = pytest.mark.skipif(not os.environ.get("OSIMLITE_SLOW"), reason="slow (minutes): set OSIMLITE_SLOW=1")


@oracle
@pytest.mark.slow
@SLOW
@pytest.mark.parametrize("case", oracle_cases(), ids=lambda c: c[0])
def test_windows_from_every_start_are_not_above_opensim_solving_them(case, tmp_path):
    _, setup, model = case
    trial = Trial(setup, model)
    windows = trial.windows()
    run_opensim(OPENSIM_WINDOWS.format(model=str(trial.model_path), setup=str(setup), windows=windows,
                                       out=str(tmp_path)), cwd=setup.parent, timeout=1800)

    def reference(i, times):
        t_os, Q = _mot_coordinates(trial.model, tmp_path / f"w{i}.mot")
        assert len(t_os) == len(times) and np.abs(t_os - times).max() < 1e-6, (t_os, times)
        return Q
    n, lower = _check(trial, windows, trial.solve(windows), reference)
    print(f"{case[0]}: {n} windows, osimlite in a lower basin than OpenSim (J lower by > 0.1 %) in {lower}")
