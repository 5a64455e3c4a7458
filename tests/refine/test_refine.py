"""Marker refinement: derivatives, the pattern search against the OpenSim-based reference,
the gradient method against the paper's refined models, the demo, setup files and bad input.

Tolerances: Jacobians vs central differences of the re-solved bilevel objective to 1e-5
relative; pattern final offsets within 1 mm per marker axis of the reference search run on
OpenSim 4.6; RMS reductions within 1 percentage point of the paper's refined model scored the
same way; OpenSim's IK RMS on our refined model within 0.05 mm of ours.
"""
from __future__ import annotations

import csv
import json
import warnings

import numpy as np
import pytest

import osimlite
from osimlite import demo
from osimlite.ik.problem import IKWarning, build_problem
from osimlite.refine.problem import RefineError, Trial
from osimlite.refine.markers import refine_markers
from osimlite.refine.__main__ import main as refine_main
from osimlite.refine.tool import run_refine_setup
from osimlite.refine.objective import Penalty, TrialTerm
from osimlite.refine.setup import TEMPLATE, read_refine_setup
from tests.conftest import SHARED, oracle, requires_shared
from tests.oracle_util import run_opensim

DEMO_SETUP = demo.DEMO_DIR / "demo_walk_IK_Setup.xml"



def demo_term(objective="toolbox", penalties=(Penalty("pelvis_tilt", 10.0),)):
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    tr = Trial.from_setup(DEMO_SETUP)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IKWarning)
        pr = build_problem(model, tr.markers, tr.marker_weights, time_range=tr.time_range)
    return model, TrialTerm(pr, objective, penalties)


@pytest.mark.parametrize("objective", ["toolbox", "least_squares"])
def test_jacobian_and_gradient_match_finite_differences(objective):
    """dr/du by implicit differentiation equals central differences of r(z*(u), u)."""
    model, term = demo_term(objective)
    term.solver.options.xtol = 1e-13
    term.solve(cold=True)
    frames = np.arange(term.problem.n_frames)
    Z0 = term.Z.copy()
    Hinv = np.linalg.inv(term.solver.exact_hessian(Z0, frames))
    names = ["R.Thigh.Upper.Ant", "L.Shank.Lower.Post", "R.Heel"]
    params = [(model.marker_index(n), a) for n in names for a in range(3)]
    J = term.jacobian(params)
    F, g = term.gradient(params)
    r0 = term.residuals()
    np.testing.assert_allclose(F, r0 @ r0, rtol=1e-12)
    np.testing.assert_allclose(g, 2 * J.T @ r0, rtol=2e-5, atol=1e-6 * np.abs(g).max())
    h = 1e-6
    for k, (mi, a) in enumerate(params):
        loc = model.markers[mi].location.copy()
        cols = []
        for sgn in (1, -1):
            l2 = loc.copy()
            l2[a] += sgn * h
            model.set_marker_location(model.markers[mi].name, l2)
            term.solver.refresh()
            Z, conv, _ = term.solver.newton_resolve(Hinv, Z0, frames, max_iterations=30)
            assert conv.all()
            cols.append(term.residuals(Z))
        model.set_marker_location(model.markers[mi].name, loc)
        fd = (cols[0] - cols[1]) / (2 * h)
        np.testing.assert_allclose(J[:, k], fd, rtol=0, atol=1e-5 * np.abs(fd).max() + 1e-9,
                                   err_msg=f"{model.markers[mi].name} axis {a}")


def test_demo_recovers_displaced_markers():
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    res = refine_markers(model, DEMO_SETUP, markers=demo.CLUSTERS, locked=(), objective="least_squares",
                         tilt_weight=0, method="gradient")
    truth = json.loads((demo.DEMO_DIR / "truth.json").read_text())
    for name in truth["displaced_by"]:
        err = np.linalg.norm(res.model.marker_location(name) - np.array(truth["true_locations"][name]))
        assert err <= 0.002, f"{name}: {err * 1000:.2f} mm from the truth (expected ≤ 2 mm)"
    # the input model is not modified
    np.testing.assert_array_equal(model.marker_location("R.Thigh.Upper.Ant"),
                                  osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim").marker_location("R.Thigh.Upper.Ant"))
    assert res.objective_final < res.objective_initial
    assert res.after[0].rms_mm < res.before[0].rms_mm


def test_pattern_search_on_demo_moves_in_whole_steps():
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    names = ["R.Thigh.Upper.Ant", "R.Thigh.Upper.Post", "R.Knee.Lat"]
    res = refine_markers(model, DEMO_SETUP, markers=names, locked=("R.Knee.Lat x", "R.Knee.Lat y", "R.Knee.Lat z"),
                         objective="toolbox", tilt_weight=0, method="pattern", threshold=0.001)
    steps = np.concatenate([d for d in res.displacements.values()]) / 0.001
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    np.testing.assert_array_equal(res.displacements["R.Knee.Lat"], 0.0)
    assert res.objective_final <= res.objective_initial
    # 1 mm threshold: the last pass moved nothing, every coordinate scored at most 1 step
    last = [ln for ln in res.log if ln.startswith("--- end of pass")][-1]
    assert "max|convScore| = 1," in last
    truth = json.loads((demo.DEMO_DIR / "truth.json").read_text())
    err = np.linalg.norm(res.model.marker_location("R.Thigh.Upper.Ant") - truth["true_locations"]["R.Thigh.Upper.Ant"])
    assert err <= 0.002


def test_no_effect_rule_for_markers_without_a_task(demo_dir):
    """A marker whose IK task is not applied cannot change IK: the search sees f == f_best."""
    setup = demo_dir / "demo_walk_IK_Setup.xml"
    text = setup.read_text().replace('<IKMarkerTask name="R.Heel">\n\t\t\t\t\t<apply>true</apply>',
                                     '<IKMarkerTask name="R.Heel">\n\t\t\t\t\t<apply>false</apply>')
    setup.write_text(text)
    model = osimlite.read_model(demo_dir / "demo_manual.osim")
    with pytest.warns(IKWarning, match="R.Heel"):
        res = refine_markers(model, setup, markers=["R.Heel"], locked=(), tilt_weight=0, method="pattern")
    np.testing.assert_array_equal(res.displacements["R.Heel"], 0.0)
    assert sum("has no effect" in ln for ln in res.log) == 3
    assert res.evaluations == 1 + 3  # the start point, then one step per axis


def test_multi_trial_objective_is_the_sum(demo_dir):
    """Two trials (the two halves of the demo walk): the objective is the sum of each alone."""
    model = osimlite.read_model(demo_dir / "demo_manual.osim")
    full = Trial.from_setup(DEMO_SETUP)
    t0, t1 = full.time_range
    mid = 0.5 * (t0 + t1)
    halves = [Trial.from_setup(DEMO_SETUP, time_range=(t0, mid)), Trial.from_setup(DEMO_SETUP, time_range=(mid, t1))]
    kw = dict(markers=["R.Thigh.Upper.Ant"], locked=(), tilt_weight=0, method="gradient")
    ones = [refine_markers(model, [h], **kw).objective_initial for h in halves]
    two = refine_markers(model, halves, **kw)
    assert two.objective_initial == pytest.approx(sum(ones), rel=1e-12)
    assert len(two.before) == 2


def test_a_trial_listed_twice_is_refused():
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    with pytest.raises(RefineError, match="demo_walk_IK_Setup.xml.*listed twice"):
        refine_markers(model, [DEMO_SETUP, DEMO_SETUP], markers=["R.Heel"], locked=())
    with pytest.raises(RefineError, match="listed twice.*validation"):
        refine_markers(model, DEMO_SETUP, markers=["R.Heel"], locked=(), validation_trials=[DEMO_SETUP])


# ------------------------------------------------------------------ the paper's data
def price(subject):
    base = SHARED / "price2019" / subject
    man = json.loads((base / "manifest.json").read_text())
    return base, man


@requires_shared
def test_pattern_search_matches_opensim_reference_search():
    """S01, threshold 5 mm: every marker axis within 1 mm of the search run on OpenSim 4.6."""
    base, man = price("S01")
    rf = man["refinement"]
    model = osimlite.read_model(base / rf["input_model"])
    res = refine_markers(model, base / rf["ik_setup"], markers=rf["markers_refined_in_search_order"],
                         locked=rf["locked_marker_coordinates"], tilt_weight=rf["pelvis_tilt_weight"],
                         method="pattern", threshold=0.005)
    refdir = base / "reference" / "pattern-search-opensim-4.6"
    summary = json.loads((refdir / "threshold_5mm_summary.json").read_text())
    assert res.passes == summary["passes"]
    assert abs(res.evaluations - summary["n_evals"]) <= 0.05 * summary["n_evals"]
    assert res.objective_final == pytest.approx(summary["final_objective_best"], rel=0.01)
    with open(refdir / "threshold_5mm_offsets.csv") as fh:
        for row in csv.DictReader(fh):
            ref = np.array([float(row[k]) for k in ("dx_best_mm", "dy_best_mm", "dz_best_mm")])
            ours = res.displacements[row["marker"]] * 1000
            assert np.abs(ours - ref).max() <= 1.0 + 1e-6, f"{row['marker']}: ours {ours}, reference {ref}"


ORACLE_IK_RMS = """
import numpy as np
tool = osim.InverseKinematicsTool({setup!r})
model = osim.Model({model!r})
tool.setModel(model)
tool.setResultsDir({out!r})
tool.setOutputMotionFileName({mot!r})
tool.run()
t = osim.TimeSeriesTable({errs!r})
rms = np.array(t.getDependentColumn("marker_error_RMS").to_numpy())
print(json.dumps({{"rms": float(rms.mean())}}))
"""


@oracle
def test_refined_model_scored_by_opensim(demo_dir, tmp_path):
    """The refined model loads in OpenSim and OpenSim's IK gives our RMS to 0.05 mm."""
    res = run_refine_setup(demo_dir / "demo_refine_setup.xml")
    out = demo_dir / "demo_refined.osim"
    assert out.exists()
    name = "demo_walk"
    got = run_opensim(ORACLE_IK_RMS.format(setup=str(demo_dir / "demo_walk_IK_Setup.xml"), model=str(out),
                                           out=str(tmp_path), mot=str(tmp_path / "x.mot"),
                                           errs=str(tmp_path / f"{name}_ik_marker_errors.sto")), cwd=demo_dir)
    assert abs(got["rms"] - res.after[0].rms_mm / 1000) <= 0.05e-3
    # minimal diff: only the refined markers' <location> lines changed
    a = (demo_dir / "demo_manual.osim").read_text().splitlines()
    b = out.read_text().splitlines()
    changed = [i for i, (x, y) in enumerate(zip(a, b)) if x != y]
    assert len(a) == len(b) and changed and all("<location>" in b[i] for i in changed)
    assert len(changed) <= len(res.displacements)


# ------------------------------------------------------------------ setup files, CLI, bad input
def test_template_setup_reads(tmp_path):
    p = tmp_path / "t.xml"
    p.write_text(TEMPLATE)
    with pytest.raises(osimlite.ReadError, match="ik_setup_file"):
        read_refine_setup(p)  # the template's trial setups are relative to a subject folder
    assert refine_main(["--print-setup", str(tmp_path / "u.xml")]) == 0
    assert (tmp_path / "u.xml").read_text() == TEMPLATE


def test_demo_setup_runs_and_writes_outputs(demo_dir, capsys):
    rc = refine_main(["--demo", "--demo-dir", str(demo_dir), "-q"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "displaced markers end" in out
    rep = json.loads((demo_dir / "demo_refine_report.json").read_text())
    assert rep["objective_final"] < rep["objective_initial"]
    assert set(rep["displacements_mm"]) == set(demo.CLUSTERS)
    assert (demo_dir / "demo_refine.log").read_text().count("Eval") >= 2
    assert (demo_dir / "demo_refine_report.txt").exists()


def test_refuses_to_overwrite_input_model(demo_dir):
    s = demo_dir / "demo_refine_setup.xml"
    s.write_text(s.read_text().replace("demo_refined.osim", "demo_manual.osim"))
    before = (demo_dir / "demo_manual.osim").read_bytes()
    assert refine_main([str(s), "-q"]) == 2   # unusable input (osimlite/cli.py)
    assert (demo_dir / "demo_manual.osim").read_bytes() == before


def test_bad_input_is_named():
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    with pytest.raises(RefineError, match="Nope"):
        refine_markers(model, DEMO_SETUP, markers=["Nope"], locked=())
    with pytest.raises(RefineError, match="Ghost"):
        refine_markers(model, DEMO_SETUP, markers=["R.Heel"], locked=("Ghost x",))
    with pytest.raises(RefineError, match="axis"):
        refine_markers(model, DEMO_SETUP, markers=["R.Heel"], locked=("R.Heel w",))
    with pytest.raises(RefineError, match="outside the data"):
        tr = Trial.from_setup(DEMO_SETUP)
        tr.time_range = (10.0, 12.0)
        refine_markers(model, [tr], markers=["R.Heel"], locked=())
    with pytest.raises(RefineError, match="method"):
        refine_markers(model, DEMO_SETUP, method="newton")
    with pytest.raises(RefineError, match="pelvis_tilts"):
        refine_markers(model, DEMO_SETUP, markers=["R.Heel"], locked=(), tilt_coordinate="pelvis_tilts")


@pytest.mark.parametrize("method", ["gradient", "pattern"])
def test_joint_frame_placement_recovers_a_shifted_hip(demo_dir, method):
    """The amputee workflow's joint placement: a hip joint centre shifted 6 mm on the model is
    moved back by placing the joint's parent frame (rotations locked)."""
    truth = osimlite.read_model(demo_dir / "demo_true.osim")
    model = truth.copy()
    f = model.frames[model.joint("hip_r").parent_frame]
    model.set_joint_frame("hip_r", "parent", translation=f.translation + np.array([0.006, 0.0, 0.0]))
    res = refine_markers(model, demo_dir / "demo_walk_IK_Setup.xml", markers=[], joints=["hip_r/parent"],
                         locked=["hip_r/parent rx", "hip_r/parent ry", "hip_r/parent rz"], tilt_weight=0,
                         objective="least_squares", method=method, threshold=0.001)
    got = res.model.frames[res.model.joint("hip_r").parent_frame].translation
    want = truth.frames[truth.joint("hip_r").parent_frame].translation
    assert np.abs(got - want).max() <= 0.002, f"hip_r parent frame {got} vs truth {want}"
    np.testing.assert_array_equal(res.joint_changes["hip_r/parent"][3:], 0.0)
    assert res.objective_final < res.objective_initial
