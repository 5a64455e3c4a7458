"""Issue 23, "a lab's first hour": each numbered item of the issue, reproduced on a small copy of
the validator fixtures (fast) or the shared data, fails without its fix.

1. ``--print-setup FILE`` never overwrites a file (the model was replaced by the template).
2. wrong units refused with the validator's OSL751 message (exit 2), by every tool.
3. time going backwards refused with the validator's OSL803 message (exit 2).
4. subject mode skips (and names) the non-IK setups of the folder.
5. ``convert`` refuses a joint-angle ``.mot``; a ``.sto`` input's DataRate is 240, not 240.0007.
"""
from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from osimlite.errors import ReadError

REPO = Path(__file__).resolve().parents[1]
FIX = REPO / "fixtures" / "validate"


@pytest.fixture
def ik_dir(tmp_path, monkeypatch):
    for f in ("minimal.osim", "trial.trc", "ik_setup.xml"):
        shutil.copy(FIX / f, tmp_path / f)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _edit_trc(path: Path, units=None, time_row=None, time_value=None) -> None:
    lines = path.read_text().split("\n")
    if units is not None:
        v = lines[2].split("\t")
        v[4] = units
        lines[2] = "\t".join(v)
    if time_row is not None:
        r = lines[6 + time_row].split("\t")      # data start on line 7 (a blank line 6)
        r[1] = time_value
        lines[6 + time_row] = "\t".join(r)
    path.write_text("\n".join(lines))


# ---------------------------------------------------------------- 1
def test_print_setup_never_overwrites_an_existing_file(ik_dir, capsys):
    from osimlite.refine.__main__ import main
    before = (ik_dir / "minimal.osim").read_bytes()
    assert main(["--print-setup", "minimal.osim"]) == 2
    assert (ik_dir / "minimal.osim").read_bytes() == before
    err = capsys.readouterr().err
    assert "minimal.osim: refusing to overwrite an existing file" in err
    assert main(["--print-setup", "new_setup.xml"]) == 0
    assert "<MarkerRefinementTool" in (ik_dir / "new_setup.xml").read_text()


# ---------------------------------------------------------------- 2
def test_units_mm_data_declared_m_is_refused_by_ik_with_the_validators_message(ik_dir, capsys):
    from osimlite.ik.__main__ import main
    from osimlite.validate import validate_paths
    _edit_trc(ik_dir / "trial.trc", units="m")
    found = [f for f in validate_paths(["trial.trc"]) if f.rule == "OSL751"]
    assert [f.severity for f in found] == ["error"]
    assert main(["ik_setup.xml", "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: trial.trc:3: Units: ") and "[OSL751]" in err
    assert found[0].message in err                       # the validator's very message
    assert not (ik_dir / "trial_ik.mot").exists()


def test_units_milder_mismatch_is_a_warning_for_tools_and_validator():
    from osimlite.formats.checks import units_issues
    P = np.full((4, 3, 3), np.nan)
    P[:, 0] = [0.0, 0.0, 0.0]
    P[:, 1] = [20.0, 0.0, 0.0]               # a 20 m cloud declared in m: warning, not error
    P[:, 2] = [0.0, 1.0, 0.0]
    (i,) = units_issues(P, "m", 1.0)
    assert (i.rule, i.severity) == ("OSL751", "warning")
    assert units_issues(P / 10, "m", 1.0) == []             # 2 m: fine


def test_one_rule_table_for_tools_and_validator():
    from osimlite.formats.checks import FILE_RULES
    from osimlite.validate.findings import RULES
    for r in FILE_RULES:
        assert RULES[r.id] is r


# ---------------------------------------------------------------- 3
def test_time_going_backwards_is_refused_by_ik(ik_dir, capsys):
    from osimlite.ik.__main__ import main
    from osimlite.validate import validate_paths
    _edit_trc(ik_dir / "trial.trc", time_row=10, time_value="0.01")
    (v,) = [f for f in validate_paths(["trial.trc"]) if f.rule == "OSL803"]
    assert main(["ik_setup.xml", "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: trial.trc:{v.line}: Time: {v.message} [OSL803] (python -m osimlite.validate reports the " \
                  "same; check=False reads the file anyway)"
    assert v.line == 17 and not (ik_dir / "trial_ik.mot").exists()


def test_every_error_of_one_marker_file_in_one_message(tmp_path):
    from osimlite.formats.markers import read_markers
    p = tmp_path / "trial.trc"
    shutil.copy(FIX / "trial.trc", p)
    _edit_trc(p, units="m", time_row=10, time_value="0.01")
    with pytest.raises(ReadError) as e:
        read_markers(p)
    assert "2 errors" in str(e.value) and "[OSL751]" in str(e.value) and "[OSL803]" in str(e.value)
    assert read_markers(p, check=False).n_frames == 30


# ---------------------------------------------------------------- 4
def test_subject_folder_skips_non_ik_setups_with_a_note(tmp_path):
    from osimlite.refine.setup import TEMPLATE
    from osimlite.refine.subject import find_subject_setups, tool_element
    for k in (1, 2):
        shutil.copy(FIX / "ik_setup.xml", tmp_path / f"T{k}_IK_Settings.xml")
    (tmp_path / "S01_refine.xml").write_text(TEMPLATE)       # mentions <InverseKinematicsTool> in a comment
    assert tool_element(tmp_path / "S01_refine.xml") == "MarkerRefinementTool"
    for spec in (tmp_path, str(tmp_path / "*.xml")):
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            found = find_subject_setups(spec)
        assert [p.name for p in found] == ["T1_IK_Settings.xml", "T2_IK_Settings.xml"]
        assert any("skipped 1 file(s) that are not IK setups" in str(x.message) and
                   "S01_refine.xml (<MarkerRefinementTool>)" in str(x.message) for x in w)


# ---------------------------------------------------------------- 5
def test_convert_refuses_a_joint_angle_motion(shared, tmp_path, capsys):
    from osimlite.convert.__main__ import main
    mot = shared / "price2019/S01/reference/opensim-4.6/manual/S01_PSF_T06_ik.mot"
    assert main([str(mot), str(tmp_path / "x.trc")]) == 2
    err = capsys.readouterr().err
    assert "expected a marker table" in err and "pelvis_tilt" in err and "motion of coordinates" in err
    assert not (tmp_path / "x.trc").exists()


def test_marker_table_rate_is_the_rate_not_its_round_off(tmp_path):
    from osimlite.formats.markers import read_markers, table_rate
    from osimlite.formats.storage import write_sto
    import pandas as pd
    t = np.round(0.42917 + np.arange(267) / 240.0, 5)               # 5 decimals, as OpenSim writes time
    df = pd.DataFrame({"time": t, **{f"M{k}_t{a}": np.full(267, 0.1 * k + (a == 'y')) for k in range(3)
                                     for a in "xyz"}})
    write_sto(tmp_path / "m.sto", df, "Model Marker Locations from IK")
    assert (len(t) - 1) / (t[-1] - t[0]) != 240.0
    assert read_markers(tmp_path / "m.sto").rate == 240.0
    assert table_rate(np.arange(100) / 59.94) == 59.94               # NTSC is not rounded to 60
