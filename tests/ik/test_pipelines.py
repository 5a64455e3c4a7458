"""IK on the opensim-models tutorial pipelines (``../shared/data/opensim-pipelines``) against
OpenSim 4.6 at the setup's accuracy (``ref_default/``) and at accuracy 1e-8 (``ref_tight/``).

For every case and every frame:
* the objective (OpenSim's J, §6.4) of our solution is ≤ J(OpenSim at setup accuracy)
  + 1e-6·(1 + J) — i.e. we are in OpenSim's basin or a better one, never stuck above it;
* coordinates agree with OpenSim at 1e-8 (its true optimum) to 0.05° / 0.05 mm wherever the
  optimum is unique. Coordinates excluded as unobservable are those on which J does not depend
  at the optimum (their Gauss–Newton Hessian diagonal is zero: they move no marker in use and
  have no coordinate task), where any value is optimal; the test names them. In the three
  stored cases no coordinate is unobservable, so none is excluded.

Each case is solved over the range OpenSim uses (``IKSetup.effective_time_range``: a missing
or empty ``<time_range>`` is OpenSim's default, up to the frame nearest 2 s), so the frames
compared are OpenSim's own.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import osimlite
from osimlite.formats.storage import read_mot
from osimlite.ik.problem import build_problem
from osimlite.ik.setup import read_ik_setup
from osimlite.ik.solver import BatchSolver
from osimlite.ik.tool import setup_tasks
from osimlite.model.model import ROTATIONAL
from tests.conftest import SHARED

PIPELINES = SHARED / "opensim-pipelines"
CASES = sorted(p.name for p in PIPELINES.iterdir() if (p / "ik_setup.xml").exists()) if PIPELINES.is_dir() else []
DEG_TOL, M_TOL = 0.05, 5e-5


def load(path: Path, model) -> np.ndarray:
    ref = read_mot(path)
    Q = ref[model.coordinate_names].to_numpy(float).copy()
    rot = model.motion_types() == ROTATIONAL
    Q[:, rot] = np.deg2rad(Q[:, rot])
    return ref["time"].to_numpy(float), Q


@pytest.mark.parametrize("case", CASES)
def test_pipeline_case_reaches_opensim_basin(case):
    folder = PIPELINES / case
    setup = read_ik_setup(folder / "ik_setup.xml")
    model = osimlite.read_model(setup.resolve_path(setup.model_file, "model_file"))
    trc = setup.resolve_path(setup.marker_file, "marker_file")
    weights, tasks = setup_tasks(setup)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = osimlite.solve_ik(model, trc, weights, tasks, setup.effective_time_range)
        pr = build_problem(model, trc, weights, tasks, setup.effective_time_range)
    solver = BatchSolver(pr)
    frames = np.arange(pr.n_frames)
    t_def, Q_def = load(folder / "ref_default" / "trial_ik.mot", model)
    t_tight, Q_tight = load(folder / "ref_tight" / "trial_ik.mot", model)
    np.testing.assert_allclose(res.times, t_def, atol=1e-6)
    np.testing.assert_allclose(res.times, t_tight, atol=1e-6)
    J_def = solver.objective(Q_def[:, pr.free], frames)
    excess = res.objective - J_def - 1e-6 * (1 + np.abs(J_def))
    assert excess.max() <= 0, f"{case}: J above OpenSim's by {excess.max():.3g} at frame {excess.argmax()}"
    # unobservable coordinates: J does not depend on them at the optimum
    _, _, H = solver.normal_equations(Q_tight[:, pr.free], frames)
    diag = np.zeros((len(frames), model.n_coordinates))
    diag[:, pr.free] = np.diagonal(H, axis1=1, axis2=2)
    unobservable = [model.coordinate_names[i] for i in pr.free if np.all(diag[:, i] <= 1e-14)]
    rot = model.motion_types() == ROTATIONAL
    d = np.abs(res.coordinates - Q_tight)
    for i, name in enumerate(model.coordinate_names):
        if name in unobservable:
            continue
        if rot[i]:
            assert np.rad2deg(d[:, i].max()) <= DEG_TOL, f"{case}: {name} off by {np.rad2deg(d[:, i].max()):.4f}°"
        else:
            assert d[:, i].max() <= M_TOL, f"{case}: {name} off by {d[:, i].max() * 1000:.4f} mm"
