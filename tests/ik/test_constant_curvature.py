"""IK through ConstantCurvatureJoints (``fixtures/models/constant_curvature.osim``: a bent
lumbar segment with a neutral angle and a straight neck), against OpenSim 4.6 at accuracy 1e-8.

Markers of a smooth motion of every coordinate plus 2 mm noise (so the optimum is not the data's
pose). Criteria: the objective at our solution ≤ OpenSim's + 1e-12 on every frame, and our
solution is a stationary point of J — its central-difference gradient (J from forward kinematics
only, which equals OpenSim's to 1e-12: tests/model) ≤ 1e-8 per coordinate. Coordinates are not
compared with OpenSim's: measured, OpenSim 4.6 does not reach the optimum through this joint even
at accuracy 1e-8 (its J is higher on every frame, by up to 6e-6, its gradient up to 5e-4, and its
coordinates differ from ours by up to 3.5°; not investigated further — the joint's custom
mobilizer supplies its own velocity Jacobian); osimlite's derivatives are exact (complex step,
model/joints.py)."""
from __future__ import annotations

import warnings

import numpy as np

import osimlite
from osimlite.formats.storage import read_mot
from osimlite.formats.trc import TRCData, write_trc
from osimlite.ik.problem import build_problem
from osimlite.ik.setup import read_ik_setup
from osimlite.ik.solver import BatchSolver
from osimlite.ik.tool import run_ik_setup, setup_tasks
from osimlite.model.model import ROTATIONAL
from tests.conftest import FIXTURES, objective_excess, oracle
from tests.oracle_util import run_opensim_ik

MODEL = FIXTURES / "models" / "constant_curvature.osim"

SETUP = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
	<InverseKinematicsTool name="ccj">
		<model_file>{model}</model_file>
		<accuracy>1e-8</accuracy>
		<IKTaskSet><objects /></IKTaskSet>
		<marker_file>trial.trc</marker_file>
		<time_range>0 0.2</time_range>
		<output_motion_file>osimlite.mot</output_motion_file>
	</InverseKinematicsTool>
</OpenSimDocument>
"""


@oracle
def test_ik_through_constant_curvature_joints_matches_opensim(tmp_path):
    model = osimlite.read_model(MODEL)
    t = np.arange(21) * 0.01
    rng = np.random.default_rng(11)
    amp, ph = rng.uniform(0.05, 0.3, model.n_coordinates), rng.uniform(0, 6, model.n_coordinates)
    Q = model.default_coordinates() + amp * np.sin(2 * np.pi * t[:, None] / 0.2 + ph)
    P = model.marker_positions(Q) + rng.normal(0, 0.002, (len(t), len(model.markers), 3))
    write_trc(tmp_path / "trial.trc", TRCData.from_arrays(t, model.marker_names, P, units="mm"))
    setup = tmp_path / "setup.xml"
    setup.write_text(SETUP.format(model=MODEL))
    mot = tmp_path / "opensim.mot"
    run_opensim_ik(setup, MODEL, tmp_path / "os", mot, accuracy=1e-8, cwd=tmp_path)
    ref = read_mot(mot)
    Qo = ref[model.coordinate_names].to_numpy(float).copy()
    rot = model.motion_types() == ROTATIONAL
    Qo[:, rot] = np.deg2rad(Qo[:, rot])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_ik_setup(setup, write=False)
    excess = objective_excess(model, setup, res.coordinates, Qo)
    assert excess.max() <= 1e-12, f"objective above OpenSim's by {excess.max():.3g}"
    st = read_ik_setup(setup)
    w, ct = setup_tasks(st)
    solver = BatchSolver(build_problem(model, st.resolve_path(st.marker_file, "marker_file"), w, ct, st.time_range))
    Z, frames, h = res.coordinates, np.arange(len(Qo)), 1e-6
    for c in range(model.n_coordinates):
        e = np.zeros(model.n_coordinates)
        e[c] = h
        grad = (solver.objective(Z + e, frames) - solver.objective(Z - e, frames)) / (2 * h)
        assert np.abs(grad).max() <= 1e-8, f"{model.coordinate_names[c]}: dJ/dq = {np.abs(grad).max():.3g} at our solution"
