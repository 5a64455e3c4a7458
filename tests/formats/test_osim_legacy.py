"""Old OpenSim documents (1.x/2.x, 4.0 pre-releases) read as OpenSim 4.6 converts them.

FK of these fixtures against the oracle at random poses (≤ 1e-9 m) is in
tests/model/test_kinematics.py (every fixture model); here: what the conversion produces.
"""
from __future__ import annotations

import numpy as np
import pytest

import osimlite
from osimlite.errors import ReadError
from osimlite.formats.osim import read_model_bytes
from tests.conftest import FIXTURES, oracle
from tests.oracle_util import run_opensim

V2 = FIXTURES / "models" / "legacy_20302.osim"
V30501 = FIXTURES / "models" / "legacy_30501.osim"
V30510 = FIXTURES / "models" / "legacy_30510_frameset.osim"   # a <FrameSet> (versions < 30512)


def test_2x_names_functions_and_frames():
    m = osimlite.read_model(V2)
    assert m.joint_names == ["ground_pelvis", "pinjoint", "pinjoint_0"]   # nameless joints, made unique
    assert "hipflexion" in m.coordinate_names                              # whitespace removed below 30500
    axes = {a.name: a for a in m.joint("ground_pelvis").axes}
    assert axes["rotation1"].function.value(0.3) == pytest.approx(0.3)    # empty <function/>: LinearFunction(1, 0)
    assert axes["translation3"].function is None                          # no <function>: Constant(0)
    f = m.frames["/jointset/ground_pelvis/pelvis_offset"]
    assert f.translation.tolist() == [0.01, -0.02, 0.0312346]             # 6 significant digits
    assert m.joint("pinjoint_0").parent_frame == "/jointset/pinjoint_0/shank_offset"  # reverse swaps


def test_30501_connectors_become_offset_frames():
    m = osimlite.read_model(V30501)
    j = m.joint("shoulder")
    assert (j.parent_frame, j.child_frame) == ("/jointset/shoulder/ground_offset", "/jointset/shoulder/rod1_offset")
    assert m.frames[j.parent_frame].translation.tolist() == [0.0123457, 1.2, 0.0]
    assert m.frames[j.child_frame].translation.tolist() == [0.0, 0.5, 0.00987654]
    w = m.joint("wrist")
    assert (w.parent_frame, w.child_frame) == ("/jointset/wrist/rod2_offset", "/jointset/wrist/rod3_offset")
    assert [mk.parent_frame for mk in m.markers] == ["/bodyset/rod1", "/bodyset/rod2", "/bodyset/rod3"]


def test_frameset_frames_become_model_components():
    m = osimlite.read_model(V30510)
    assert [j.parent_frame for j in m.joints] == ["/ground_base", "/rod1_tip"]
    assert m.frames["/rod1_tip"].parent == "/bodyset/rod1"


def test_versions_opensim_refuses_are_refused():
    data = V2.read_bytes().replace(b'Version="20302"', b'Version="10900"')
    with pytest.raises(ReadError, match="10901 and later"):
        read_model_bytes(data)


ORACLE_NAMES = """
m = osim.Model({path!r}); m.initSystem()
js = m.getJointSet()
print(json.dumps([[js.get(i).getName(), js.get(i).getParentFrame().getAbsolutePathString(),
                   js.get(i).getChildFrame().getAbsolutePathString()] for i in range(js.getSize())]))
"""


@oracle
@pytest.mark.parametrize("path", [V2, V30501, V30510], ids=lambda p: p.name)
def test_joint_names_and_frames_match_opensim(path, tmp_path):
    out = run_opensim(ORACLE_NAMES.format(path=str(path)), cwd=tmp_path)
    m = osimlite.read_model(path)
    assert [[j.name, j.parent_frame, j.child_frame] for j in m.joints] == out
    assert np.isfinite(m.marker_positions(m.default_coordinates())).all()


def test_station_defined_frames_are_fixed_frames_that_refuse_edits():
    """FK against the oracle is in tests/model/test_kinematics.py (station_frames.osim); here the
    construction: a right-handed rotation, its origin at the origin station, no joint-frame edits."""
    m = osimlite.read_model(FIXTURES / "models" / "station_frames.osim")
    f = m.frames["/hip_sdf"]
    assert f.parent == "/ground"
    np.testing.assert_allclose(f.rotation @ f.rotation.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(f.rotation) == pytest.approx(1.0)
    np.testing.assert_array_equal(f.translation, [0.3, 1.1, -0.05])          # origin_point = g_b
    ab = np.array([0.2, 0.1, -0.07]) / np.linalg.norm([0.2, 0.1, -0.07])
    np.testing.assert_allclose(f.rotation[:, 2], -ab, atol=1e-15)               # ab_axis -z
    assert m.frames["/bodyset/thigh/nested_sdf"].parent == "/bodyset/thigh"
    with pytest.raises(osimlite.ModelError, match="StationDefinedFrame"):
        m.set_joint_frame("hip", "parent", translation=[0, 1, 0])


def test_latin1_bytes_in_a_utf8_file_are_read_and_kept(tmp_path):
    """OpenSim reads a file declared UTF-8 that holds Latin-1 bytes (e.g. '829\\x96840' in
    <credits>); osimlite reads it as Latin-1 with a warning and saves every unedited byte."""
    src = V30501.read_bytes().replace(b'<Model name="prerelease">',
                                      b'<Model name="prerelease">\n\t\t<credits>J Biomed Eng 33:829\x96840, Bretel</credits>')
    path = tmp_path / "latin1.osim"
    path.write_bytes(src)
    with pytest.warns(UserWarning, match="Latin-1"):
        m = osimlite.read_model(path)
    assert m.joint_names == ["shoulder", "elbow", "wrist"]
    m.set_marker_location("m1", [0.5, 0.25, 0.125])
    out = tmp_path / "out.osim"
    m.save(out)
    data = out.read_bytes()
    assert b"829\x96840" in data and b"0.5 0.25 0.125" in data
    with pytest.warns(UserWarning, match="Latin-1"):
        back = osimlite.read_model(out)
    assert back.marker_location("m1").tolist() == [0.5, 0.25, 0.125]
