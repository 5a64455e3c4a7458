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
from tests.conftest import oracle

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


# ---------------------------------------------------------------- 6
def test_subject_mode_default_locks_are_the_papers(shared, monkeypatch):
    """--subject without a setup locks Sternum and both ASIS (x, y, z), as Price et al. did."""
    import osimlite
    from osimlite.refine import subject as sub
    from osimlite.refine.subject import PAPER_LOCKS, default_locks
    m = osimlite.read_model(shared / "price2019/S01/models/S01_RRA_Model_newmass.osim")
    assert default_locks(m) == list(PAPER_LOCKS) and len(PAPER_LOCKS) == 9
    seen = {}

    class Stop(Exception):
        pass

    def fake(model, fit, **kw):
        seen.update(kw)
        raise Stop
    monkeypatch.setattr("osimlite.refine.markers.refine_markers", fake)
    with pytest.raises(Stop):
        sub.refine_subject(shared / "price2019/S01/ik_setup", model=m)
    assert seen["locked"] == list(PAPER_LOCKS)
    from osimlite.refine.tool import run_subject
    with pytest.raises(Stop):
        run_subject(shared / "price2019/S01/ik_setup", output="/nonexistent/x.osim")
    assert seen["locked"] == list(PAPER_LOCKS)


def test_large_joint_angle_changes_are_reported(shared):
    """The paper's own refined S02 model moves pelvis tilt ~5.9 deg and hip flexion ~6 deg on average:
    over the root joint's 2.5 deg threshold (the hip's 7.5 deg is not reached); a model against
    itself changes nothing."""
    import osimlite
    from osimlite.refine.problem import Trial
    from osimlite.refine.subject import coordinate_changes, find_subject_setups, large_angle_changes
    setups = find_subject_setups(shared / "price2019/S02/ik_setup")[:5]
    trials = [Trial.from_setup(p) for p in setups]
    m0 = osimlite.read_model(shared / "price2019/S02/models/S02_RRA_Model_newmass.osim")
    m1 = osimlite.read_model(shared / "price2019/S02/models/S02_no-amp_ALLBODY_auto_marker_place_10tilt_lockedasis.osim")
    assert max(coordinate_changes(m0, m0, trials[:1]).values()) == 0
    ch = coordinate_changes(m0, m1, trials)
    assert 4 < ch["pelvis_tilt"] < 8 and "knee_angle_r" in ch and "pelvis_tx" not in ch
    big = large_angle_changes(m0, ch)
    assert "pelvis_tilt" in big and all(v > 2.5 for v in big.values())
    assert not large_angle_changes(m0, {"pelvis_tilt": 1.0, "hip_flexion_r": 7.0, "mtp_angle_r": 5.7})


# ---------------------------------------------------------------- 7
def test_worse_trial_rule_considers_the_peak_error():
    """Issue 23's trial: RMS 9.29 -> 8.83 mm but peak 30.7 -> 38.9 mm is worse; small peak noise is not."""
    from osimlite.refine.validation import TrialCheck
    c = TrialCheck("S01_M20_T03", "validation", 9.29, 8.83, 19.4, 33.4, None, 30.7, 38.9)
    assert c.worse and "peak error 30.7 -> 38.9 mm" in c.worse_reason and "RMS" not in c.worse_reason
    assert not TrialCheck("t", "validation", 9.29, 8.83, 19.4, 21.0, None, 30.7, 34.0).worse    # +3.3 mm
    assert not TrialCheck("t", "validation", 9.29, 8.83, 19.4, 21.0, None, 60.0, 70.0).worse    # +17 %
    assert TrialCheck("t", "fitted", 9.0, 9.1, 19.4, 19.0, None, 30.0, 30.0).worse               # RMS up
    d = c.as_dict()
    assert d["peak_before_mm"] == 30.7 and d["worse"] and d["worse_reason"]


def test_max_figures_are_named_for_what_they_are(ik_dir, capsys):
    from osimlite.ik.__main__ import main
    assert main(["ik_setup.xml"]) == 0
    out = capsys.readouterr().out
    assert "marker RMS mean " in out and " mm (peak " in out and "max error mean " in out
    assert "(max " not in out


# ---------------------------------------------------------------- 8
class _FakeTTY:
    def __init__(self):
        self.text = []

    def isatty(self):
        return True

    def write(self, s):
        self.text.append(s)

    def flush(self):
        pass


def test_progress_bar_on_a_terminal_only_and_visible_in_a_bare_pty(monkeypatch):
    import os
    import sys
    from osimlite.cli import progress_bar
    assert progress_bar(False, "x") is None                  # -q
    monkeypatch.setattr(sys, "stderr", _FakeTTY())
    monkeypatch.setattr("shutil.get_terminal_size", lambda fallback=(80, 24): os.terminal_size((0, 0)))
    bar = progress_bar(True, "refine (gradient)", unit="eval", delay=0)
    assert (bar.ncols, bar.nrows) == (80, 24)                # a 0 x 0 pty: tqdm would hide the bar
    bar.update(3)
    bar.close()
    assert "refine (gradient): 3eval" in "".join(sys.stderr.text)
    monkeypatch.setattr(sys, "stderr", open(os.devnull, "w"))  # not a terminal
    assert progress_bar(True, "x") is None


def test_ik_verbose_lines_files_written_and_plot(ik_dir, capsys):
    import re
    from osimlite.ik.__main__ import main
    assert main(["ik_setup.xml", "-v", "--plot", "--marker-locations"]) == 0
    lines = capsys.readouterr().out.strip().split("\n")
    frames = [ln for ln in lines if ln.startswith("Frame ")]
    assert len(frames) == 25                                   # 0..0.4 s at 60 Hz
    pat = r"Frame (\d+) \(t = ([-\d.e]+)\):\t total squared error = ([-\d.e]+), marker error: RMS = ([-\d.e]+), " \
          r"max = ([-\d.e]+) \((\S+)\)"
    m = re.fullmatch(pat, frames[0])
    assert m and m.group(1) == "0" and float(m.group(2)) == 0.0
    assert lines[-1] == ("wrote trial_ik.mot, trial_ik_marker_errors.sto, trial_ik_per_marker_errors.sto, "
                         "trial_ik_model_marker_locations.sto, trial_ik.png")
    assert (ik_dir / "trial_ik.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_command(ik_dir, capsys):
    from osimlite.__main__ import main
    assert main(["ik", "ik_setup.xml", "-q"]) == 0
    assert main(["plot", "trial_ik.mot", "-o", "p.png"]) == 0
    assert (ik_dir / "p.png").stat().st_size > 10_000
    assert main(["plot", "trial_ik.mot", "-o", "trial_ik.mot"]) == 2      # never over the input


# ---------------------------------------------------------------- 9
def _bad_weights(ik_dir) -> Path:
    text = (ik_dir / "ik_setup.xml").read_text()
    lines = text.split("\n")
    w = [i for i, ln in enumerate(lines) if "<weight>" in ln][:2]
    lines[w[0]] = lines[w[0]].replace("<weight>", "<weight>2O").split("2O")[0] + "2O</weight>"
    lines[w[1]] = lines[w[1]].split("<weight>")[0] + "<weight>abc</weight>"
    (ik_dir / "bad_weight.xml").write_text("\n".join(lines))
    return ik_dir / "bad_weight.xml"


def test_ik_and_validator_name_the_same_lines_and_every_error(ik_dir, capsys):
    from osimlite.ik.__main__ import main
    from osimlite.validate import validate_paths
    _bad_weights(ik_dir)
    found = [f for f in validate_paths(["bad_weight.xml"]) if f.rule == "OSL901"]
    assert len(found) == 2
    assert main(["bad_weight.xml", "-q"]) == 2
    err = capsys.readouterr().err.strip()
    a, b = found
    assert err.startswith(f"error: bad_weight.xml:{a.line}: {a.element}: expected a number, got '2O'; and line "
                          f"{b.line}: {b.element}: expected a number, got 'abc' (2 errors)")
    assert a.element.endswith("/weight") and "expected a number, got '2O'" in a.message


def test_refine_setup_reports_every_error_and_close_matches(tmp_path, monkeypatch, capsys):
    from tests.conftest import copy_demo
    from osimlite.refine.__main__ import main
    d = copy_demo(tmp_path)
    monkeypatch.chdir(d)
    src = (d / "demo_refine_setup.xml").read_text()
    (d / "bad.xml").write_text(src.replace("<tilt_weight>0</tilt_weight>", "<tilt_weight>1O</tilt_weight>\n"
                                           "<step_size>x</step_size>\n<early_stopping>yes</early_stopping>"))
    assert main(["bad.xml", "-q"]) == 2
    err = capsys.readouterr().err
    assert "bad.xml:10: /MarkerRefinementTool/tilt_weight: expected a number, got '1O'" in err
    assert "line 11: /MarkerRefinementTool/step_size" in err and "line 12: /MarkerRefinementTool/early_stopping" in err
    assert "(3 errors)" in err
    (d / "lock.xml").write_text(src.replace("<tilt_weight>0</tilt_weight>", "<tilt_weight>0</tilt_weight>\n"
                                            "<locked_marker_coordinates><lock>R.Thigh.Uper.Ant x</lock>\n"
                                            "<lock>R.Thigh.Upper.Ant w</lock></locked_marker_coordinates>"))
    assert main(["lock.xml", "-q"]) == 2
    err = capsys.readouterr().err
    assert "lock.xml:11: /MarkerRefinementTool/locked_marker_coordinates/lock: locked entry 'R.Thigh.Uper.Ant x': " \
           "expected a marker or a joint of the model, got 'R.Thigh.Uper.Ant' (did you mean 'R.Thigh.Upper.Ant'?)" in err
    assert "and line 12:" in err and "expected axis x, y or z, got 'w'" in err


def test_time_range_outside_the_data_names_the_setup(ik_dir, capsys):
    from osimlite.ik.__main__ import main
    text = (ik_dir / "ik_setup.xml").read_text()
    (ik_dir / "tr.xml").write_text(text.replace("<time_range>0 0.4</time_range>", "<time_range>5 6</time_range>"))
    assert main(["tr.xml", "-q"]) == 2
    assert capsys.readouterr().err.strip() == (
        "error: tr.xml:43: /InverseKinematicsTool/time_range: expected a time range overlapping the marker data "
        "(0..0.48333 s in trial.trc), got 5..6 s")


# ---------------------------------------------------------------- 10
def test_every_fault_of_one_trc_is_reported(tmp_path):
    """Units, two short rows, time going back and a row with extra tabs: five findings, each with its line."""
    from osimlite.validate import validate_paths
    p = tmp_path / "trial.trc"
    shutil.copy(FIX / "trial.trc", p)
    _edit_trc(p, units="m")
    lines = p.read_text().split("\n")
    lines[9] = "\t".join(lines[9].split("\t")[:-4])           # line 10: 4 fields short
    lines[14] = "\t".join(lines[14].split("\t")[:-7])         # line 15
    r = lines[20].split("\t"); r[1] = "0.001"; lines[20] = "\t".join(r)      # line 21: time back
    lines[25] = lines[25].rstrip("\t") + "\t\t\t"             # line 26: extra tabs
    p.write_text("\n".join(lines))
    got = sorted((f.rule, f.severity, f.line) for f in validate_paths([str(p)]) if f.severity != "info")
    assert got == [("OSL751", "error", 3), ("OSL801", "error", 10), ("OSL801", "error", 15),
                   ("OSL802", "error", 26), ("OSL803", "error", 21)]


def test_a_parent_body_typo_is_one_error_not_a_cascade(tmp_path):
    from osimlite.validate import validate_paths
    text = (FIX / "minimal.osim").read_text()
    assert "<socket_parent_frame>pelvis_offset</socket_parent_frame>" in text
    p = tmp_path / "typo.osim"
    p.write_text(text.replace("<socket_parent_frame>pelvis_offset</socket_parent_frame>",
                              "<socket_parent_frame>pelvis_ofset</socket_parent_frame>", 1))
    errors = [f for f in validate_paths([str(p)]) if f.severity == "error"]
    assert [f.rule for f in errors] == ["OSL201"], [(f.rule, f.message) for f in errors]
    assert "not connected to ground" in errors[0].message and "not reported again as OSL302" in errors[0].message


def test_every_tool_applies_the_file_level_checks(ik_dir, tmp_path, capsys):
    """convert and refine read marker files through the same checks as IK (read_markers)."""
    from osimlite.convert.__main__ import main as convert
    from osimlite.refine.problem import Trial
    from osimlite.refine.validation import score_trials
    import osimlite
    _edit_trc(ik_dir / "trial.trc", time_row=10, time_value="0.01")
    assert convert(["trial.trc", "out.trc"]) == 2
    assert "[OSL803]" in capsys.readouterr().err and not (ik_dir / "out.trc").exists()
    with pytest.raises(ReadError, match="OSL803"):
        score_trials(osimlite.read_model(ik_dir / "minimal.osim"), [Trial.from_setup(ik_dir / "ik_setup.xml")])


def test_never_observed_marker_is_a_warning_for_tools_and_validator(tmp_path):
    from osimlite.formats.markers import read_markers
    from osimlite.validate import validate_paths
    p = tmp_path / "trial.trc"
    lines = (FIX / "trial.trc").read_text().split("\n")
    for k in range(6, len(lines)):
        r = lines[k].split("\t")
        if len(r) > 8:
            r[5:8] = ["", "", ""]                       # SACR empty in every row
            lines[k] = "\t".join(r)
    p.write_text("\n".join(lines))
    (v,) = [f for f in validate_paths([str(p)]) if f.rule == "OSL804"]
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        read_markers(p)
    assert [str(x.message) for x in w] == [f"{p}:4: SACR: {v.message} [OSL804]"]


@oracle
def test_verbose_lines_are_opensims_log_lines(ik_dir, capsys):
    """``ik -v`` prints OpenSim 4.6's own per-frame log lines: same frames, times and worst markers, the
    same number format; the values differ as the two solutions do (osimlite solves the weighted problem to
    its optimum, OpenSim to accuracy 1e-5; the logged RMS is unweighted): within 0.2 mm on this fixture."""
    import re
    import subprocess
    import sys
    proc = subprocess.run([sys.executable, "-c", "import opensim as o; o.InverseKinematicsTool('ik_setup.xml').run()"],
                          cwd=ik_dir, capture_output=True, text=True, timeout=300)
    theirs = [ln.split("] ", 1)[1] for ln in (proc.stdout + proc.stderr).splitlines() if "] Frame " in ln]
    from osimlite.ik.__main__ import main
    assert main(["ik_setup.xml", "-v", "--output", "ours.mot", "--results-dir", "ours"]) == 0
    ours = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("Frame ")]
    assert len(ours) == len(theirs) == 25
    pat = re.compile(r"Frame (\d+) \(t = (\S+)\):\t total squared error = (\S+), marker error: RMS = (\S+), "
                     r"max = (\S+) \((\S+)\)")
    for a, b in zip(ours, theirs):
        ma, mb = pat.fullmatch(a), pat.fullmatch(b)
        assert ma and mb, (a, b)
        assert ma.group(1, 2) == mb.group(1, 2)                       # frame row and time text
        assert abs(float(ma.group(4)) - float(mb.group(4))) < 2e-4       # m; the weighted optima differ
