"""Prescribed coordinates in IK, against OpenSim 4.6.

A coordinate with ``<prescribed>true</prescribed>`` and a ``prescribed_function`` of time is held
at q(t) in every frame (OpenSim's assembler enforces the coordinate's PrescribedMotion constraint).
Criteria against OpenSim at accuracy 1e-8: the prescribed values to 1e-10 degrees, our objective
never above OpenSim's (by more than 1e-12), coordinates within 0.01 degrees.
(A coordinate both locked and prescribed makes OpenSim 4.6's IK fail in projectQ — the lock and the
prescribed motion conflict; osimlite then holds it locked, see docs/ik.md.)
"""
from __future__ import annotations

import warnings

import numpy as np

import osimlite
from osimlite.formats.storage import read_mot
from osimlite.ik.tool import run_ik_setup
from osimlite.model.model import ROTATIONAL
from tests.conftest import copy_demo, objective_excess, oracle
from tests.oracle_util import run_opensim_ik

PRESCRIBED = """<Coordinate name="knee_angle_r">
							<default_value>0</default_value>
							<range>-2.0944 0.1745</range>
							<clamped>false</clamped>
							<locked>{locked}</locked>
							<prescribed_function>
								<Sine><amplitude>0.6</amplitude><omega>4.0</omega><phase>0.3</phase><offset>-0.7</offset></Sine>
							</prescribed_function>
							<prescribed>true</prescribed>
						</Coordinate>"""


def _case(tmp_path, locked: bool):
    copy_demo(tmp_path)
    model = tmp_path / "demo_manual.osim"
    text = model.read_text()
    start = text.index('<Coordinate name="knee_angle_r">')
    end = text.index("</Coordinate>", start) + len("</Coordinate>")
    model.write_text(text[:start] + PRESCRIBED.format(locked=str(locked).lower()) + text[end:])
    return model, tmp_path / "demo_walk_IK_Setup.xml"




def test_locked_wins_over_prescribed(tmp_path):
    _, setup = _case(tmp_path, True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        got = run_ik_setup(setup, write=False).to_dataframe()
    np.testing.assert_array_equal(got["knee_angle_r"], 0.0)


@oracle
def test_prescribed_coordinate_follows_its_function_as_in_opensim(tmp_path):
    locked = False
    model_path, setup = _case(tmp_path, locked)
    m = osimlite.read_model(model_path)
    assert m.coordinate("knee_angle_r").prescribed
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        got = run_ik_setup(setup, write=False).to_dataframe()
    want = np.zeros(len(got)) if locked else np.rad2deg(0.6 * np.sin(4.0 * got["time"].to_numpy() + 0.3) - 0.7)
    np.testing.assert_allclose(got["knee_angle_r"], want, rtol=0, atol=1e-10)
    mot = tmp_path / "opensim_ik.mot"
    run_opensim_ik(setup, model_path, tmp_path / "os", mot, accuracy=1e-8, cwd=tmp_path)
    ref = read_mot(mot)
    np.testing.assert_allclose(got["time"], ref["time"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(ref["knee_angle_r"], want, rtol=0, atol=1e-6)  # OpenSim holds it there too
    rot = m.motion_types() == ROTATIONAL
    Q = ref[m.coordinate_names].to_numpy(float).copy()
    Q[:, rot] = np.deg2rad(Q[:, rot])
    q = got[m.coordinate_names].to_numpy(float).copy()
    q[:, rot] = np.deg2rad(q[:, rot])
    excess = objective_excess(m, setup, q, Q)
    assert excess.max() <= 1e-12, f"objective above OpenSim's by {excess.max():.3g}"
    for c in ref.columns[1:]:
        np.testing.assert_allclose(got[c], ref[c], rtol=0, atol=1e-2, err_msg=c)
