"""IK with a coordinate coupler, a locked coordinate and clamped coordinates, against OpenSim.

The demo model is edited (in a temporary folder) so that OpenSim takes its constrained path
(IPOPT: coupler + lock) or its bounded path (L-BFGS-B: clamped coordinates that the data push
against); OpenSim runs at accuracy 1e-8. Tolerances: 0.01° (rotations) and 0.01 mm, the
coupler satisfied to 1e-9 rad, the lock exactly, bounds exactly (L-BFGS-B reaches them; our
solver does too). With active bounds, OpenSim's L-BFGS-B stops above the optimum even at
accuracy 1e-8 (here by up to 4e-7 in J, and several degrees in the ankles), so that case is
judged by the objective: ours ≤ OpenSim's on every frame, with the bounds active.
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import osimlite
from osimlite.formats.storage import read_mot
from osimlite.ik.tool import run_ik_setup
from osimlite.model.model import ROTATIONAL
from tests.conftest import copy_demo, objective_excess, oracle
from tests.oracle_util import run_opensim_ik

COUPLER = """		<ConstraintSet name="constraintset">
			<objects>
				<CoordinateCouplerConstraint name="hip_rot_coupler">
					<isEnforced>true</isEnforced>
					<coupled_coordinates_function>
						<LinearFunction name="function">
							<coefficients>0.5 0.02</coefficients>
						</LinearFunction>
					</coupled_coordinates_function>
					<independent_coordinate_names>hip_adduction_l</independent_coordinate_names>
					<dependent_coordinate_name>hip_rotation_l</dependent_coordinate_name>
					<scale_factor>1</scale_factor>
				</CoordinateCouplerConstraint>
			</objects>
		</ConstraintSet>
"""


def _coordinate_block(text, name):
    start = text.index(f'<Coordinate name="{name}">')
    end = text.index("</Coordinate>", start)
    return start, end


def _edit(text, name, **props):
    start, end = _coordinate_block(text, name)
    block = text[start:end]
    for k, v in props.items():
        a = block.index(f"<{k}>")
        b = block.index(f"</{k}>")
        block = block[:a] + f"<{k}>{v}" + block[b:]
    return text[:start] + block + text[end:]


def make_case(tmp_path, kind):
    copy_demo(tmp_path)
    text = (tmp_path / "demo_true.osim").read_text()
    if kind == "constrained":
        text = text.replace("\t\t</JointSet>\n", "\t\t</JointSet>\n" + COUPLER, 1)
        text = _edit(text, "ankle_angle_r", default_value="0.1", locked="true")
    else:  # bounds the motion pushes against (knee flexion beyond -50 deg, hip flexion above 20 deg)
        text = _edit(text, "knee_angle_r", range="-0.8727 0.1745", clamped="true")
        text = _edit(text, "hip_flexion_l", range="-0.5 0.35", clamped="true")
    model = tmp_path / "case.osim"
    model.write_text(text)
    setup = tmp_path / "demo_walk_IK_Setup.xml"
    setup.write_text(setup.read_text().replace("demo_manual.osim", "case.osim"))
    return model, setup




@oracle
@pytest.mark.parametrize("kind", ["constrained", "clamped"])
def test_ik_with_couplers_locks_and_bounds_matches_opensim(tmp_path, kind):
    model_path, setup = make_case(tmp_path, kind)
    mot = tmp_path / "opensim.mot"
    run_opensim_ik(setup, model_path, tmp_path / "os", mot, accuracy=1e-8, cwd=tmp_path)
    model = osimlite.read_model(model_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_ik_setup(setup, write=False)
    ref = read_mot(mot)
    Q = ref[model.coordinate_names].to_numpy(float).copy()
    rot = model.motion_types() == ROTATIONAL
    Q[:, rot] = np.deg2rad(Q[:, rot])
    q = res.coordinates
    excess = objective_excess(model, setup, q, Q)
    assert excess.max() <= 1e-12, f"objective above OpenSim's by {excess.max():.3g}"
    if kind == "constrained":
        d = np.abs(q - Q)
        for i, name in enumerate(model.coordinate_names):
            lim = np.deg2rad(0.01) if rot[i] else 1e-5
            assert d[:, i].max() <= lim, f"{name}: {np.degrees(d[:, i].max()) if rot[i] else d[:, i].max()}"
    if kind == "constrained":
        i_dep, i_ind = model.coordinate_index("hip_rotation_l"), model.coordinate_index("hip_adduction_l")
        np.testing.assert_allclose(q[:, i_dep], 0.5 * q[:, i_ind] + 0.02, atol=1e-12)
        np.testing.assert_array_equal(q[:, model.coordinate_index("ankle_angle_r")], 0.1)
    else:
        k = model.coordinate_index("knee_angle_r")
        h = model.coordinate_index("hip_flexion_l")
        assert q[:, k].min() >= -0.8727 and q[:, h].max() <= 0.35
        assert np.isclose(q[:, k], -0.8727).any() and np.isclose(q[:, h], 0.35).any()  # the bounds are active
