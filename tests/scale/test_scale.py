"""The Scale tool against OpenSim 4.6: the shared gait2392 subject01 case (every output OpenSim
wrote there), OpenSim's own Model::scale on other models, and bad input.

Tolerances: scale factors 1e-9 relative (they agree to ~2e-16); the scaled model before placement
1e-9 (masses, fibre and tendon lengths relative; inertias, offsets, markers, body poses absolute,
m); the exact static pose (``exact=True``) 0.05° of OpenSim's InverseKinematicsSolver run to accuracy
1e-8 on the same problem, markers placed from it within 0.5 mm of where that pose puts them, and an IK
objective no higher than OpenSim's own MarkerPlacer result (which stops at its default accuracy 1e-4;
the default pose reproduces that stop: test_opensim_pose.py).
"""
from __future__ import annotations

import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from osimlite import ModelError, ReadError
from osimlite.formats.osim import read_model
from osimlite.formats.storage import read_mot
from osimlite.scale import run_scale_setup, scale_model
from osimlite.scale.placer import averaged_rows
from tests.conftest import SHARED, oracle, requires_shared
from tests.oracle_util import run_opensim

CASE = SHARED / "opensim-scale" / "gait2392_subject01"
REF = CASE / "reference" / "opensim-4.6"
pytestmark = requires_shared


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """The shared case copied, its outputs redirected to out/, run once."""
    d = tmp_path_factory.mktemp("scale") / "case"
    shutil.copytree(CASE, d, ignore=shutil.ignore_patterns("reference"))
    setup = d / "scale_setup.xml"
    setup.write_text(setup.read_text().replace("reference/opensim-4.6/", "out/"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_scale_setup(setup)
    return d, res


def _log_factors() -> dict[str, float]:
    text = (REF / "opensim_scale.log").read_text()
    return {m.group(1): float(m.group(2)) for m in
            re.finditer(r"Measurement '([^']+)'.*?overall scale factor = ([0-9.eE+-]+)", text, re.S)}


def test_measurement_factors_equal_opensims_log(case):
    _, res = case
    got = {r.name: r.factor for r in res.measurements}
    want = _log_factors()
    assert set(got) == set(want)
    for k in want:
        assert abs(got[k] / want[k] - 1) < 1e-9, (k, got[k], want[k])


def test_every_output_opensim_wrote_is_written(case):
    d, res = case
    names = sorted(p.name for p in (d / "out").iterdir())
    want = sorted(p.name for p in REF.iterdir() if p.suffix in (".osim", ".xml", ".mot"))
    assert names == want
    # the ScaleSet file is byte-identical (factors printed to 6 digits, every PhysicalFrame listed)
    assert (d / "out" / "scale_set_applied.xml").read_text() == (REF / "scale_set_applied.xml").read_text()
    # the static pose file has OpenSim's columns, name and layout
    ours, theirs = (d / "out" / "static_pose.mot").read_text().splitlines(), (REF / "static_pose.mot").read_text().splitlines()
    assert ours[:7] == theirs[:7]   # header and column labels (the pose itself: see the oracle test)
    assert len(ours) == len(theirs)


def _compare_models(a, b, tol=1e-9):
    for p, q in zip(a.bodies, b.bodies):
        assert p.name == q.name
        assert abs(p.mass - q.mass) <= tol * max(q.mass, 1e-12), p.name
        assert np.max(np.abs(p.mass_center - q.mass_center)) <= tol, p.name
        assert np.max(np.abs(p.inertia - q.inertia)) <= tol, p.name
    for k, f in b.frames.items():
        assert np.max(np.abs(a.frames[k].translation - f.translation)) <= tol, k
    q0 = b.default_coordinates()
    rng = np.random.default_rng(3)
    lo = np.array([c.range[0] for c in b.coordinates])
    hi = np.array([c.range[1] for c in b.coordinates])
    Q = np.vstack([q0, rng.uniform(lo, hi, (10, len(q0)))])
    assert np.max(np.abs(a.body_transforms(Q) - b.body_transforms(Q))) <= tol


def _muscle_lengths(path) -> dict[str, tuple[float, float]]:
    t = Path(path).read_text()
    out = {}
    for m in re.finditer(r'<(\w+Muscle) name="([^"]+)">(.*?)</\1>', t, re.S):
        o = float(re.search(r"<optimal_fiber_length>([^<]+)<", m.group(3)).group(1))
        s = float(re.search(r"<tendon_slack_length>([^<]+)<", m.group(3)).group(1))
        out[m.group(2)] = (o, s)
    return out


def test_scaled_model_equals_opensims(case):
    d, _ = case
    ours, theirs = read_model(d / "out" / "scaled_only.osim"), read_model(REF / "scaled_only.osim")
    _compare_models(ours, theirs)
    mb = {m.name: m for m in theirs.markers}
    assert ours.marker_names == theirs.marker_names
    assert max(np.max(np.abs(m.location - mb[m.name].location)) for m in ours.markers) <= 1e-9
    # muscle paths: every point and moving point scaled (lengths at random poses) ...
    Q = np.random.default_rng(1).uniform(-0.3, 0.3, (8, theirs.n_coordinates))
    assert np.max(np.abs(ours.path_lengths(Q) - theirs.path_lengths(Q))) <= 1e-9
    # ... and the fibre and tendon slack lengths rescaled by the path-length ratio (up to 14 % here)
    a, b = _muscle_lengths(d / "out" / "scaled_only.osim"), _muscle_lengths(REF / "scaled_only.osim")
    assert set(a) == set(b) and len(a) == 92
    g = _muscle_lengths(CASE / "gait2392_thelen2003muscle.osim")
    assert max(abs(b[k][1] / g[k][1] - 1) for k in b) > 0.05   # scaling does change them
    for k in b:
        assert abs(a[k][0] / b[k][0] - 1) <= 1e-9 and abs(a[k][1] / b[k][1] - 1) <= 1e-9, k
    assert abs(sum(x.mass for x in ours.bodies) - 72.6) < 1e-9
    assert ours.name == "subject01"


def test_minimal_diff(case):
    """Lines with no scaled value stay byte-identical to the generic model."""
    d, _ = case
    gen = (CASE / "gait2392_thelen2003muscle.osim").read_text().splitlines()
    out = (d / "out" / "scaled_only.osim").read_text().splitlines()
    import difflib
    changed = [ln for ln in difflib.unified_diff(gen, out, lineterm="", n=0)
               if ln.startswith("-") and not ln.startswith("---")]
    tags = {re.sub(r"^-\s*<(/?[\w]+).*", r"\1", ln) for ln in changed}
    assert tags <= {"Model", "mass", "mass_center", "inertia", "scale_factors", "location", "translation",
                    "optimal_fiber_length", "tendon_slack_length", "SimmSpline", "Constant", "x", "y", "value",
                    "/SimmSpline", "/Constant", "objects", "/objects", "LinearFunction", "coefficients",
                    "/LinearFunction", "MarkerSet", "/MarkerSet", "groups"}, tags


def _opensim_static_pose(model_file: Path, trc_dir: Path, res) -> np.ndarray:
    """OpenSim's InverseKinematicsSolver on MarkerPlacer's problem at accuracy 1e-8."""
    mp = res.setup.marker_placer
    from osimlite.formats.markers import read_markers
    from osimlite.formats.trc import TRCData, write_trc
    trc = read_markers(trc_dir / "subject01_static.trc")
    row = averaged_rows(trc, *mp.time_range)
    one = TRCData.from_arrays([1.0, 1.1], trc.marker_names, np.stack([row, row]), units="m")
    write_trc(trc_dir / "avg.trc", one)
    weights = mp.marker_weights()
    tasks = [(t.name, t.weight, t.value_type, t.value) for t in mp.coordinate_tasks if t.apply]
    out = run_opensim(f"""
        model = osim.Model({str(model_file)!r})
        s = model.initSystem()
        mw = osim.SetMarkerWeights()
        for n, w in {list(weights.items())!r}:
            mw.cloneAndAppend(osim.MarkerWeight(n, w))
        mref = osim.MarkersReference({str(trc_dir / 'avg.trc')!r}, mw)
        crefs = osim.SimTKArrayCoordinateReference()
        for n, w, vt, v in {tasks!r}:
            val = model.getCoordinateSet().get(n).getValue(s) if vt == "default_value" else v
            c = osim.CoordinateReference(n, osim.Constant(val))
            c.setWeight(w)
            crefs.push_back(c)
        ik = osim.InverseKinematicsSolver(model, mref, crefs, float("inf"))
        ik.setAccuracy(1e-8)
        s.setTime(1.0)
        ik.assemble(s)
        cs = model.getCoordinateSet()
        print(json.dumps([cs.get(i).getValue(s) for i in range(cs.getSize())]))
    """)
    return np.array(out)


@oracle
def test_static_pose_and_placed_markers_at_opensims_optimum(case):
    """The exact optimum (``place_markers(..., exact=True)``, kept as ``Placement.exact_pose``)
    equals OpenSim's solver run to accuracy 1e-8; the default pose, OpenSim's own early stop at
    1e-4, is tested against OpenSim's MarkerPlacer output in test_opensim_pose.py."""
    d, res = case
    pl = res.placement
    q_os = _opensim_static_pose(REF / "scaled_only.osim", d, res)
    assert np.max(np.degrees(np.abs(pl.exact_pose - q_os))) <= 0.05
    # markers placed from the exact pose and from OpenSim's exact pose
    scaled = read_model(d / "out" / "scaled_only.osim")
    placed = read_model(d / "out" / "scaled_placed.osim")
    from osimlite.formats.markers import read_markers
    from osimlite.scale.placer import averaged_frames
    trc = read_markers(d / "subject01_static.trc")
    avg, _ = averaged_frames(trc, 1.0, 2.0)
    kin = scaled.kinematics
    worst = 0.0
    for m in placed.markers:
        if m.fixed:
            continue
        p = avg[trc.marker_names.index(m.name)]
        X, Y = kin.frame_transform(m.parent_frame, q_os), kin.frame_transform(m.parent_frame, pl.exact_pose)
        want, got = X[:3, :3].T @ (p - X[:3, 3]), Y[:3, :3].T @ (p - Y[:3, 3])
        worst = max(worst, float(np.max(np.abs(got - want))))
    assert worst <= 5e-4
    # and no worse than OpenSim's MarkerPlacer (it stops early, at accuracy 1e-4)
    df = read_mot(REF / "static_pose.mot")
    q_ref = np.array([df[c].iloc[0] for c in df.columns if c.endswith("/value")])
    assert _objective(scaled, res, pl.exact_pose, avg) <= _objective(scaled, res, q_ref, avg) * (1 + 1e-12)
    assert _objective(scaled, res, pl.pose, avg) <= _objective(scaled, res, q_ref, avg) * (1 + 1e-6)


def _objective(model, res, q, _avg) -> float:
    from osimlite.formats.markers import read_markers
    mp = res.setup.marker_placer
    trc = read_markers(CASE / "subject01_static.trc")
    x = averaged_rows(trc, *mp.time_range)
    P = model.marker_positions(q)
    tot = W = 0.0
    for n, w in mp.marker_weights().items():
        if n in trc.marker_names and n in model.marker_names:
            e = P[model.marker_index(n)] - x[trc.marker_names.index(n)]
            if np.all(np.isfinite(e)):
                tot += w * e @ e
                W += w
    c = sum(t.weight * (q[model.coordinate_index(t.name)]
                        - (model.coordinate(t.name).default_value if t.value_type == "default_value" else t.value)) ** 2
            for t in mp.coordinate_tasks if t.apply)
    return tot / (2 * W) + c / 2


@oracle
def test_opensim_loads_every_output(case):
    d, _ = case
    out = d / "out"
    r = run_opensim(f"""
        m1 = osim.Model({str(out / 'scaled_only.osim')!r}); m1.initSystem()
        m2 = osim.Model({str(out / 'scaled_placed.osim')!r}); m2.initSystem()
        ms = osim.MarkerSet({str(out / 'placed_markers.xml')!r})
        st = osim.Storage({str(out / 'static_pose.mot')!r})
        ss = osim.ScaleSet({str(out / 'scale_set_applied.xml')!r})
        ss_ref = osim.ScaleSet({str(REF / 'scale_set_applied.xml')!r})
        print(json.dumps([m2.getMarkerSet().getSize(), ms.getSize(), st.getSize(), ss.getSize() - ss_ref.getSize(),
                          m1.getTotalMass(m1.initSystem())]))
    """)
    assert r[0] == r[1] == 39 and r[2] == 1 and r[3] == 0 and abs(r[4] - 72.6) < 1e-9


# ---------------------------------------------------------------- OpenSim's Model::scale elsewhere
MODELS = [
    ("opensim-models/arm26/arm26.osim", False, -1.0),
    ("price2019/S01/models/S01_RRA_Model_newmass.osim", True, 80.0),
    ("opensim-pipelines/gait2354_walk/model.osim", False, 60.0),
    ("opensim-pipelines/leg39_swing/model.osim", True, -1.0),
]


@oracle
@pytest.mark.parametrize("rel,preserve,mass", MODELS, ids=[m[0].split("/")[-1] for m in MODELS])
def test_manual_scale_equals_opensim_model_scale(tmp_path, rel, preserve, mass):
    """Non-uniform per-body factors on models of other families: the scaled bodies, frames and
    joints equal OpenSim's ``Model::scale`` to 1e-9, the returned model as OpenSim holds it in memory (a
    3.x file written back as 3.x is rounded to 6 digits in its joint offsets whenever it is read, by
    OpenSim and osimlite alike: 1e-6 m from the file)."""
    src = SHARED / rel
    model = read_model(src)
    rng = np.random.default_rng(7)
    factors = {b.name: rng.uniform(0.8, 1.25, 3) for b in model.bodies}
    for c in model.couplers:   # OpenSim refuses non-uniform factors on a translational coupler's parent body
        j = model.joint(model.coordinate(c.dependent).joint)
        from osimlite.scale.scaler import frame_bases
        factors[frame_bases(model)[j.parent_frame]] = np.full(3, rng.uniform(0.8, 1.25))
    out = tmp_path / "opensim_scaled.osim"
    run_opensim(f"""
        model = osim.Model({str(src)!r})
        s = model.initSystem()
        ss = osim.ScaleSet()
        for n, f in {[(k, v.tolist()) for k, v in factors.items()]!r}:
            sc = osim.Scale(); sc.setSegmentName(n); sc.setScaleFactors(osim.Vec3(*f)); sc.setApply(True)
            ss.cloneAndAppend(sc)
        model.scale(s, ss, {preserve!r}, {mass!r})
        model.printToXML({str(out)!r})
        print(json.dumps([True]))
    """)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ours = scale_model(model, factors, preserve, mass).model
        theirs = read_model(out)
    _compare_models(ours, theirs, 1e-9)
    mb = {m.name: m for m in theirs.markers}
    if ours.markers:
        assert max(np.max(np.abs(m.location - mb[m.name].location)) for m in ours.markers) <= 1e-9
    # wrap objects (translation and size), coupler scale factors, and path forces' lengths
    a, b = _scaled_props(ours.document.data), _scaled_props(out.read_bytes())
    assert set(a) == set(b), set(a) ^ set(b)
    assert len(a) > 0
    for k in b:
        assert np.allclose(a[k], b[k], rtol=1e-9, atol=1e-12), (k, a[k], b[k])
    if rel.endswith("arm26.osim"):
        assert any(k[0].startswith("Wrap") for k in b) and any(k[2] == "optimal_fiber_length" for k in b)
    if rel.endswith("leg39_swing/model.osim"):
        assert any(k[0] == "CoordinateCouplerConstraint" for k in b)


def _scaled_props(data: bytes) -> dict:
    """(element kind, name, property) -> value for what scaling changes besides frames and bodies."""
    from lxml import etree
    root = etree.fromstring(data)
    out = {}
    wrap_props = {"WrapCylinder": ("translation", "radius", "length"), "WrapSphere": ("translation", "radius"),
                  "WrapEllipsoid": ("translation", "dimensions"),
                  "WrapTorus": ("translation", "inner_radius", "outer_radius")}
    for tag, props in wrap_props.items():
        for el in root.iter(tag):
            for p in props:
                e = el.find(p)
                if e is not None:
                    out[(tag, el.get("name"), p)] = np.array(e.text.split(), float)
    for el in root.iter("CoordinateCouplerConstraint"):
        e = el.find("scale_factor")
        out[("CoordinateCouplerConstraint", el.get("name"), "scale_factor")] = \
            np.array([float(e.text) if e is not None else 1.0])
    fset = root.find(".//ForceSet/objects")
    for el in list(fset) if fset is not None else []:
        for p in ("optimal_fiber_length", "tendon_slack_length", "resting_length", "slack_length"):
            e = el.find(p)
            if e is not None:
                out[(el.tag, el.get("name"), p)] = np.array([float(e.text)])
    return out


# ---------------------------------------------------------------- bad input
def _setup(tmp_path, edit=lambda t: t) -> Path:
    d = tmp_path / "case"
    shutil.copytree(CASE, d, ignore=shutil.ignore_patterns("reference"))
    s = d / "scale_setup.xml"
    s.write_text(edit(s.read_text().replace("reference/opensim-4.6/", "out/")))
    return s


def test_missing_marker_skips_measurement_with_warning(tmp_path):
    s = _setup(tmp_path, lambda t: t.replace("<markers> R.ASIS L.ASIS </markers>", "<markers> R.ASIS NOPE </markers>"))
    with pytest.warns(UserWarning, match="measurement 'pelvis' not used.*NOPE"):
        res = run_scale_setup(s, write=False)
    f = dict(res.factors)
    assert np.all(f["pelvis"] == 1.0)


def test_time_range_outside_trial_is_an_error(tmp_path):
    s = _setup(tmp_path, lambda t: t.replace("<time_range>       1.00000000       2.00000000 </time_range>\n\t\t\t<!--Name of the motion",
                                             "<time_range> 50 60 </time_range>\n\t\t\t<!--Name of the motion"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ModelError, match="MarkerPlacer/time_range: expected a time range inside the marker data"):
            run_scale_setup(s)
    assert not (s.parent / "out").exists() or not any((s.parent / "out").glob("scaled_placed.osim"))


def test_marker_set_on_unknown_body(tmp_path):
    s = _setup(tmp_path)
    ms = s.parent / "gait2392_Scale_MarkerSet.xml"
    ms.write_text(ms.read_text().replace("<body> torso </body>", "<body> torsoo </body>", 1))
    with pytest.raises(ModelError, match="MarkerSet.xml:5: .*torsoo.*did you mean 'torso'"):
        run_scale_setup(s)


@pytest.mark.parametrize("mass", ["0", "-5"])
def test_bad_mass(tmp_path, mass):
    s = _setup(tmp_path, lambda t: t.replace("<mass>      72.60000000 </mass>", f"<mass>{mass}</mass>"))
    with pytest.raises(ModelError, match="subject mass"):
        run_scale_setup(s)


def test_everything_off(tmp_path):
    s = _setup(tmp_path, lambda t: t.replace("<apply> true </apply>\n\t\t<!--Specifies the scaling",
                                             "<apply> false </apply>\n\t\t<!--Specifies the scaling")
               .replace("<!--Whether or not to use the marker placer during scale-->\n\t\t\t<apply> true </apply>",
                        "<!--Whether or not to use the marker placer during scale-->\n\t\t\t<apply> false </apply>"))
    with pytest.raises(ModelError, match="nothing to do"):
        run_scale_setup(s)


def test_output_over_input_refused_before_work(tmp_path):
    s = _setup(tmp_path, lambda t: t.replace("out/scaled_only.osim", "gait2392_thelen2003muscle.osim"))
    before = (s.parent / "gait2392_thelen2003muscle.osim").read_bytes()
    with pytest.raises(Exception, match="overwrite|input"):
        run_scale_setup(s)
    assert (s.parent / "gait2392_thelen2003muscle.osim").read_bytes() == before
    assert not (s.parent / "out").exists()


def test_cli(tmp_path):
    import subprocess
    import sys
    s = _setup(tmp_path)
    p = subprocess.run([sys.executable, "-m", "osimlite.scale", str(s)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "overall scale factor = 1.07971989182957" in p.stdout
    assert "Frame at (t = 1)" in p.stdout
    assert (s.parent / "out" / "scaled_placed.osim").exists()
    p = subprocess.run([sys.executable, "-m", "osimlite.scale", str(tmp_path / "nope.xml")], capture_output=True,
                       text=True)
    assert p.returncode == 2 and "Traceback" not in p.stderr


def test_every_error_of_a_setup_in_one_run(tmp_path):
    """Three faults, three errors in one message (file:line: element: expected ..., got ...)."""
    s = _setup(tmp_path, lambda t: t.replace("<mass>      72.60000000 </mass>", "<mass>0</mass>")
               .replace('<IKCoordinateTask name="mtp_angle_l">', '<IKCoordinateTask name="mtp_angel_l">')
               .replace("<marker_set_file>gait2392_Scale_MarkerSet.xml</marker_set_file>",
                        "<marker_set_file>nope.xml</marker_set_file>"))
    with pytest.raises(ModelError) as exc:
        run_scale_setup(s)
    msg = str(exc.value)
    assert "3 errors" in msg
    assert "/ScaleTool/mass: expected the subject mass" in msg
    assert "'mtp_angel_l' names no coordinate of the model (did you mean 'mtp_angle_l'?)" in msg
    assert "nope.xml" in msg
    assert not (s.parent / "out").exists()


def test_check_scale_setup_on_the_clean_case():
    from osimlite.scale.checks import check_scale_setup
    _, probs = check_scale_setup(CASE / "scale_setup.xml")
    # the only findings of OpenSim's own tutorial setup: its thigh measurement names patella
    # bodies gait2392 lacks (OpenSim ignores them silently)
    assert [(p.severity, p.code) for p in probs] == [("warning", "unknown-body")] * 2
    assert all("patella" in p.message for p in probs)


def test_placement_only_setup(tmp_path):
    """ModelScaler off: only MarkerPlacer's outputs, the generic model's masses and geometry kept,
    markers on the static trial; a fixed marker stays; max_marker_movement warns as OpenSim does."""
    def edit(t):
        t = t.replace("<!--Whether or not to use the model scaler during scale-->\n\t\t\t<apply> true </apply>",
                      "<!--Whether or not to use the model scaler during scale-->\n\t\t\t<apply> false </apply>")
        return t.replace("<max_marker_movement>      -1.00000000 </max_marker_movement>",
                         "<max_marker_movement> 0.001 </max_marker_movement>")
    s = _setup(tmp_path, edit)
    ms = s.parent / "gait2392_Scale_MarkerSet.xml"
    t = ms.read_text()
    i = t.index('<Marker name="R.ASIS">')
    j = t.index("<fixed> false </fixed>", i)
    ms.write_text(t[:j] + "<fixed> true </fixed>" + t[j + len("<fixed> false </fixed>"):])
    with pytest.warns(UserWarning, match=r"movement of marker .*\(max_marker_movement = 0.001\)"):
        res = run_scale_setup(s)
    out = s.parent / "out"
    assert sorted(p.name for p in out.iterdir()) == ["placed_markers.xml", "scaled_placed.osim", "static_pose.mot"]
    gen = read_model(CASE / "gait2392_thelen2003muscle.osim")
    placed = read_model(out / "scaled_placed.osim")
    assert [b.mass for b in placed.bodies] == [b.mass for b in gen.bodies]
    assert placed.name == "subject01"
    from osimlite.scale.markerset import read_marker_set
    spec = {m.name: m for m in read_marker_set(ms, gen)}
    asis = placed.marker("R.ASIS")
    assert asis.fixed and np.array_equal(asis.location, spec["R.ASIS"].location)   # as in the marker set
    assert "R.ASIS" not in res.placement.moved and len(res.placement.moved) == 38
    # every moved marker sits on its averaged static position at the static pose
    from osimlite.formats.markers import read_markers
    from osimlite.scale.placer import averaged_frames
    trc = read_markers(s.parent / "subject01_static.trc")
    avg, _ = averaged_frames(trc, 1.0, 2.0)
    P = placed.marker_positions(res.placement.pose)
    for n in res.placement.moved:
        assert np.allclose(P[placed.marker_index(n)], avg[trc.marker_names.index(n)], atol=1e-12)


@oracle
def test_arm26_whole_tool_equals_opensims_scaletool(tmp_path):
    """Another model family end to end: arm26 (muscles over wrap cylinders and ellipsoids), a
    Y-only measurement, a non-uniform manual scale, a subject mass, MarkerPlacer; every output of
    osimlite's tool against OpenSim's ScaleTool on the same setup (fixtures/scale/arm26_scale_setup.xml)."""
    from tests.conftest import FIXTURES
    for f in ("arm26.osim", "arm26_elbow_flex.trc"):
        shutil.copy(SHARED / "opensim-models" / "arm26" / f, tmp_path / f)
    text = (FIXTURES / "scale" / "arm26_scale_setup.xml").read_text()
    (tmp_path / "scale.xml").write_text(text)
    (tmp_path / "scale_os.xml").write_text(text.replace("out/", "os/"))
    (tmp_path / "os").mkdir()
    run_opensim(f"""
        import os
        os.chdir({str(tmp_path)!r})
        print(json.dumps([osim.ScaleTool("scale_os.xml").run()]))
    """)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_scale_setup(tmp_path / "scale.xml")
    assert (tmp_path / "out" / "scales.xml").read_text() == (tmp_path / "os" / "scales.xml").read_text()
    for f in ("scaled.osim", "placed.osim"):
        ours, theirs = read_model(tmp_path / "out" / f), read_model(tmp_path / "os" / f)
        _compare_models(ours, theirs)
        mb = {m.name: m for m in theirs.markers}
        assert max(np.max(np.abs(m.location - mb[m.name].location)) for m in ours.markers) <= 1e-9
        Q = np.random.default_rng(0).uniform(-0.5, 0.5, (5, theirs.n_coordinates))
        assert np.max(np.abs(ours.path_lengths(Q) - theirs.path_lengths(Q))) <= 1e-9
        a, b = _scaled_props((tmp_path / "out" / f).read_bytes()), _scaled_props((tmp_path / "os" / f).read_bytes())
        assert set(a) == set(b) and any(k[0].startswith("Wrap") for k in b)
        for k in b:
            assert np.allclose(a[k], b[k], rtol=1e-9, atol=1e-12), k
    ours, theirs = read_mot(tmp_path / "out" / "static.mot"), read_mot(tmp_path / "os" / "static.mot")
    assert list(ours.columns) == list(theirs.columns)
    assert np.max(np.abs(ours.to_numpy() - theirs.to_numpy())) <= 1e-8
