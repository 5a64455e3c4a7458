"""Regression tests for what the Model::scale sweep over opensim-core's and opensim-models' 189
loadable models (``benchmarks/sweep_scale.py``) found, each against OpenSim 4.6's own
``Model.scale`` on a small fixture (``fixtures/scale/``) or a shared file."""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from osimlite import read_model, scale_model
from osimlite.xmlsafe import parse_xml_bytes
from tests.oracle_util import run_opensim

REPO = Path(__file__).resolve().parents[2]
FIX = REPO / "fixtures" / "scale"
SHARED = REPO.parent / "shared" / "data"
LENGTH_TAGS = ("optimal_fiber_length", "tendon_slack_length", "resting_length", "slack_length")


def _lengths(path) -> dict[tuple[str, str], float]:
    """(force, property) → value of every muscle/ligament length property in an .osim file."""
    root = parse_xml_bytes(Path(path).read_bytes(), path).getroot()
    return {(el.getparent().get("name"), el.tag): float(el.text) for el in root.iter(*LENGTH_TAGS)}


def _scale_both(tmp_path, src: Path, factors: dict, preserve=False, mass=-1.0):
    """osimlite's and OpenSim's Model::scale of ``src``; OpenSim then measures both scaled files
    at their default poses: body origins in ground and every GeometryPath's length."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ours = scale_model(read_model(src), factors, preserve, mass).model
    for w in caught:
        if "cannot be closed" in str(w.message):
            warnings.warn(str(w.message), UserWarning)
    ours_file, theirs_file = tmp_path / "osimlite.osim", tmp_path / "opensim.osim"
    ours_file.write_bytes(ours.document.data)
    res = run_opensim(f"""
        import numpy as np
        def measure(m):
            s = m.initSystem()
            m.realizeVelocity(s)
            paths = {{}}
            for c in m.getComponentsList():
                gp = osim.GeometryPath.safeDownCast(c)
                if gp is not None:
                    paths[gp.getOwner().getName()] = gp.getLength(s)
            bodies = {{b.getName(): [b.getPositionInGround(s).get(i) for i in range(3)] for b in m.getBodyList()}}
            return {{"paths": paths, "bodies": bodies}}
        m = osim.Model({str(src)!r})
        s = m.initSystem()
        ss = osim.ScaleSet()
        for n, f in {[(k, list(map(float, v))) for k, v in factors.items()]!r}:
            sc = osim.Scale(); sc.setSegmentName(n); sc.setScaleFactors(osim.Vec3(*f)); sc.setApply(True)
            ss.cloneAndAppend(sc)
        m.scale(s, ss, {preserve!r}, {mass!r})
        m.printToXML({str(theirs_file)!r})
        print(json.dumps({{"theirs": measure(m), "ours": measure(osim.Model({str(ours_file)!r}))}}))
    """)
    return ours, ours_file, theirs_file, res


def _assert_same(res, ours_file, theirs_file, src, tol_m):
    a, b = res["ours"], res["theirs"]
    assert set(a["bodies"]) == set(b["bodies"])
    for n, p in b["bodies"].items():
        assert np.max(np.abs(np.array(a["bodies"][n]) - p)) <= tol_m, n
    assert b["paths"] and set(a["paths"]) == set(b["paths"])
    for n, L in b["paths"].items():
        assert abs(a["paths"][n] - L) <= tol_m, n
    la, lb, l0 = _lengths(ours_file), _lengths(theirs_file), _lengths(src)
    assert lb and set(lb) <= set(la)
    for k, v in lb.items():
        assert abs(la[k] / v - 1) <= 1e-12, k          # the path-length ratio exactly as OpenSim takes it
        assert abs(v / l0[k] - 1) > 1e-3, k             # and scaling did change it


@pytest.mark.oracle
def test_1x_muscle_points_are_scaled_and_read(tmp_path):
    """Version 10901: the muscle's points sit in a MusclePointSet inside the muscle (no
    GeometryPath), as MusclePoint, MuscleViaPoint and MovingMusclePoint with XAttachment functions.
    They were neither scaled nor read (so no fibre/tendon rescaling): 7e-2 m path errors on
    opensim-core's 1.x arm26. Written back as 1.x, offsets are re-read to 6 digits: 1e-6 m."""
    src = FIX / "legacy_musclepoints_10901.osim"
    model = read_model(src)
    assert model.path_names == ["flexor"] and len(model.paths[0].points) == 4
    f = {"upper": np.array([1.2, 0.85, 1.1]), "lower": np.array([0.9, 1.22, 1.05])}
    ours, of, tf, res = _scale_both(tmp_path, src, f)
    _assert_same(res, of, tf, src, 1e-6)
    assert "<MultiplierFunction>" in of.read_text()     # the XAttachment functions scaled


@pytest.mark.oracle
def test_connectors_joint_offsets_are_scaled(tmp_path):
    """Version 30501: joints name their bodies in <connectors> and keep location_in_parent /
    location_in_child; these were not scaled (1e-1 m frame errors on opensim-core's
    double_pendulum tutorials)."""
    src = FIX / "connectors_30501.osim"
    f = {"rod1": np.array([1.2, 0.85, 1.1]), "rod2": np.array([0.9, 1.22, 1.05])}
    ours, of, tf, res = _scale_both(tmp_path, src, f, preserve=True, mass=3.5)
    _assert_same(res, of, tf, src, 1e-6)


@pytest.mark.oracle
def test_forces_in_model_components_are_rescaled(tmp_path):
    """A muscle and a ligament in the model's <components> (Moco's 2D_gait): OpenSim post-scales
    every ModelComponent; osimlite only rescaled the ForceSet's (0.17 relative on 2D_gait)."""
    src = FIX / "components_force.osim"
    assert read_model(src).path_names == ["flexor", "lig"]
    f = {"upper": np.array([1.2, 0.85, 1.1]), "lower": np.array([0.9, 1.22, 1.05])}
    ours, of, tf, res = _scale_both(tmp_path, src, f)
    _assert_same(res, of, tf, src, 1e-12)


@pytest.mark.oracle
def test_post_scale_lengths_at_the_assembled_pose(tmp_path):
    """A closed chain (PointConstraint): scaling opens the loop at the default coordinates, and
    OpenSim measures the post-scale path lengths at the pose its assembler closes it in
    (Model::assemble: the non-dependent coordinates' defaults as goals). osimlite took them at
    the unassembled pose (22 % off on opensim-core's ThoracoscapularShoulderModel)."""
    from osimlite.scale.scaler import default_pose
    src = FIX / "closed_loop.osim"
    f = {"link1": np.array([1.1, 0.85, 1.0]), "link2": np.array([0.9, 1.2, 1.1]),
         "link3": np.array([1.0, 1.15, 0.95]), "link4": np.array([1.2, 0.9, 1.0])}
    ours, of, tf, res = _scale_both(tmp_path, src, f)
    assert np.max(np.abs(default_pose(ours) - ours.default_coordinates())) > 1e-2   # the loop had to close
    a, b = res["ours"], res["theirs"]
    for n, p in b["bodies"].items():
        assert np.max(np.abs(np.array(a["bodies"][n]) - p)) <= 1e-9, n
    la, lb, l0 = _lengths(of), _lengths(tf), _lengths(src)
    for k, v in lb.items():
        assert abs(la[k] / v - 1) <= 1e-9, k    # OpenSim's assembly accuracy (1e-10 rad here)
        assert abs(v / l0[k] - 1) > 1e-3, k


@pytest.mark.oracle
def test_relaxed_assembly_when_the_scaled_loop_cannot_close(tmp_path):
    """Shortened links no longer reach the constraint point: Model::assemble then relaxes the
    constraints (weight 20) and OpenSim measures the post-scale lengths there
    (Neck3dof_point_constraint: 8e-3 rad, 1e-3 relative apart before)."""
    src = FIX / "closed_loop.osim"
    f = {f"link{i}": np.array([1.0, 0.8, 1.0]) for i in range(1, 5)}
    with pytest.warns(UserWarning, match="cannot be closed.*relaxed"):
        ours, of, tf, res = _scale_both(tmp_path, src, f)
    la, lb = _lengths(of), _lengths(tf)
    for k, v in lb.items():
        assert abs(la[k] / v - 1) <= 1e-8, k   # OpenSim's relaxed optimum: 2e-9 here


def test_unevaluable_path_does_not_stop_the_others():
    """One path osimlite cannot evaluate no longer stops every other force's length rescaling
    (it did on every model with a wrap object before wrapping was supported); that one keeps its
    lengths, with a warning naming it."""
    src = SHARED / "opensim-models" / "arm26" / "arm26.osim"
    f = {"r_humerus": np.array([1.2, 0.85, 1.1]), "r_ulna_radius_hand": np.array([0.9, 1.22, 1.05])}
    full = scale_model(read_model(src), f)
    model = read_model(src)
    bad = model.paths[0].name
    model.paths[0].unsupported.append("made unsupported by the test")
    with pytest.warns(UserWarning, match=f"cannot be evaluated.*{bad}"):
        part = scale_model(model, f)
    assert bad not in part.path_ratios
    assert set(part.path_ratios) == set(full.path_ratios) - {bad} and len(part.path_ratios) >= 5
    for n, r in part.path_ratios.items():
        assert r == full.path_ratios[n]
