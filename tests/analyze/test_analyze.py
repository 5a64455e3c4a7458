"""python -m osimlite.analyze: OpenSim's MuscleAnalysis files, checked against OpenSim's AnalyzeTool."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import osimlite
from osimlite.analyze import muscle_analysis, poses_from_motion
from osimlite.analyze.__main__ import main
from osimlite.formats.storage import read_mot
from tests.conftest import CORPUS, SHARED, oracle, requires_shared
from tests.oracle_util import run_opensim

ARM26 = SHARED / "opensim-models" / "arm26" / "arm26.osim"
EDGE = CORPUS / "paths" / "wrap_edge_cases.osim"
CONSTRAINED = CORPUS / "paths" / "constrained.osim"

SETUP = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
  <AnalyzeTool name="{name}">
    <model_file>{model}</model_file>
    <results_directory>{out}</results_directory>
    <initial_time>{t0}</initial_time>
    <final_time>{t1}</final_time>
    <AnalysisSet name="Analyses"><objects>
      <MuscleAnalysis name="MuscleAnalysis"><on>true</on><start_time>{t0}</start_time><end_time>{t1}</end_time>
        <step_interval>1</step_interval><in_degrees>true</in_degrees><muscle_list> all</muscle_list>
        <moment_arm_coordinate_list> all</moment_arm_coordinate_list><compute_moments>true</compute_moments>
      </MuscleAnalysis></objects><groups /></AnalysisSet>
    <coordinates_file>{motion}</coordinates_file>
    <lowpass_cutoff_frequency_for_coordinates>-1</lowpass_cutoff_frequency_for_coordinates>
  </AnalyzeTool>
</OpenSimDocument>
"""


def arm_motion(path, n=41):
    t = np.linspace(0, 2, n)
    df = pd.DataFrame({"time": t, "r_shoulder_elev": 10 + 70 * np.sin(t * 2), "r_elbow_flex": 5 + 60 * t})
    osimlite.write_mot(path, df, in_degrees=True)
    return path


@oracle
@requires_shared
def test_files_equal_opensims_muscle_analysis_and_load_in_opensim(tmp_path):
    motion = arm_motion(tmp_path / "arm.mot")
    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    assert main([str(ARM26), str(motion), "--results-dir", str(ours), "-q"]) == 0
    setup = tmp_path / "setup.xml"
    setup.write_text(SETUP.format(name="arm26", model=ARM26, out=theirs, t0=0, t1=2, motion=motion))
    res = run_opensim(f"""
t = osim.AnalyzeTool({str(setup)!r}); t.run()
out = {{}}
import glob, os
for f in sorted(glob.glob({str(ours)!r} + "/*.sto")):
    s = osim.Storage(f)
    lab = s.getColumnLabels()
    out[os.path.basename(f)] = [s.getSize(), [lab.get(i) for i in range(lab.getSize())]]
print(json.dumps(out))
""")
    files = sorted(p.name for p in ours.glob("*.sto"))
    assert files == ["arm26_MuscleAnalysis_Length.sto", "arm26_MuscleAnalysis_MomentArm_r_elbow_flex.sto",
                     "arm26_MuscleAnalysis_MomentArm_r_shoulder_elev.sto"]
    for f in files:
        size, labels = res[f]                       # OpenSim's Storage reads our file
        a, b = read_mot(ours / f), read_mot(theirs / f)
        assert size == len(b) and labels == list(b.columns) == list(a.columns)
        np.testing.assert_allclose(a.values, b.values, rtol=0, atol=1e-8)
        head_a = (ours / f).read_text().split("endheader")[0]
        head_b = (theirs / f).read_text().split("endheader")[0]
        assert head_a == head_b


@requires_shared
def test_cli_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.mot"
    osimlite.write_mot(bad, pd.DataFrame({"time": [0.0, 1.0], "nothing": [1.0, 2.0]}), in_degrees=True)
    assert main([str(ARM26), str(bad), "--results-dir", str(tmp_path), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no column names a coordinate" in err[0]
    motion = arm_motion(tmp_path / "arm26_MuscleAnalysis_Length.sto")   # an output path that is an input
    assert main([str(ARM26), str(motion), "--results-dir", str(tmp_path), "-q"]) == 2
    assert "refusing" in capsys.readouterr().err


def test_poses_as_analyzetool_assembles_them():
    """Degrees to radians (rotational coordinates only), defaults for missing columns, locked
    coordinates at their default, coupler dependents from their independents, /value paths."""
    m = osimlite.read_model(CONSTRAINED)
    t = np.array([0.0, 0.5, 1.0])
    with pytest.raises(osimlite.ModelError, match="closed loop"):   # OpenSim would assemble the loop
        poses_from_motion(m, pd.DataFrame({"time": t, "knee": t}))
    m.constraints[0].enforced = False
    df = pd.DataFrame({"time": t, "/jointset/knee/knee/value": [-30.0, -10.0, 5.0], "ankle": [40.0, 40.0, 40.0],
                       "tib_tx": [9.0, 9.0, 9.0], "l_tx": [0.2, 0.3, 0.4]})
    df.attrs["inDegrees"] = True
    tt, Q = poses_from_motion(m, df)
    k = m.coordinate_index
    np.testing.assert_allclose(Q[:, k("knee")], np.deg2rad([-30.0, -10.0, 5.0]))
    np.testing.assert_allclose(Q[:, k("l_tx")], [0.2, 0.3, 0.4])          # translational: as written
    np.testing.assert_allclose(Q[:, k("ankle")], m.coordinate("ankle").default_value)   # locked
    f = m.couplers[0].function
    np.testing.assert_allclose(Q[:, k("tib_tx")], f.value(Q[:, k("knee")]))
    np.testing.assert_allclose(Q[:, k("hip_x")], m.coordinate("hip_x").default_value)  # missing column


def test_muscles_only_and_selections():
    m = osimlite.read_model(EDGE)
    df = pd.DataFrame({"time": [0.0, 0.1], "theta": [0.0, 0.2], "s": [0.0, 0.05]})
    df.attrs["inDegrees"] = False
    res = muscle_analysis(m, df, coordinates=["theta"])
    assert res.muscles == ["conditional", "moving"]          # the Thelen2003Muscles, not actuators/ligaments
    assert res.moment_arms.shape == (2, 2, 1)
    L = m.path_lengths(res.Q, errors="nan")
    np.testing.assert_array_equal(res.lengths, L[:, [m.path_names.index("conditional"), m.path_names.index("moving")]])
    with pytest.raises(osimlite.ModelError, match="no muscle"):
        muscle_analysis(m, df, muscles=["nope"])


@oracle
def test_locked_coordinates_are_held_as_opensims_analyzetool_holds_them(tmp_path):
    """A locked coordinate keeps its default value whatever the motion says (AnalyzeTool's
    ``Model::assemble``): the wrap corpus with θ locked at 0.1 rad, muscles over wrap objects."""
    text = EDGE.read_text().replace('<Coordinate name="theta">\n<default_value>0</default_value>',
                                    '<Coordinate name="theta">\n<default_value>0.1</default_value>\n<locked>true</locked>')
    model = tmp_path / "locked.osim"
    model.write_text(text)
    t = np.linspace(0, 1, 11)
    motion = tmp_path / "m.mot"
    osimlite.write_mot(motion, pd.DataFrame({"time": t, "theta": 20 * t - 10, "s": 0.05 * t}), in_degrees=True)
    assert main([str(model), str(motion), "--results-dir", str(tmp_path / "ours"), "-q"]) == 0
    setup = tmp_path / "setup.xml"
    setup.write_text(SETUP.format(name="wrap_edge_cases", model=model, out=tmp_path / "theirs", t0=0, t1=1, motion=motion))
    run_opensim(f"osim.AnalyzeTool({str(setup)!r}).run()\nprint(json.dumps({{}}))")
    for f in ("Length", "MomentArm_s"):
        a = read_mot(tmp_path / "ours" / f"wrap_edge_cases_MuscleAnalysis_{f}.sto")
        b = read_mot(tmp_path / "theirs" / f"wrap_edge_cases_MuscleAnalysis_{f}.sto")
        assert list(a.columns) == list(b.columns)
        np.testing.assert_allclose(a.values, b.values, rtol=0, atol=1e-8)
    L = read_mot(tmp_path / "ours" / "wrap_edge_cases_MuscleAnalysis_Length.sto")
    assert np.ptp(L["conditional"]) == 0 and np.ptp(L["moving"]) > 0   # θ held, s followed
