"""IK on a model whose two joints own a coordinate of the same name, against OpenSim 4.6.

``fixtures/models/duplicate_coordinate_names.osim``: the hip and the knee each have a coordinate
``flexion``. OpenSim 4.6 loads it, solves IK with both, writes two ``flexion`` columns, and an
``IKCoordinateTask`` named ``flexion`` drives the first in CoordinateSet order (the hip's)."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import osimlite
from osimlite.formats.storage import read_mot
from osimlite.formats.trc import TRCData, write_trc
from osimlite.ik.tool import run_ik_setup
from osimlite.model.model import ROTATIONAL
from tests.conftest import FIXTURES, objective_excess, oracle
from tests.oracle_util import run_opensim_ik

MODEL = FIXTURES / "models" / "duplicate_coordinate_names.osim"

SETUP = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
	<InverseKinematicsTool name="dup">
		<model_file>{model}</model_file>
		<constraint_weight>Inf</constraint_weight>
		<accuracy>1e-8</accuracy>
		<IKTaskSet>
			<objects>
{markers}
				<IKCoordinateTask name="flexion">
					<apply>true</apply>
					<weight>0.5</weight>
					<value_type>manual_value</value_type>
					<value>0.8</value>
				</IKCoordinateTask>
			</objects>
		</IKTaskSet>
		<marker_file>trial.trc</marker_file>
		<time_range>0 0.07</time_range>
		<output_motion_file>osimlite.mot</output_motion_file>
	</InverseKinematicsTool>
</OpenSimDocument>
"""


def _case(tmp_path):
    model = osimlite.read_model(MODEL)
    assert model.coordinate_names == ["pelvis_tilt", "pelvis_tx", "pelvis_ty", "flexion", "flexion"]
    t = np.arange(8) * 0.01
    s = np.sin(2 * np.pi * t / 0.08)
    Q = np.stack([0.1 * s, 0.02 * t, 0.95 + 0.01 * s, 0.3 + 0.2 * s, -0.6 - 0.3 * s], axis=1)
    P = model.marker_positions(Q)
    P[:, 0] += 0.004                                # a marker offset: tasks compete, the weights matter
    write_trc(tmp_path / "trial.trc", TRCData.from_arrays(t, model.marker_names, P, units="mm"))
    tasks = "\n".join(f'\t\t\t\t<IKMarkerTask name="{n}"><apply>true</apply><weight>{w}</weight></IKMarkerTask>'
                      for n, w in zip(model.marker_names, (1, 1, 2, 2, 1, 1)))
    setup = tmp_path / "setup.xml"
    setup.write_text(SETUP.format(model=MODEL, markers=tasks))
    return model, setup


def test_coordinate_task_drives_the_first_coordinate_of_that_name(tmp_path):
    model, setup = _case(tmp_path)
    hip, knee = 3, 4
    assert model.coordinate_index("flexion") == hip
    assert (model.coordinates[hip].joint, model.coordinates[knee].joint) == ("hip", "knee")
    off = tmp_path / "no_task.xml"
    off.write_text(setup.read_text().replace("<weight>0.5</weight>", "<weight>0</weight>"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        q = run_ik_setup(setup, write=False).coordinates
        q0 = run_ik_setup(off, write=False).coordinates
    # the task pulls the hip's flexion towards 0.8 rad; without it both follow the markers
    assert (q[:, hip] - q0[:, hip]).min() > 1e-3
    assert np.abs(q0[:, hip] - (0.3 + 0.2 * np.sin(2 * np.pi * np.arange(8) * 0.01 / 0.08))).max() < 0.05


@oracle
def test_ik_matches_opensim(tmp_path):
    model, setup = _case(tmp_path)
    mot = tmp_path / "opensim.mot"
    run_opensim_ik(setup, MODEL, tmp_path / "os", mot, accuracy=1e-8, cwd=tmp_path)
    with pytest.warns(Warning, match="duplicate column labels"):
        ref = read_mot(mot)
    assert list(ref.columns[1:]) == ["pelvis_tilt", "pelvis_tx", "pelvis_ty", "flexion", "flexion"]
    Q = ref.iloc[:, 1:].to_numpy(float).copy()      # positional: the two 'flexion' columns
    rot = model.motion_types() == ROTATIONAL
    Q[:, rot] = np.deg2rad(Q[:, rot])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_ik_setup(setup, output=tmp_path / "ours.mot")
    q = res.coordinates
    excess = objective_excess(model, setup, q, Q)
    assert excess.max() <= 1e-12, f"objective above OpenSim's by {excess.max():.3g}"
    d = np.abs(q - Q)
    for i, name in enumerate(model.coordinate_names):
        lim = np.deg2rad(0.01) if rot[i] else 1e-5
        assert d[:, i].max() <= lim, f"{name} ({model.coordinates[i].joint}): {d[:, i].max():.3g}"
    with pytest.warns(Warning, match="duplicate column labels"):
        ours = read_mot(tmp_path / "ours.mot")
    assert list(ours.columns) == list(ref.columns)
