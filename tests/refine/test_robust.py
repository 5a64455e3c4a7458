"""Every subject runs (issue 22, item 0): the numerical guards of the gradient search, the
exit code of a numerical failure, and the amputee workflow on variants of A01 that a user
writes for another subject (extra IK tasks for markers the model lacks, a longer marker list
with locks on unsearched markers, another flexion frame, the stage-1 null-space socket).

The A01 variants run on a short window of the refinement stride (0.3 s, 72 frames) so that
the whole file stays within a few seconds."""
from __future__ import annotations

import json
import re
import warnings

import numpy as np
import pytest

import osimlite
from osimlite import demo
from osimlite.cli import EXIT_FAILED
from osimlite.errors import NumericalError
from osimlite.ik.problem import IKWarning, build_problem
from osimlite.refine import refine_markers
from osimlite.refine.__main__ import main as refine_main
from osimlite.refine.markers import evaluate_trials
from osimlite.refine.objective import TrialTerm
from osimlite.refine.problem import NumericalWarning, Trial
from tests.conftest import REPO, SHARED, requires_shared

DEMO_SETUP = demo.DEMO_DIR / "demo_walk_IK_Setup.xml"
DEMO_MARKERS = ["R.Thigh.Upper.Ant", "R.Heel", "L.Heel"]
A01 = SHARED / "lapre2017" / "A01"
EXAMPLES = REPO / "docs" / "examples"
ABSENT = ["PROS_LAT_ANT", "PROS_LAT_POST", "PROS_MED_POST"]


def _demo_model():
    return osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")


def _patch_gradient(monkeypatch, spoil):
    """TrialTerm.gradient with ``spoil(call, f, g) -> (f, g)`` applied to its output."""
    real = TrialTerm.gradient
    calls = [0]

    def fake(self, params, Z=None):
        f, g = real(self, params, Z)
        calls[0] += 1
        return spoil(calls[0], f, g)
    monkeypatch.setattr(TrialTerm, "gradient", fake)
    return calls


# ------------------------------------------------------------------ numerical guards
def test_an_overflowing_gradient_is_rejected_not_followed(monkeypatch):
    """The symptom of issue 22's subject G: the gradient L-BFGS-B gets overflows (there in the
    radial chain rule of the bound, x·g beyond 1e308; here constructed at the source). Unguarded, the next step is NaN and the run ends
    with a bad-input error about a marker location; guarded, the step is rejected, the search
    shrinks and ends at a finite point at least as good as the start, with a warning saying why."""
    def spoil(call, f, g):
        return (f, g * 1e306) if call in (3, 4) else (f, g)
    calls = _patch_gradient(monkeypatch, spoil)
    with pytest.warns(NumericalWarning, match="gradient is not finite"):
        res = refine_markers(_demo_model(), DEMO_SETUP, markers=DEMO_MARKERS, locked=(), tilt_weight=0)
    assert calls[0] > 5                                     # it went on after the rejected steps
    assert all(np.isfinite(res.model.marker(m).location).all() for m in DEMO_MARKERS)
    assert np.isfinite(res.objective_final) and res.objective_final < res.objective_initial
    assert any("step rejected" in w for w in res.warnings)
    assert any("step rejected" in ln for ln in res.log)


def test_a_search_that_only_meets_nan_stops_at_its_best_finite_point(monkeypatch):
    def spoil(call, f, g):
        return (f, g) if call <= 2 else (np.nan, g)
    _patch_gradient(monkeypatch, spoil)
    with pytest.warns(NumericalWarning, match="stopped at the best finite point"):
        res = refine_markers(_demo_model(), DEMO_SETUP, markers=DEMO_MARKERS, locked=(), tilt_weight=0)
    assert np.isfinite(res.objective_final) and res.objective_final <= res.objective_initial
    assert all(np.isfinite(res.model.marker(m).location).all() for m in DEMO_MARKERS)


def test_a_numerical_failure_exits_1_and_says_so(monkeypatch, demo_dir, capsys):
    """A non-finite objective at the start (nothing finite to keep) is a NumericalError: exit 1
    with a message that names a numerical failure, not an input error (exit 2)."""
    real = TrialTerm.evaluate

    def nan_eval(self, Z=None):
        v = real(self, Z)
        v.total = float("nan")
        return v
    monkeypatch.setattr(TrialTerm, "evaluate", nan_eval)
    with pytest.raises(NumericalError, match="numerical failure"):
        refine_markers(_demo_model(), DEMO_SETUP, markers=DEMO_MARKERS, locked=(), tilt_weight=0)
    assert refine_main([str(demo_dir / "demo_refine_setup.xml"), "-q"]) == EXIT_FAILED
    err = capsys.readouterr().err
    assert "numerical failure, not an input error" in err and "must be finite" not in err
    assert not (demo_dir / "demo_refined.osim").exists()   # no output from a failed run


# ------------------------------------------------------------------ the amputee workflow, generalised
def _ik_setup_with_absent_tasks(dst):
    """A01's refinement-stride IK setup with tasks for three markers neither the model nor the
    TRC has (subject H's case), paths made absolute."""
    src = A01 / "ik_setup" / "A01_PREF_T0015_IK_Settings.xml"
    text = src.read_text().replace("../", f"{A01.as_posix()}/")
    extra = "".join(f'<IKMarkerTask name="{n}"><apply>true</apply><weight>10</weight></IKMarkerTask>'
                    for n in ABSENT)
    text = text.replace('<IKMarkerTask name="R_AC">', extra + '<IKMarkerTask name="R_AC">', 1)
    out = dst / "H_like_IK_Settings.xml"
    out.write_text(text)
    return out


@requires_shared
def test_tasks_for_markers_the_model_lacks_are_ignored_as_ik_ignores_them(tmp_path):
    setup = _ik_setup_with_absent_tasks(tmp_path)
    model = osimlite.read_model(A01 / "models" / "A01_Left_TTAmp_SR1_scaled.osim")
    tr = Trial.from_setup(setup, time_range=(0.0, 0.1))
    with warnings.catch_warnings(record=True) as ik_w:
        warnings.simplefilter("always")
        build_problem(model, tr.markers, tr.marker_weights, tr.coordinate_tasks, tr.time_range)
    ik_text = [str(w.message) for w in ik_w if "not in the model" in str(w.message)]
    assert ik_text == [f"marker tasks name markers not in the model (ignored): {', '.join(ABSENT)}"]
    with pytest.warns(IKWarning) as rec:
        res = refine_markers(model, [tr], markers=["R_TOE"], locked=(), tilt_weight=10)
    ours = [str(w.message) for w in rec if "not in the model" in str(w.message)]
    assert ours == [f"{setup}: fitted trial {tr.name!r}: {ik_text[0]}"]   # IK's words, with the setup file
    # the same fit as without those tasks
    plain = Trial.from_setup(A01 / "ik_setup" / "A01_PREF_T0015_IK_Settings.xml", time_range=(0.0, 0.1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = refine_markers(model, [plain], markers=["R_TOE"], locked=(), tilt_weight=10)
    assert np.allclose(res.displacements["R_TOE"], ref.displacements["R_TOE"], atol=1e-9)


def _window_setup(src, dst, name, window="0 0.3", **replace):
    """An example stage setup on a short window of the refinement stride, no validation
    trials, ../shared/data paths pointing at SHARED and outputs in ``dst``."""
    text = src.read_text().replace("../shared/data/", f"{SHARED.as_posix()}/")
    text = re.sub(r"<validation_trials>.*?</validation_trials>", "", text, flags=re.S)
    for a, b in replace.items():
        text = text.replace(a, b)
    text = re.sub(r"<trials>\s*<ik_setup_file>(.*?)</ik_setup_file>\s*</trials>",
                  rf'<trials><Trial name="T0015w"><ik_setup_file>\1</ik_setup_file>'
                  rf"<time_range>{window}</time_range></Trial></trials>", text, flags=re.S)
    out = dst / name
    out.write_text(text)
    return out


@requires_shared
def test_both_stages_run_on_a_subject_written_from_the_docs(tmp_path, capsys):
    """Stage 1 with IK tasks for absent markers, a longer marker list (a marker without an
    applied task), locks on markers that are not searched, the free 6-DOF socket (the IK null
    space); stage 2 with the flexion penalty at another frame. Both exit 0, warn about what
    they ignore, write finite models, and improve the fitted window."""
    ik = _ik_setup_with_absent_tasks(tmp_path)
    s1 = _window_setup(EXAMPLES / "A01_stage1.xml", tmp_path, "G_stage1.xml", **{
        f"{SHARED.as_posix()}/lapre2017/A01/ik_setup/A01_PREF_T0015_IK_Settings.xml": str(ik),
        "R_AC L_AC": "R_AC R_GT L_AC",                                   # R_GT has no applied task
        "<lock>L_HEEL_SUP y</lock>": "<lock>L_HEEL_SUP y</lock> <lock>R_IC x</lock> <lock>R_IC y</lock> "
                                     "<lock>R_IC z</lock>",              # R_IC is not searched
        "<max_marker_displacement>0.1</max_marker_displacement>": ""})  # the default safeguards only
    s2 = _window_setup(EXAMPLES / "A01_stage2.xml", tmp_path, "G_stage2.xml",
                       **{"<frames>39</frames>": "<frames>20</frames>"})
    assert refine_main([str(s1), str(s2), "-q"]) == 0
    err = capsys.readouterr().err
    assert f"not in the model (ignored): {', '.join(ABSENT)}" in err
    assert "locks on markers that are not searched have no effect: R_IC" in err
    assert "cannot move" in err and "R_GT" in err
    rep1 = json.loads((tmp_path / "A01_stage1_refine_report.json").read_text())
    rep2 = json.loads((tmp_path / "A01_stage2_refine_report.json").read_text())
    for rep in (rep1, rep2):
        assert np.isfinite(rep["objective_final"]) and rep["objective_final"] < rep["objective_initial"]
        assert rep["after"][0]["rms_mm"] < rep["before"][0]["rms_mm"]
    assert rep1["after"][0]["rms_mm"] < 0.5 * rep1["before"][0]["rms_mm"]
    m2 = osimlite.read_model(tmp_path / "A01_stage2_refined.osim")
    assert all(np.isfinite(m2.marker(n).location).all() for n in m2.marker_names)
    # the stage-1 model scored on the window by a fresh IK equals its report
    m1 = osimlite.read_model(tmp_path / "A01_stage1_refined.osim")
    for n in ("mtp_angle_r", "foot_flex", "knee_angle_l", "socket_tx", "socket_ty", "socket_tz", "socket_flexion",
              "socket_adduction", "socket_rotation"):
        m1.coordinate(n).locked = False
    tr = Trial.from_setup(ik, time_range=(0.0, 0.3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (st,) = evaluate_trials(m1, [tr])
    assert abs(st.rms_mm - rep1["after"][0]["rms_mm"]) < 0.01
