"""The amputee workflow (LaPrè et al. 2017) on real data: subject A01 of the shared
``lapre2017`` folder, with the two stage setups shipped in ``docs/examples``.

* the setups read as the manifest transcribes the wrapper (markers, locks, socket frame,
  coordinate locks, penalties, optZerosFlag), and osimlite's objective at the start of the
  authors' stage-2 search equals OpenSim 4.6's recomputation of it (manifest objective_checks);
* default method (gradient), both stages chained through the CLI, fitted on the refinement
  stride, validated on the other two (they choose the prior's λ, docs/refine.md), scored on all three: RMS on every stride ≤ the authors' final model's and ≤ the stage-1
  model's, socket-frame move reported; outputs differ from their input only in the moved
  markers' <location> lines and the socket frame's lines and validate without error;
* faithful mode (pattern, the authors' as-run settings, from the authors' own stage-1 model);
* oracle: every stage output loads in OpenSim, and OpenSim's IK RMS on the refined model is
  osimlite's within 0.1 mm.

Scoring: osimlite's IK of each stride's IK setup (weights, time range) on the model, with the
stage-2 coordinate lock states applied (socket_tx/tz locked, mtp_angle_r, foot_flex and
knee_angle_l free). These are the lock states the authors' final model file carries (the
toolbox saved its worker model with them), so both are scored with the same degrees of freedom;
our files keep their input's lock states (only marker and socket-frame lines change).
"""
from __future__ import annotations

import json
import re
import warnings

import numpy as np
import pytest
from lxml import etree

import osimlite
from osimlite.refine.__main__ import main as refine_main
from osimlite.refine.markers import evaluate_trials
from osimlite.refine.problem import Refinement, Trial
from osimlite.refine.objective import Penalty
from osimlite.refine.setup import active_penalties, read_refine_setup
from osimlite.refine.tool import joint_frame_side, run_refine_setup
from osimlite.errors import OsimliteError, ReadError
from osimlite.formats.markers import read_markers
from osimlite.ik.problem import IKWarning
from osimlite.validate import validate_paths
from tests.conftest import REPO, SHARED, oracle, requires_shared
from tests.oracle_util import run_opensim

pytestmark = requires_shared

A01 = SHARED / "lapre2017" / "A01"
EXAMPLES = REPO / "docs" / "examples"
STRIDES = ("A01_PREF_T0015", "A01_PREF_T0017", "A01_PREF_T0018")


def manifest() -> dict:
    return json.loads((A01 / "manifest.json").read_text())


def localise(src, dst_dir, name=None, **replace):
    """Copy an example setup to ``dst_dir`` with its ../shared/data paths pointing at SHARED."""
    text = src.read_text().replace("../shared/data/", f"{SHARED.as_posix()}/")
    for a, b in replace.items():
        text = text.replace(a, b)
    out = dst_dir / (name or src.name)
    out.write_text(text)
    return out


def stride_trials():
    return [Trial.from_setup(A01 / "ik_setup" / f"{s}_IK_Settings.xml") for s in STRIDES]


def score(model_or_path, locks: dict | None) -> np.ndarray:
    """Mean marker RMS (mm) per stride, by osimlite's IK, with ``locks`` applied."""
    m = osimlite.read_model(model_or_path) if not isinstance(model_or_path, osimlite.Model) else model_or_path.copy()
    for n, v in (locks or {}).items():
        m.coordinate(n).locked = v
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IKWarning)
        return np.array([s.rms_mm for s in evaluate_trials(m, stride_trials())])


@pytest.fixture(scope="module")
def stage2_locks():
    return read_refine_setup(EXAMPLES / "A01_stage2.xml").coordinate_locks


@pytest.fixture(scope="module")
def authors_final_rms(stage2_locks):
    return score(A01 / "models" / manifest()["models"]["authors_final"]["file"].split("/")[-1], stage2_locks)


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """Both stages with the default method, through the CLI (two setup files = two stages)."""
    d = tmp_path_factory.mktemp("amputee_default")
    s1 = localise(EXAMPLES / "A01_stage1.xml", d)
    s2 = localise(EXAMPLES / "A01_stage2.xml", d)
    assert refine_main([str(s1), str(s2), "-q"]) == 0
    return d


# ------------------------------------------------------------------ the setups
def test_stage_setups_transcribe_the_manifest():
    man = manifest()["refinement"]["stages"]
    s1 = read_refine_setup(EXAMPLES / "A01_stage1.xml")
    s2 = read_refine_setup(EXAMPLES / "A01_stage2.xml")
    assert s1.markers == man[0]["markerNames"] and s2.markers == man[1]["markerNames"]
    assert s1.locked == man[0]["fixedMarkerCoords"]
    # the toolbox's pseudo-coordinate names become the socket frame's parameters in the child body
    assert s2.locked == ["socket/pylon_socket tz", "socket/pylon_socket rx", "socket/pylon_socket ry"]
    assert [(j.joint, j.frame) for j in s2.joints] == [("socket", "pylon_socket")] and not s1.joints
    for s, st in ((s1, man[0]), (s2, man[1])):
        assert {n: s.coordinate_locks[n] for n in st["coordLockNames"]} == dict(zip(st["coordLockNames"],
                                                                                   st["coordLockStates"]))
        assert s.optimize_zeros == st["optZerosFlag"]
        # flexionZero is the 1-based row of the IK output -> frame index flexionZero - 1
        flex = [p for p in s.zero_penalties if p.coordinate == "socket_flexion"][0]
        assert flex.frames == [st["flexionZero"] - 1]
    w = manifest()["refinement"]["objective_weights"]["authors_final_runs_2017_08"]
    assert {p.coordinate: p.weight for p in active_penalties(s2)} == {"socket_flexion": w["socket_flexion"],
                                                                      "socket_ty": w["socket_piston"]}
    assert active_penalties(s1) == []                       # optZerosFlag false: listed, not applied
    assert s2.angle_step_size == man[1]["as_run_by_the_authors"]["JOINT_ORIENT_step_rad"]
    assert s2.model_from_previous_stage and not s1.model_from_previous_stage


def test_objective_at_the_authors_stage2_start_matches_opensim():
    """Marker, tilt and flexion costs of the authors' stage-1 model with the stage-2 settings
    equal OpenSim 4.6's recomputation (manifest objective_checks) within 4 % / 2 % / 2 %: osimlite's
    IK converges fully where OpenSim's stops at accuracy 1e-5 (marker cost a few % lower). The
    piston cost (socket_ty at the first frame only, a weakly observed direction) is not compared."""
    s2 = read_refine_setup(EXAMPLES / "A01_stage2.xml")
    check = [c for c in manifest()["refinement"]["objective_checks"]
             if c["model"] == "stage2_input" and c.get("flexion_weight")][0]["opensim_4.6"]
    model = osimlite.read_model(A01 / "models" / "A01_passive_ROBPROS_auto_marker_place_6dof_base_locked_z.osim")
    for n, v in s2.coordinate_locks.items():
        model.coordinate(n).locked = v
    tr = stride_trials()[0]
    tr.markers = read_markers(tr.markers)
    pens = [Penalty(s2.tilt_coordinate, s2.tilt_weight)] + active_penalties(s2)
    ref = Refinement(model, [tr], [], s2.objective, pens)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IKWarning)
        ref.solve(cold=True)
    term = ref.terms[0]
    Q, _ = term.problem.expand(term.Z)
    costs = {model.coordinates[ci].name: k * np.mean((sc * (Q[fr, ci] - tg)) ** 2)
             for ci, k, fr, tg, sc in term.penalties}
    marker = ref.components()["marker_cost"]
    assert abs(marker / check["marker"] - 1) < 0.04
    assert abs(costs["pelvis_tilt"] / check["tilt"] - 1) < 0.02
    assert abs(costs["socket_flexion"] / check["flexion"] - 1) < 0.02


# ------------------------------------------------------------------ default method (item 3)
def test_default_two_stages_beat_the_authors(default_run, stage2_locks, authors_final_rms):
    d = default_run
    s1 = score(d / "A01_stage1_refined.osim", stage2_locks)
    s2 = score(d / "A01_stage2_refined.osim", stage2_locks)
    assert np.all(s2 <= authors_final_rms), (s2, authors_final_rms)
    assert np.all(s2 <= s1 + 1e-9), (s2, s1)              # stage 2 makes no stride worse
    rep = json.loads((d / "A01_stage2_refine_report.json").read_text())
    (mv,) = rep["joint_moves"].values()
    assert mv["translation_mm"][2] == 0.0 and mv["orientation_deg"][:2] == [0.0, 0.0]   # the locks hold
    assert 0.0 < mv["distance_mm"] < 20.0
    assert [a["trial"] for a in rep["after"]] == list(STRIDES)   # fitted on one, scored on three
    assert (d / "A01_stage2_refine.log").read_text().count("Eval") >= 2
    assert [v["trial"] for v in rep["validation"]["validation"]] == list(STRIDES[1:])


def _changed_elements(src, dst):
    """Paths (tag chain with names) of the elements whose lines differ between two model files."""
    a, b = src.read_text().splitlines(), dst.read_text().splitlines()
    assert len(a) == len(b)
    changed = {i + 1 for i, (x, y) in enumerate(zip(a, b)) if x != y}
    tree = etree.parse(str(src))
    out = []
    for el in tree.iter():
        if el.sourceline in changed and isinstance(el.tag, str) and len(el) == 0:
            names = [f"{p.tag}[{p.get('name')}]" if p.get("name") else p.tag for p in el.iterancestors()]
            out.append((el.tag, names[::-1]))
            changed.discard(el.sourceline)
    assert not changed, f"changed lines outside leaf elements: {sorted(changed)}"
    return out


@pytest.mark.parametrize("stage", [1, 2])
def test_stage_outputs_change_only_markers_and_socket_frame(default_run, stage):
    d = default_run
    src = A01 / "models" / "A01_Left_TTAmp_SR1_scaled.osim" if stage == 1 else d / "A01_stage1_refined.osim"
    dst = d / f"A01_stage{stage}_refined.osim"
    setup = read_refine_setup(EXAMPLES / f"A01_stage{stage}.xml")
    changed = _changed_elements(src, dst)
    assert changed
    for tag, path in changed:
        if any(p.startswith("Marker[") for p in path):
            assert tag == "location" and path[-1].split("[")[1][:-1] in setup.markers
        else:   # OpenSim 3.x: the joint frame in the child body is the CustomJoint's location/orientation
            assert stage == 2 and tag in ("location", "orientation") and path[-1] == "CustomJoint[socket]", path
    findings = validate_paths([dst])
    assert not [f for f in findings if f.severity == "error"], findings


# ------------------------------------------------------------------ faithful mode (item 2)
@pytest.fixture(scope="module")
def faithful_run(tmp_path_factory):
    """Stage 2 as the authors ran it: the pattern search from their own stage-1 model, weights
    and steps as run (flexion weight 20, JOINT_ORIENT step 0.01 rad), saving the best point."""
    d = tmp_path_factory.mktemp("amputee_faithful")
    s2 = localise(EXAMPLES / "A01_stage2.xml", d)
    res = run_refine_setup(s2, method="pattern")
    return d, res


def test_faithful_stage2_search_is_the_toolbox_search(faithful_run, stage2_locks, authors_final_rms):
    """The search visits the toolbox's test coordinates in its order, skips the locked ones and
    stops after a full pass in which nothing moved (convThresh 1); its best point is at least as
    good as the authors' saved model on the authors' objective, and on every stride within
    0.3 mm of it or better."""
    d, res = faithful_run
    labels = [ln.split(":")[0] for ln in res.log if ln.endswith(":") and not ln.startswith("---")]
    order = manifest()["refinement"]["logs"]["stage2"]["searches"][0]["test_coordinates_in_order"]
    side = joint_frame_side(res.model, "socket", "pylon_socket")
    toolbox = [re.sub(r"socket_JOINT_(CENTER|ORIENT) ([xyz])",
                      lambda m: f"socket/{side} {'t' if m.group(1) == 'CENTER' else 'r'}{m.group(2)}", c) for c in order]
    assert labels[:len(toolbox)] == toolbox
    assert sum("is locked." in ln for ln in res.log) == 3 * res.passes
    search_log = [ln for ln in res.log if not ln.startswith("validation:")]  # the other strides are tracked
    assert search_log[-1].startswith(f"--- end of pass {res.passes}: max|convScore| = 1")
    assert sum(ln.startswith("validation: iteration") for ln in res.log) == res.passes
    final = score(d / "A01_stage2_refined.osim", stage2_locks)
    assert np.all(final <= authors_final_rms + 0.3), (final, authors_final_rms)
    # the authors' final model on the same objective: evaluated as a start point
    s2 = read_refine_setup(d / "A01_stage2.xml")
    model = osimlite.read_model(A01 / "models" / "A01_passive_FULL_auto_marker_place_4DOF_9-Aug-2017_15.54.16.osim")
    for n, v in s2.coordinate_locks.items():
        model.coordinate(n).locked = v
    tr = stride_trials()[0]
    tr.markers = read_markers(tr.markers)
    ref = Refinement(model, [tr], [], s2.objective, [Penalty(s2.tilt_coordinate, s2.tilt_weight)] +
                     active_penalties(s2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IKWarning)
        authors_objective = ref.solve(cold=True)
    assert res.objective_final <= authors_objective


@pytest.mark.xfail(strict=True, reason="the authors' stage-2 search was driven by OpenSim 3.3's IK stopping "
                   "early (accuracy 1e-5) on the weakly observed socket flexion: its logged costs jump by +-10 % "
                   "between 1 mm steps, so it stopped 2 mm from its start; on osimlite's converged IK the same "
                   "search keeps descending and moves the socket centre ~8 mm (docs/refine.md, Stages)")
def test_faithful_stage2_reproduces_the_authors_socket_frame(faithful_run):
    d, res = faithful_run
    man = manifest()["models"]["authors_final"]["socket_joint"]
    got = osimlite.read_model(d / "A01_stage2_refined.osim")
    j = got.joint("socket")
    f = got.frames[j.parent_frame if joint_frame_side(got, "socket", "pylon_socket") == "parent" else j.child_frame]
    assert np.linalg.norm(f.translation - np.array(man["location_in_child"])) <= 0.002
    assert np.abs(f.orientation - np.array(man["orientation_in_child"])).max() <= 0.02


# ------------------------------------------------------------------ the oracle
ORACLE = """
import numpy as np
out = {{}}
for path in {models!r}:
    m = osim.Model(path)
    m.initSystem()
    out[path] = m.getMarkerSet().getSize()
locks = {locks!r}
tool = osim.InverseKinematicsTool({setup!r})
model = osim.Model({final!r})
for n, v in locks.items():
    model.getCoordinateSet().get(n).set_locked(bool(v))
tool.setModel(model)
tool.setResultsDir({out!r})
tool.setOutputMotionFileName({mot!r})
tool.run()
t = osim.TimeSeriesTable({errs!r})
out["rms"] = float(np.array(t.getDependentColumn("marker_error_RMS").to_numpy()).mean())
print(json.dumps(out))
"""


@oracle
def test_refined_models_load_and_score_in_opensim(default_run, stage2_locks, tmp_path):
    """Both stage outputs load in OpenSim 4.6; OpenSim's IK of the refinement stride on the
    final model (stage-2 lock states) gives osimlite's RMS within 0.1 mm."""
    d = default_run
    models = [str(d / "A01_stage1_refined.osim"), str(d / "A01_stage2_refined.osim")]
    setup = A01 / "ik_setup" / f"{STRIDES[0]}_IK_Settings.xml"
    got = run_opensim(ORACLE.format(models=models, locks=stage2_locks, setup=str(setup), final=models[1],
                                    out=str(tmp_path), mot=str(tmp_path / "x.mot"),
                                    errs=str(tmp_path / f"{STRIDES[0]}_ik_marker_errors.sto")), cwd=tmp_path)
    assert got[models[0]] == got[models[1]] == 47
    ours = score(d / "A01_stage2_refined.osim", stage2_locks)[0]
    assert abs(got["rms"] * 1000 - ours) <= 0.1, (got["rms"] * 1000, ours)


# ------------------------------------------------------------------ stage chaining, bad input
def test_stages_element_and_bad_stage_input(tmp_path):
    p = tmp_path / "chain.xml"
    p.write_text('<OpenSimDocument Version="40000"><MarkerRefinementTool name="c"><stages>'
                 '<stage_file>missing_stage.xml</stage_file></stages></MarkerRefinementTool></OpenSimDocument>')
    with pytest.raises(ReadError, match="missing_stage.xml"):
        read_refine_setup(p)
    p.write_text('<OpenSimDocument Version="40000"><MarkerRefinementTool name="c">'
                 '<optimize_zeros>true</optimize_zeros></MarkerRefinementTool></OpenSimDocument>')
    with pytest.raises(ReadError, match="zero_penalties"):
        read_refine_setup(p)
    p.write_text('<OpenSimDocument Version="40000"><MarkerRefinementTool name="c">'
                 '<optimize_zeros>maybe</optimize_zeros></MarkerRefinementTool></OpenSimDocument>')
    with pytest.raises(ReadError, match="true or false"):
        read_refine_setup(p)
    # a stage that takes the previous stage's output, run alone without a model_file
    s2 = localise(EXAMPLES / "A01_stage2.xml", tmp_path, "alone.xml")
    s2.write_text(re.sub(r"\t*<model_file>[^<]*</model_file>\n", "", s2.read_text()))
    with pytest.raises(OsimliteError, match="previous stage"):
        run_refine_setup(s2)
    assert refine_main([str(s2), "-q"]) == 2   # unusable input (docs/architecture.md: exit codes)


# ------------------------------------------------------------------ saving the stage's lock states
def test_coordinate_lock_write_back_changes_only_locked_lines(tmp_path):
    src = A01 / "models" / "A01_Left_TTAmp_SR1_scaled.osim"
    m = osimlite.read_model(src)
    m.coordinate("mtp_angle_r").locked = False     # <locked>true</locked> in the file
    m.coordinate("socket_tx").locked = True        # <locked>false</locked>
    out = tmp_path / "locks.osim"
    m.save(out)
    changed = _changed_elements(src, out)
    assert sorted(p[-1] for _, p in changed) == ["Coordinate[mtp_angle_r]", "Coordinate[socket_tx]"]
    assert {t for t, _ in changed} == {"locked"}
    back = osimlite.read_model(out)
    assert not back.coordinate("mtp_angle_r").locked and back.coordinate("socket_tx").locked


def test_save_coordinate_locks_option(tmp_path):
    """Default: the refined file keeps its input's lock states; <save_coordinate_locks>true writes
    the stage's (as the toolbox's saved worker model carries them)."""
    from osimlite import demo
    import shutil
    for f in demo.DEMO_DIR.iterdir():
        if f.is_file():
            shutil.copy2(f, tmp_path / f.name)
    setup = tmp_path / "demo_refine_setup.xml"
    base = osimlite.read_model(tmp_path / "demo_manual.osim")
    name = next(c.name for c in base.coordinates if not c.locked and c.name != "pelvis_tilt"
                and c.name.startswith(("mtp", "subtalar", "ankle")))
    text = setup.read_text()
    locks = f"<coordinate_locks><CoordinateLock name=\"{name}\">true</CoordinateLock></coordinate_locks>"
    text = re.sub(r"<coordinate_locks>.*?</coordinate_locks>", locks, text, flags=re.S) \
        if "<coordinate_locks>" in text else text.replace("<objective>", locks + "<objective>", 1)
    setup.write_text(text)
    run_refine_setup(setup)
    assert not osimlite.read_model(tmp_path / "demo_refined.osim").coordinate(name).locked
    setup.write_text(text.replace("<objective>", "<save_coordinate_locks>true</save_coordinate_locks><objective>", 1))
    (tmp_path / "demo_refined.osim").unlink()
    run_refine_setup(setup)
    assert osimlite.read_model(tmp_path / "demo_refined.osim").coordinate(name).locked
