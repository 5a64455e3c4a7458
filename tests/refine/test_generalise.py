"""Refinement that generalises (issue 9), on every Price subject in the shared data.

The default gradient refinement of one trial with the paper's settings, scored by osimlite's
IK on all 15 trials against the paper's refined model (1 mm search) scored the same way:
refinement-trial RMS reduction ≥ the paper's − 1 point, mean over the other 14 ≥ the paper's
− 1 point, no marker moved more than 85 mm, and no trial worse than with the manual model —
except where the paper's own refined model is worse on that trial too (S01: three trials whose
upper-body posture differs from the refinement trial's), and then by less: docs/refine.md ("Why one
trial cannot avoid S01's worse trials") shows that on S01 no model refined on S01_PSF_T06 can keep
M20_T03 from getting worse and still reach the refinement-trial target.
The subject mode: mean over all 15 trials ≥ the paper's + 3 points, no trial worse.
One oracle test: OpenSim 4.6's IK gives our RMS on the refined models to 0.1 mm.
Runs are shared between tests (module-scoped cache): one default run and one subject run
per subject.
"""
from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

import osimlite
from osimlite.ik.problem import IKWarning
from osimlite.refine import RefineError, Trial, evaluate_trials, refine_markers, refine_subject
from osimlite.refine.__main__ import main as refine_main
from osimlite.refine.subject import choose_fit_trials, condition_of, find_subject_setups
from tests.conftest import SHARED, oracle, requires_shared
from tests.oracle_util import run_opensim

SUBJECTS = sorted(p.name for p in (SHARED / "price2019").glob("S*") if (p / "manifest.json").exists()) \
    if SHARED.is_dir() else []
PAPER = {"S01": (39.3, 21.3), "S02": (45.1, 28.3)}  # the numbers for the paper's refined models
_CACHE: dict = {}


def _case(subject):
    if subject in _CACHE:
        return _CACHE[subject]
    base = SHARED / "price2019" / subject
    man = json.loads((base / "manifest.json").read_text())
    rf = man["refinement"]
    ref_setup = base / rf["ik_setup"]
    setups = sorted((base / "ik_setup").glob("*_IK_Settings.xml"))
    others = [s for s in setups if s.resolve() != ref_setup.resolve()]
    model = osimlite.read_model(base / rf["input_model"])
    paper_model = osimlite.read_model(base / man["models"]["refined_1mm"]["file"])
    paper = evaluate_trials(paper_model, [Trial.from_setup(s) for s in [ref_setup] + others])
    _CACHE[subject] = c = dict(base=base, man=man, rf=rf, ref_setup=ref_setup, others=others, model=model,
                               paper={s.name: s.rms_mm for s in paper})
    return c


def _reductions(res):
    return {c.trial: c.change_percent for c in res.validation.trials}


def _paper_reductions(case, res):
    return {c.trial: 100 * (c.rms_before_mm - case["paper"][c.trial]) / c.rms_before_mm for c in res.validation.trials}


@pytest.fixture(scope="module", params=SUBJECTS)
def default_run(request):
    """The paper's settings, default method and safeguards; the other 14 trials only scored."""
    case = _case(request.param)
    key = ("default", request.param)
    if key not in _CACHE:
        rf = case["rf"]
        with _ignore():
            _CACHE[key] = refine_markers(case["model"], case["ref_setup"], markers=rf["markers_refined_in_search_order"],
                                         locked=rf["locked_marker_coordinates"], tilt_weight=rf["pelvis_tilt_weight"],
                                         evaluation_trials=case["others"])
    return request.param, case, _CACHE[key]


@pytest.fixture(scope="module", params=SUBJECTS)
def subject_run(request):
    case = _case(request.param)
    key = ("subject", request.param)
    if key not in _CACHE:
        rf = case["rf"]
        with _ignore():
            _CACHE[key] = refine_subject(case["base"] / "ik_setup", locked=rf["locked_marker_coordinates"],
                                         tilt_weight=rf["pelvis_tilt_weight"])
    return request.param, case, _CACHE[key]


class _ignore:
    def __enter__(self):
        import warnings
        self._cm = warnings.catch_warnings()
        self._cm.__enter__()
        warnings.simplefilter("ignore")

    def __exit__(self, *exc):
        return self._cm.__exit__(*exc)


@requires_shared
def test_default_gradient_generalises(default_run):
    subject, case, res = default_run
    ours, theirs = _reductions(res), _paper_reductions(case, res)
    trial = case["rf"]["trial"]
    others = [n for n in ours if n != trial]
    assert len(others) == 14
    assert ours[trial] >= theirs[trial] - 1.0, f"refinement trial: {ours[trial]:.1f} % vs paper {theirs[trial]:.1f} %"
    mo, mp = np.mean([ours[n] for n in others]), np.mean([theirs[n] for n in others])
    assert mo >= mp - 1.0, f"other 14 trials: {mo:.1f} % vs paper {mp:.1f} %"
    moves = {k: np.linalg.norm(d) * 1000 for k, d in res.displacements.items()}
    assert max(moves.values()) <= 85.0, f"largest move {max(moves, key=moves.get)} {max(moves.values()):.1f} mm"
    for n in ours:  # no trial worse than the manual model, unless the paper's model is worse there too (and more)
        assert ours[n] >= min(0.0, theirs[n]), f"{n}: {ours[n]:+.1f} % (paper {theirs[n]:+.1f} %)"
    # every worse trial is flagged: RMS up, or (issue 23) the peak error up > 5 mm and > 20 %
    peak = {c.trial for c in res.validation.trials if c.peak_worse}
    worse = [n for n in ours if ours[n] < 0 or n in peak]
    assert sorted(res.worse_trials) == sorted(worse)
    if subject == "S01":    # measured: the default's RMS-worse three, and P20_T21 by its peak (21.1 -> 30.3 mm)
        assert sorted(worse) == ["S01_M20_T03", "S01_P20_T04", "S01_P20_T17", "S01_P20_T21"]
    rep = res.report()
    assert rep["n_worse_trials"] == len(worse) and rep["validation"]["status"] == "not validated"
    if subject in PAPER:  # our scoring of the paper's model reproduces the numbers
        assert abs(theirs[trial] - PAPER[subject][0]) < 0.5
        assert abs(np.mean([theirs[n] for n in others]) - PAPER[subject][1]) < 0.5
    if subject == "S01":  # a deeper objective than the paper's search (OpenSim-based, 5 mm)
        summary = json.loads((case["base"] / "reference/pattern-search-opensim-4.6/threshold_5mm_summary.json")
                             .read_text())
        assert res.objective_final <= summary["final_objective_best"]


@requires_shared
def test_subject_mode_goal(subject_run):
    subject, case, res = subject_run
    ours, theirs = _reductions(res), _paper_reductions(case, res)
    assert len(ours) == 15
    assert np.mean(list(ours.values())) >= np.mean(list(theirs.values())) + 3.0, \
        f"all 15: {np.mean(list(ours.values())):.1f} % vs paper {np.mean(list(theirs.values())):.1f} %"
    assert not res.worse_trials, res.worse_trials
    sub = res.settings["subject"]
    conds = {condition_of(n) for n in sub["chosen"]}
    assert len(sub["chosen"]) == 3 and len(conds) == 3  # one per condition
    rep = res.report()
    assert rep["validation"]["status"] == "validated" and rep["n_worse_trials"] == 0
    assert len(rep["validation"]["fitted"]) + len(rep["validation"]["validation"]) == 15
    assert rep["validation"]["history"] and rep["validation"]["history"][0]["iteration"] == 0


ORACLE = """
import numpy as np
tool = osim.InverseKinematicsTool({setup!r})
model = osim.Model({model!r})  # kept alive: the tool does not own it
tool.setModel(model)
tool.setResultsDir({out!r})
tool.setOutputMotionFileName({mot!r})
tool.run()
t = osim.TimeSeriesTable({errs!r})
print(json.dumps({{"rms": float(np.array(t.getDependentColumn("marker_error_RMS").to_numpy()).mean())}}))
"""


@requires_shared
@oracle
def test_opensim_ik_agrees_on_the_refined_model(default_run, tmp_path):
    """OpenSim 4.6's IK on our refined model: the same mean RMS as ours within 0.1 mm (the
    refinement trial and one trial of another condition)."""
    subject, case, res = default_run
    out = tmp_path / "refined.osim"
    res.model.save(out)
    checks = {c.trial: c for c in res.validation.trials}
    for setup in [case["ref_setup"], case["others"][0]]:
        name = setup.name.replace("_IK_Settings.xml", "")
        got = run_opensim(ORACLE.format(setup=str(setup), model=str(out), out=str(tmp_path), mot=str(tmp_path / "x.mot"),
                                        errs=str(tmp_path / f"{name}_ik_marker_errors.sto")), cwd=setup.parent)
        assert abs(got["rms"] * 1000 - checks[name].rms_after_mm) <= 0.1, (name, got["rms"] * 1000,
                                                                           checks[name].rms_after_mm)


# ------------------------------------------------------------------ the worse-trial flag
def _setup_xml(model, trial_setup, t_range, validation, extra=""):
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
  <MarkerRefinementTool name="flag">
    <model_file>{model}</model_file>
    <trials><Trial name="short"><ik_setup_file>{trial_setup}</ik_setup_file><time_range>{t_range}</time_range></Trial></trials>
    <validation_trials><ik_setup_file>{validation}</ik_setup_file></validation_trials>
    <locked_marker_coordinates><lock>Sternum x</lock><lock>Sternum y</lock><lock>Sternum z</lock>
      <lock>R.ASIS x</lock><lock>R.ASIS y</lock><lock>R.ASIS z</lock><lock>L.ASIS x</lock><lock>L.ASIS y</lock>
      <lock>L.ASIS z</lock></locked_marker_coordinates>
    {extra}
    <output_model_file>flag_refined.osim</output_model_file>
    <report_file>flag_report.json</report_file>
  </MarkerRefinementTool>
</OpenSimDocument>
"""


@requires_shared
def test_worse_trial_flag_warning_report_and_strict(tmp_path, capsys):
    """A 0.17 s piece of one trial, no prior, no bound, no early stopping: the refined model
    fits that piece's artefact and a held-out trial of another condition gets worse — a
    console warning, a non-zero count in the JSON report and, with --strict, exit code 1."""
    base = SHARED / "price2019" / "S01"
    setup = tmp_path / "flag.xml"
    setup.write_text(_setup_xml(base / "models/S01_RRA_Model_newmass.osim", base / "ik_setup/S01_PSF_T06_IK_Settings.xml",
                                "0.43 0.60", base / "ik_setup/S01_M20_T03_IK_Settings.xml",
                                "<max_marker_move>0</max_marker_move><regularization>0</regularization>"
                                "<early_stopping>false</early_stopping>"))
    rc = refine_main([str(setup), "-q", "--strict"])
    err = capsys.readouterr().err
    assert rc == 1
    assert re.search(r"warning: validation trial S01_M20_T03 got worse", err)
    assert "--strict" in err
    rep = json.loads((tmp_path / "flag_report.json").read_text())
    assert rep["n_worse_trials"] >= 1 and "S01_M20_T03" in rep["worse_trials"]
    val = rep["validation"]["validation"][0]
    assert val["trial"] == "S01_M20_T03" and val["worse"] and val["rms_after_mm"] > val["rms_before_mm"]
    assert rep["validation"]["status"] == "validated"
    assert "WORSE" in (tmp_path / "flag_report.txt").read_text()
    # the same run validated with early stopping (the default): nothing got worse, exit 0 with --strict
    setup.write_text(_setup_xml(base / "models/S01_RRA_Model_newmass.osim", base / "ik_setup/S01_PSF_T06_IK_Settings.xml",
                                "0.43 0.60", base / "ik_setup/S01_M20_T03_IK_Settings.xml",
                                "<max_marker_move>0</max_marker_move><regularization>0</regularization>"))
    assert refine_main([str(setup), "-q", "--strict"]) == 0
    rep = json.loads((tmp_path / "flag_report.json").read_text())
    assert rep["n_worse_trials"] == 0 and rep["validation"]["stopped_early_at"] is not None


# ------------------------------------------------------------------ subject mode plumbing, bad input
def test_choose_fit_trials():
    names = [f"S09_{c}_T{k:02d}" for c in ("PSF", "M20", "P20") for k in (3, 7, 1, 12, 9)]
    picked = [names[i] for i in choose_fit_trials(names)]
    assert sorted(condition_of(n) for n in picked) == ["S09_M20", "S09_P20", "S09_PSF"]
    assert all(n.endswith("T07") for n in picked)  # the middle trial number of each condition
    plain = [f"walk{k}" for k in range(1, 10)]
    assert [plain[i] for i in choose_fit_trials(plain)] == ["walk2", "walk5", "walk8"]  # spread in time
    two = ["a_fast_1", "a_fast_2", "a_fast_3", "a_slow_1", "a_slow_2"]
    assert {condition_of(two[i]) for i in choose_fit_trials(two)} == {"a_fast", "a_slow"}
    with pytest.raises(RefineError, match="n_fit"):
        choose_fit_trials(names, 0)


def _demo_subject(tmp_path):
    """Four trials cut from the demo walk, as a subject's IK setups in tmp_path/subj."""
    from osimlite import demo
    subj = tmp_path / "subj"
    subj.mkdir()
    for f in demo.DEMO_DIR.iterdir():
        if f.is_file():
            shutil.copy2(f, subj / f.name)
    src = (subj / "demo_walk_IK_Setup.xml").read_text()
    (subj / "demo_walk_IK_Setup.xml").unlink()
    for k, (t0, t1) in enumerate([(0.0, 0.3), (0.3, 0.6), (0.6, 0.9), (0.9, 1.2)], start=1):
        text = re.sub(r"<time_range>[^<]*</time_range>", f"<time_range>{t0} {t1}</time_range>", src)
        text = re.sub(r'<InverseKinematicsTool name="[^"]*"', f'<InverseKinematicsTool name="walk_T{k}"', text)
        (subj / f"walk_T{k}_IK_Setup.xml").write_text(text)
    return subj


def test_subject_cli_and_bad_input(tmp_path, capsys):
    subj = _demo_subject(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    rc = refine_main(["--subject", str(subj / "walk_T*_IK_Setup.xml"), "--n-fit", "2", "--lock", "R.Heel x",
                      "--model", str(subj / "demo_manual.osim"), "--output", str(out / "r.osim"),
                      "--report", str(out / "r.json"), "--log", str(out / "r.log"), "-q"])
    assert rc == 0, capsys.readouterr().err
    rep = json.loads((out / "r.json").read_text())
    assert rep["settings"]["subject"]["chosen"] == ["walk_T2", "walk_T4"]  # no conditions: spread in time
    assert len(rep["validation"]["fitted"]) + len(rep["validation"]["validation"]) == 4
    assert rep["validation"]["status"] == "validated" and (out / "r.osim").exists()
    assert "validation:" in (out / "r.log").read_text()
    assert rep["displacements_mm"]["R.Heel"][0] == 0.0
    # the same from a setup file's <subject> (its settings; relative to the setup)
    (subj / "subject_setup.xml").write_text(f"""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000"><MarkerRefinementTool name="s">
  <model_file>demo_manual.osim</model_file><subject>walk_T*_IK_Setup.xml</subject><n_fit_trials>1</n_fit_trials>
  <markers>R.Thigh.Upper.Ant</markers><tilt_weight>0</tilt_weight>
  <report_file>{out / "s.json"}</report_file></MarkerRefinementTool></OpenSimDocument>
""")
    assert refine_main([str(subj / "subject_setup.xml"), "-q"]) == 0
    rep = json.loads((out / "s.json").read_text())
    assert rep["settings"]["subject"]["chosen"] == ["walk_T3"] and len(rep["validation"]["validation"]) >= 2
    assert list(rep["displacements_mm"]) == ["R.Thigh.Upper.Ant"]
    # an empty glob and an empty folder name what was searched
    with pytest.raises(RefineError, match="nothing_here"):
        find_subject_setups(str(tmp_path / "nothing_here*.xml"))
    assert refine_main(["--subject", str(tmp_path / "nothing_here*.xml"), "-q"]) == 2   # unusable input
    assert "nothing_here" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    with pytest.raises(RefineError, match="empty"):
        find_subject_setups(tmp_path / "empty")
    # a validation trial with a task for a marker the model lacks: ignored with a warning naming
    # its setup file, as osimlite.ik and OpenSim's IK ignore it (issue 22)
    bad = subj / "walk_T4_IK_Setup.xml"
    bad.write_text(bad.read_text().replace('<IKMarkerTask name="R.Heel">', '<IKMarkerTask name="Ghost.Marker">'))
    model = osimlite.read_model(subj / "demo_manual.osim")
    with pytest.warns(IKWarning, match=r"walk_T4_IK_Setup.xml.*not in the model \(ignored\): Ghost.Marker"):
        refine_markers(model, subj / "walk_T1_IK_Setup.xml", validation_trials=[bad], markers=["R.Heel"], locked=(),
                       tilt_weight=0)
    with pytest.raises(RefineError, match="listed twice"):
        refine_subject([subj / "walk_T1_IK_Setup.xml", subj / "walk_T1_IK_Setup.xml", subj / "walk_T2_IK_Setup.xml"],
                       model=model, n_fit=1)


def test_not_validated_and_pattern_stays_faithful():
    """Without validation trials the report says so; pattern adds no bound or prior by default."""
    from osimlite import demo
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    res = refine_markers(model, demo.DEMO_DIR / "demo_walk_IK_Setup.xml", markers=["R.Thigh.Upper.Ant"], locked=(),
                         tilt_weight=0, method="pattern", threshold=0.002)
    assert res.settings["max_move_m"] == 0.0 and res.settings["regularization"] == 0.0
    assert res.report()["validation"]["status"] == "not validated"
    assert "not validated" in res.summary()
    res = refine_markers(model, demo.DEMO_DIR / "demo_walk_IK_Setup.xml", markers=["R.Thigh.Upper.Ant"], locked=(),
                         tilt_weight=0, method="gradient")
    assert res.settings["max_move_m"] == 0.08 and res.settings["regularization"] == 0.02


def test_pattern_tracks_validation_every_pass():
    """Pattern search, fitted on the first half of the demo walk, validated on the second:
    one tracked entry per pass (plus the start), no early stopping, roles in the report."""
    from osimlite import demo
    setup = demo.DEMO_DIR / "demo_walk_IK_Setup.xml"
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    full = Trial.from_setup(setup)
    t0, t1 = full.time_range
    first = Trial.from_setup(setup, time_range=(t0, 0.5 * (t0 + t1)))
    second = Trial.from_setup(setup, time_range=(0.5 * (t0 + t1), t1))
    second.name = "second_half"
    res = refine_markers(model, [first], validation_trials=[second], markers=["R.Thigh.Upper.Ant"], locked=(),
                         tilt_weight=0, method="pattern", threshold=0.001)
    hist = res.validation.history
    assert [h["iteration"] for h in hist] == list(range(res.passes + 1))
    assert res.validation.stopped_early_at is None and res.settings["early_stopping"] is False
    rep = res.report()["validation"]
    assert [t["trial"] for t in rep["validation"]] == ["second_half"] and rep["status"] == "validated"
    assert rep["validation"][0]["rms_after_mm"] < rep["validation"][0]["rms_before_mm"]  # the demo's offsets are real


@pytest.mark.parametrize("method", ["pattern", "gradient"])
def test_max_move_is_a_euclidean_bound(method):
    """Asked for, the bound holds for both methods (the demo's thigh marker is displaced ~10 mm)."""
    from osimlite import demo
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    free = refine_markers(model, demo.DEMO_DIR / "demo_walk_IK_Setup.xml", markers=["R.Thigh.Upper.Ant"], locked=(),
                          tilt_weight=0, method=method, threshold=0.001, max_move=0, regularization=0)
    bounded = refine_markers(model, demo.DEMO_DIR / "demo_walk_IK_Setup.xml", markers=["R.Thigh.Upper.Ant"],
                             locked=(), tilt_weight=0, method=method, threshold=0.001, max_move=0.004,
                             regularization=0)
    assert np.linalg.norm(free.displacements["R.Thigh.Upper.Ant"]) > 0.006
    assert np.linalg.norm(bounded.displacements["R.Thigh.Upper.Ant"]) <= 0.004 + 1e-9
    assert bounded.objective_final < bounded.objective_initial


def test_validation_chooses_the_regularization():
    """With validation trials the prior's λ is the start of a path λ, λ/10, … that validation
    walks down while the validation RMS improves: from a far too strong λ (10: the demo's
    ~10 mm thigh offset is barely moved), the path lowers λ and tracks the held-out half
    better than the same λ without validation; without validation λ stays as given."""
    from osimlite import demo
    setup = demo.DEMO_DIR / "demo_walk_IK_Setup.xml"
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    full = Trial.from_setup(setup)
    t0, t1 = full.time_range
    first = Trial.from_setup(setup, time_range=(t0, 0.5 * (t0 + t1)))
    second = Trial.from_setup(setup, time_range=(0.5 * (t0 + t1), t1))
    second.name = "second_half"
    kw = dict(markers=["R.Thigh.Upper.Ant"], locked=(), tilt_weight=0, regularization=10.0)
    fixed = refine_markers(model, [first], evaluation_trials=[second], **kw)
    chosen = refine_markers(model, [first], validation_trials=[second], **kw)
    assert fixed.settings["regularization_chosen"] == 10.0
    lam = chosen.settings["regularization_chosen"]
    assert lam in (1.0, 0.1, 0.01) and any("regularization path" in ln for ln in chosen.log)
    (v_fixed,) = fixed.validation.by_role("evaluation")
    (v_chosen,) = chosen.validation.by_role("validation")
    assert v_chosen.rms_after_mm < v_fixed.rms_after_mm < v_fixed.rms_before_mm
    assert not chosen.worse_trials
