"""Kinematic loops closed by PointConstraint and WeldConstraint, enforced in IK as OpenSim does
(constraint_weight Inf: exactly), against OpenSim 4.6 at accuracy 1e-8.

Criteria: every constraint satisfied to 1e-10 m (rad); our objective never above OpenSim's by
more than 1e-9·(1 + J); coordinates within 0.05 degrees (0.05 mm) of OpenSim's.
Unsupported constraint types raise a ModelError naming the constraint.
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import osimlite
from osimlite.errors import ModelError
from osimlite.formats.storage import read_mot
from osimlite.formats.trc import TRCData, write_trc
from osimlite.ik.problem import build_problem
from osimlite.ik.solver import BatchSolver
from osimlite.ik.tool import run_ik_setup
from osimlite.model.model import ROTATIONAL
from tests.conftest import FIXTURES, oracle
from tests.oracle_util import run_opensim_ik

MODEL = FIXTURES / "models" / "closed_chain.osim"

SETUP = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
	<InverseKinematicsTool name="loops">
		<model_file>closed_chain.osim</model_file>
		<constraint_weight>Inf</constraint_weight>
		<accuracy>1e-05</accuracy>
		<IKTaskSet><objects /></IKTaskSet>
		<marker_file>loops.trc</marker_file>
		<time_range>0 1</time_range>
		<output_motion_file>loops_ik.mot</output_motion_file>
	</InverseKinematicsTool>
</OpenSimDocument>
"""


def _trial(tmp_path, n=21, noise=0.004, seed=3):
    """Markers of a closed-chain motion (independent coordinates on smooth curves, the others
    solved from the constraints) plus noise, written to loops.trc next to a copy of the model."""
    model = osimlite.read_model(MODEL)
    (tmp_path / "closed_chain.osim").write_bytes(MODEL.read_bytes())
    t = np.linspace(0, 1, n)
    dummy = TRCData.from_arrays(t, model.marker_names,
                                np.broadcast_to(model.marker_positions(model.default_coordinates()),
                                                (n, len(model.markers), 3)).copy(), units="m", rate=20)
    pr = build_problem(model, dummy)
    z0 = model.default_coordinates()[pr.free]
    rng = np.random.default_rng(seed)
    Z = z0 + 0.25 * np.sin(2 * np.pi * t[:, None] * rng.uniform(0.3, 1.0, len(z0)) + rng.uniform(0, 6, len(z0)))
    Q, _ = pr.expand(Z)
    X = model.marker_positions(Q) + rng.normal(0, noise, (n, len(model.markers), 3))
    write_trc(tmp_path / "loops.trc", TRCData.from_arrays(t, model.marker_names, X, units="m", rate=20))
    (tmp_path / "setup.xml").write_text(SETUP)
    return model, Q


def test_constraints_are_read():
    m = osimlite.read_model(MODEL)
    assert [(c.name, c.kind, c.enforced) for c in m.constraints] == [
        ("hand_on_rail", "PointConstraint", True), ("tray_on_forearm", "WeldConstraint", True),
        ("disabled_one", "PointConstraint", False)]
    assert m.constraints[1].frame1 == "/constraintset/tray_on_forearm/fore_offset"


def test_ik_keeps_every_constraint_exactly(tmp_path):
    model, _ = _trial(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_ik_setup(tmp_path / "setup.xml", write=False)
    pr = build_problem(model, tmp_path / "loops.trc", time_range=(0, 1))
    c, _ = pr.loops.residual(res.coordinates, False)
    assert np.abs(c).max() < 1e-10
    assert pr.loops.dep.size == 3 + 6          # a point (3) and a weld (6) equation set


@oracle
def test_ik_with_point_and_weld_constraints_matches_opensim(tmp_path):
    model, _ = _trial(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_ik_setup(tmp_path / "setup.xml", write=False)
    mot = tmp_path / "opensim.mot"
    run_opensim_ik(tmp_path / "setup.xml", tmp_path / "closed_chain.osim", tmp_path / "os", mot, accuracy=1e-8,
                   cwd=tmp_path)
    ref = read_mot(mot)
    rot = model.motion_types() == ROTATIONAL
    Q = ref[model.coordinate_names].to_numpy(float).copy()
    Q[:, rot] = np.deg2rad(Q[:, rot])
    q = res.coordinates
    pr = build_problem(model, tmp_path / "loops.trc", time_range=(0, 1))
    c_os, _ = pr.loops.residual(Q, False)
    assert np.abs(c_os).max() < 1e-6          # OpenSim's solution closes the loops (to its print precision)
    solver = BatchSolver(pr)
    frames = np.arange(len(q))
    J_os = solver.objective(pr.expand(Q[:, pr.free])[0][:, pr.free], frames)
    J_us = solver.objective(q[:, pr.free], frames)
    assert (J_us - J_os).max() <= 1e-9 * (1 + J_os.max()), f"objective above OpenSim's by {(J_us - J_os).max():.3g}"
    d = np.abs(q - Q)
    for i, name in enumerate(model.coordinate_names):
        lim = np.deg2rad(0.05) if rot[i] else 5e-5
        assert d[:, i].max() <= lim, f"{name}: {np.degrees(d[:, i].max()) if rot[i] else d[:, i].max()}"


def test_an_unsupported_constraint_type_is_a_clear_model_error(tmp_path):
    text = MODEL.read_text().replace("<PointConstraint name=\"hand_on_rail\">",
                                     "<ConstantDistanceConstraint name=\"hand_on_rail\">", 1)
    text = text.replace("</PointConstraint>\n\t\t\t\t<WeldConstraint", "</ConstantDistanceConstraint>\n\t\t\t\t<WeldConstraint", 1)
    path = tmp_path / "closed_chain.osim"
    path.write_text(text)
    model = osimlite.read_model(path)          # reading and FK still work
    assert model.marker_positions(model.default_coordinates()).shape == (8, 3)
    _trial(tmp_path)
    path.write_text(text)
    with pytest.raises(ModelError, match="ConstantDistanceConstraint 'hand_on_rail'.*valid OpenSim constraint that "
                                         "osimlite does not evaluate"):
        build_problem(model, tmp_path / "loops.trc")
