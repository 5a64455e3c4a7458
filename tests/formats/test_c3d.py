"""C3D input (formats/c3d.py, formats/markers.py) and ``python -m osimlite.convert``.

C3D files are written here with ezc3d from known .trc data (S01 trials). OpenSim 4.6 from PyPI
has no C3DFileAdapter, so the C3D conventions themselves have no oracle (they follow
opensim-core's C3DFileAdapter.cpp, see docs/formats.md); the .trc that ``convert`` writes is
checked against OpenSim's own TRC reader.
"""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from osimlite.errors import ReadError
from osimlite.formats.c3d import parse_rotation, read_c3d, rotation_matrix
from osimlite.formats.markers import read_markers
from osimlite.formats.trc import TRC_UNITS, TRCData, read_trc

from ..conftest import REPO, SHARED, oracle, requires_shared
from ..oracle_util import run_opensim

ezc3d = pytest.importorskip("ezc3d", reason="ezc3d (the optional 'c3d' extra) is not installed")

S01 = SHARED / "price2019" / "S01"
T06 = S01 / "trc" / "S01_PSF_T06.trc"


def write_c3d(path: Path, trc: TRCData, units: str = "mm", *, extra_points: dict | None = None,
              residuals: np.ndarray | None = None, split_labels: int | None = None) -> None:
    """Write ``trc`` (metres in memory) as a C3D file in ``units`` with ezc3d. Missing markers
    get residual -1 (the C3D invalid flag). ``extra_points``: {POINT group (e.g. "ANGLES"):
    {label: (T, 3) values}} appended after the markers. ``split_labels``: put labels beyond
    this count in POINT:LABELS2."""
    c = ezc3d.c3d()
    names = list(trc.marker_names)
    pos = trc.positions / TRC_UNITS[units]                                   # (T, M, 3)
    res = np.where(np.isnan(pos).any(axis=2), -1.0, 0.0) if residuals is None else residuals
    groups: dict[str, list[str]] = {}
    for grp, pts in (extra_points or {}).items():
        for lab, val in pts.items():
            names.append(lab)
            pos = np.concatenate([pos, np.asarray(val, float)[:, None, :]], axis=1)
            res = np.concatenate([res, np.zeros((trc.n_frames, 1))], axis=1)
            groups.setdefault(grp, []).append(lab)
    pts = np.ones((4, len(names), trc.n_frames))
    pts[:3] = np.transpose(np.nan_to_num(pos), (2, 1, 0))
    c["parameters"]["POINT"]["RATE"]["value"] = [trc.rate]
    if split_labels is None:
        c["parameters"]["POINT"]["LABELS"]["value"] = list(names)
    else:
        c["parameters"]["POINT"]["LABELS"]["value"] = list(names[:split_labels])
        c.add_parameter("POINT", "LABELS2", list(names[split_labels:]))
    c.add_parameter("POINT", "UNITS", [units])
    for grp, labs in groups.items():
        c.add_parameter("POINT", grp, labs)
    c["data"]["points"] = pts
    c["data"]["meta_points"]["residuals"] = np.asarray(res, float).T[None, :, :]
    c.write(str(path))


def f32(trc: TRCData, units: str = "mm") -> np.ndarray:
    """The metres a C3D in ``units`` holds for ``trc`` (values stored as float32)."""
    f = TRC_UNITS[units]
    return (trc.positions / f).astype(np.float32).astype(np.float64) * f


@pytest.fixture(scope="module")
def t06() -> TRCData:
    if not T06.is_file():
        pytest.skip(f"shared data not found at {SHARED}")
    return read_trc(T06)


@pytest.fixture(scope="module")
def t06_c3d(t06, tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("c3d") / "S01_PSF_T06.c3d"
    write_c3d(p, t06)
    return p


# ------------------------------------------------------------------ reading
@requires_shared
def test_round_trip_of_a_price_trial(t06, t06_c3d):
    got = read_markers(t06_c3d)
    assert isinstance(got, TRCData)
    assert got.marker_names == t06.marker_names
    assert got.units == "mm" and got.rate == 240.0 and got.n_frames == t06.n_frames
    # OpenSim's C3DFileAdapter: time = frame index / POINT:RATE from 0; rows numbered 1..T
    np.testing.assert_array_equal(got.times, np.arange(t06.n_frames) / 240.0)
    np.testing.assert_allclose(got.times, t06.times, atol=5e-5, rtol=0)   # the .trc keeps 5 significant digits
    np.testing.assert_array_equal(got.frame_numbers, np.arange(1, t06.n_frames + 1))
    # missing markers (residual -1) are NaN exactly where the .trc has NaN
    np.testing.assert_array_equal(np.isnan(got.positions), np.isnan(t06.positions))
    assert np.isnan(t06.positions).any()
    # positions: the float32 values C3D stores, converted to metres
    np.testing.assert_array_equal(got.positions, f32(t06))
    ok = ~np.isnan(t06.positions)
    assert np.max(np.abs(got.positions[ok] - t06.positions[ok])) < 1e-7      # float32 at ~2 m: < 0.1 um
    assert got.path == t06_c3d
    assert read_c3d(t06_c3d).marker_names == got.marker_names


@requires_shared
@pytest.mark.parametrize("units", ["m", "cm", "MILLIMETERS"])
def test_point_units_into_metres(t06, tmp_path, units):
    sub = t06.select(t06.marker_names[:6])
    p = tmp_path / "u.c3d"
    write_c3d(p, sub, units)
    got = read_markers(p)
    assert got.units == units
    np.testing.assert_allclose(got.positions, sub.positions, rtol=1e-6, atol=1e-9)
    np.testing.assert_array_equal(got.positions, f32(sub, units))


def test_unknown_units_rejected(tmp_path):
    trc = TRCData.from_arrays([0, 0.01], ["A"], np.ones((2, 1, 3)), rate=100)
    p = tmp_path / "inch.c3d"
    write_c3d(p, trc, "mm")
    c = ezc3d.c3d(str(p))
    c["parameters"]["POINT"]["UNITS"]["value"] = ["inch"]
    c.write(str(p))
    with pytest.raises(ReadError, match=r"POINT:UNITS 'inch'.*mm") as ei:
        read_markers(p)
    assert str(p) in str(ei.value)


def test_non_marker_points_excluded_and_labels2_joined(tmp_path):
    T = 4
    names = [f"M{i}" for i in range(5)]
    pos = np.arange(T * 5 * 3, dtype=float).reshape(T, 5, 3) * 1e-3 + 0.1
    trc = TRCData.from_arrays(np.arange(T) / 50, names, pos, rate=50)
    p = tmp_path / "angles.c3d"
    write_c3d(p, trc, extra_points={"ANGLES": {"LKneeAngles": np.ones((T, 3))},
                                    "MOMENTS": {"LHipMoment": np.ones((T, 3))}}, split_labels=3)
    got = read_markers(p)
    assert got.marker_names == names                   # angles/moments dropped, LABELS2 appended
    np.testing.assert_allclose(got.positions, pos, rtol=1e-6)


def test_residual_flag_and_zero_points(tmp_path):
    T = 3
    pos = np.full((T, 2, 3), 0.5)
    pos[1, 1] = 0.0                                     # a real point at the origin (residual 0): kept
    res = np.zeros((T, 2))
    res[2, 0] = -1.0                                    # invalid: NaN, whatever the stored values
    trc = TRCData.from_arrays(np.arange(T) / 100, ["A", "B"], pos, rate=100)
    p = tmp_path / "res.c3d"
    write_c3d(p, trc, "m", residuals=res)
    got = read_markers(p)
    assert np.isnan(got.positions[2, 0]).all()
    assert not np.isnan(np.delete(got.positions.reshape(-1, 3), 4, axis=0)).any()
    np.testing.assert_array_equal(got.positions[1, 1], [0.0, 0.0, 0.0])


def test_errors_name_the_file(tmp_path):
    bad = tmp_path / "junk.c3d"
    bad.write_bytes(b"this is not a c3d file at all" * 20)
    with pytest.raises(ReadError, match="not a readable C3D file") as ei:
        read_markers(bad)
    assert str(bad) in str(ei.value)
    with pytest.raises(ReadError, match="no such file"):
        read_markers(tmp_path / "absent.c3d")
    dup = tmp_path / "dup.c3d"
    write_c3d(dup, TRCData.from_arrays([0, 0.01], ["A", "B"], np.ones((2, 2, 3)), rate=100))
    c = ezc3d.c3d(str(dup))
    c["parameters"]["POINT"]["LABELS"]["value"] = ["A", "A"]
    c.write(str(dup))
    with pytest.raises(ReadError, match="duplicate marker label 'A'"):
        read_markers(dup)


def test_missing_ezc3d_names_the_extra(tmp_path, monkeypatch):
    p = tmp_path / "any.c3d"
    write_c3d(p, TRCData.from_arrays([0, 0.01], ["A"], np.ones((2, 1, 3)), rate=100))
    monkeypatch.setitem(sys.modules, "ezc3d", None)          # import ezc3d -> ImportError
    with pytest.raises(ReadError, match=r"osimlite\[c3d\]") as ei:
        read_markers(p)
    assert str(p) in str(ei.value)


# ------------------------------------------------------------------ rotation
def test_rotation_matches_simtk_rotation():
    # SimTK::Rotation(-pi/2, XAxis) * (x, y, z) = (x, z, -y): a Z-up lab into OpenSim's Y-up
    np.testing.assert_array_equal(rotation_matrix("x:-90") @ [1.0, 2.0, 3.0], [1.0, 3.0, -2.0])
    np.testing.assert_array_equal(rotation_matrix("y:90") @ [1.0, 2.0, 3.0], [3.0, 2.0, -1.0])
    np.testing.assert_array_equal(rotation_matrix("z:90") @ [1.0, 2.0, 3.0], [-2.0, 1.0, 3.0])
    # steps apply in order, as successive osimC3D.rotateData calls
    np.testing.assert_array_equal(rotation_matrix("x:-90,y:90"), rotation_matrix("y:90") @ rotation_matrix("x:-90"))
    a = math.radians(30)
    np.testing.assert_allclose(rotation_matrix("z=30"), [[math.cos(a), -math.sin(a), 0],
                                                         [math.sin(a), math.cos(a), 0], [0, 0, 1]], atol=1e-15)
    assert parse_rotation(" X-90 ; z:180 ") == [("x", -90.0), ("z", 180.0)]
    for bad in ("q:90", "x", "x:ninety", ""):
        with pytest.raises(ValueError, match="AXIS:DEGREES"):
            parse_rotation(bad)


@requires_shared
def test_rotate_applies_to_every_format(t06, t06_c3d, tmp_path):
    got = read_markers(t06_c3d, rotate="x:-90")
    base = read_markers(t06_c3d)
    np.testing.assert_array_equal(got.positions[..., 0], base.positions[..., 0])
    np.testing.assert_array_equal(got.positions[..., 1], base.positions[..., 2])
    np.testing.assert_array_equal(got.positions[..., 2], -base.positions[..., 1])
    assert got.metadata["Rotation"] == "x:-90"
    np.testing.assert_array_equal(read_markers(T06, rotate="x:-90,x:90").positions, t06.positions)
    with pytest.raises(ReadError, match="AXIS:DEGREES") as ei:
        read_markers(T06, rotate="w:1")
    assert str(T06) in str(ei.value)


# ------------------------------------------------------------------ convert
def _convert(*args, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "osimlite.convert", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


@requires_shared
def test_convert_cli(t06_c3d, tmp_path):
    out = tmp_path / "T06_from_c3d.trc"
    proc = _convert(t06_c3d, out, "--rotate", "x:-90", "--rotate", "x:90")
    assert proc.returncode == 0, proc.stderr
    assert "51 markers x 471 frames" in proc.stdout
    back = read_trc(out)
    src = read_markers(t06_c3d)
    assert back.marker_names == src.marker_names and back.units == "mm"
    # 16 significant digits, as OpenSim's TRCFileAdapter writes: every double back within 1 ulp
    np.testing.assert_allclose(back.times, src.times, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(np.isnan(back.positions), np.isnan(src.positions))
    ok = ~np.isnan(src.positions)
    np.testing.assert_allclose(back.positions[ok], src.positions[ok], rtol=1e-15, atol=0)
    # errors: a clear message, exit 2 (unusable input), no traceback; never over the input
    proc = _convert(t06_c3d, t06_c3d.with_suffix(".mot"))
    assert proc.returncode == 2 and "must be a .trc" in proc.stderr and "Traceback" not in proc.stderr
    proc = _convert(tmp_path / "nope.c3d", tmp_path / "x.trc")
    assert proc.returncode == 2 and "nope.c3d" in proc.stderr and "Traceback" not in proc.stderr
    proc = _convert(t06_c3d, out, "--rotate", "v:3")
    assert proc.returncode == 2 and "AXIS:DEGREES" in proc.stderr
    trc_in = tmp_path / "in.trc"
    trc_in.write_bytes(out.read_bytes())
    proc = _convert(trc_in, trc_in)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert trc_in.read_bytes() == out.read_bytes()


@requires_shared
@oracle
def test_convert_output_reads_identically_in_opensim(t06_c3d, tmp_path):
    out = tmp_path / "T06_c3d.trc"
    assert _convert(t06_c3d, out).returncode == 0
    got = run_opensim(f"""
import numpy as np
t = osim.TimeSeriesTableVec3({str(out)!r})
names = list(t.getColumnLabels())
times = list(t.getIndependentColumn())
m = t.getMatrix()
vals = [[[m.getElt(r, c)[k] for k in range(3)] for c in range(m.ncol())] for r in range(m.nrow())]
md = osim.MarkerData({str(out)!r})
print(json.dumps({{"names": names, "times": times, "units": t.getTableMetaDataAsString("Units"),
                  "vals": vals, "md_names": list(md.getMarkerNames().get(i) for i in range(md.getNumMarkers())),
                  "md_frames": md.getNumFrames(), "md_rate": md.getDataRate()}}).replace("NaN", "null"))
""")
    ours = read_markers(t06_c3d)
    assert got["names"] == ours.marker_names == got["md_names"]
    assert got["md_frames"] == ours.n_frames and got["md_rate"] == 240.0
    assert got["units"] == "mm"
    np.testing.assert_allclose(np.array(got["times"]), ours.times, rtol=1e-15, atol=0)
    theirs = np.array([[[np.nan if v is None else v for v in p] for p in row] for row in got["vals"]]) * 1e-3
    np.testing.assert_array_equal(np.isnan(theirs), np.isnan(ours.positions))
    ok = ~np.isnan(theirs)
    np.testing.assert_allclose(theirs[ok], ours.positions[ok], rtol=1e-15, atol=0)


# ------------------------------------------------------------------ IK on a .c3d
def on_grid(trc: TRCData, step_mm: float = 2.0 ** -6) -> TRCData:
    """``trc`` rounded to a 1/64 mm grid: such numbers are exact in float32 (what C3D stores)
    and print exactly in a .trc, so a .c3d and a .trc can hold bit-identical data."""
    mm = np.round(trc.positions * 1e3 / step_mm) * step_mm
    return TRCData.from_arrays(trc.times, trc.marker_names, mm * TRC_UNITS["mm"], rate=trc.rate, units="mm")


@requires_shared
def test_ik_on_c3d_equals_ik_on_trc(t06, tmp_path):
    """IK with the setup's marker_file pointing at a .c3d written from S01_PSF_T06 gives the
    coordinates of IK on the .trc of the same numbers, to 1e-9 (C3D stores float32, so the
    trial is first put on a 1/64 mm grid that both formats hold exactly); against the original
    5-digit .trc the .c3d differs only by C3D's float32 rounding (< 0.1 um)."""
    from osimlite.formats.trc import write_trc
    from osimlite.ik import run_ik_setup
    from osimlite.ik.setup import read_ik_setup
    setup = S01 / "ik_setup" / "S01_PSF_T06_IK_Settings.xml"
    st0 = read_ik_setup(setup)
    model = st0.resolve_path(st0.model_file, "model_file")
    grid = on_grid(t06)
    grid.times = np.arange(t06.n_frames) / t06.rate          # the times a C3D file implies
    trc_p, c3d_p = tmp_path / "T06_grid.trc", tmp_path / "T06_grid.c3d"
    write_trc(trc_p, grid)
    write_c3d(c3d_p, grid)
    from_trc, from_c3d = read_markers(trc_p), read_markers(c3d_p)
    np.testing.assert_array_equal(from_c3d.positions, from_trc.positions)     # bit-identical inputs
    text = setup.read_text().replace("../models/S01_RRA_Model_newmass.osim", str(model))
    runs = {}
    for tag, marker_file in (("c3d", c3d_p), ("trc", trc_p)):
        st = tmp_path / f"{tag}_IK_Setup.xml"
        st.write_text(text.replace("../trc/S01_PSF_T06.trc", str(marker_file)))
        runs[tag] = run_ik_setup(st, write=False)
    a, b = runs["c3d"], runs["trc"]
    assert a.coordinate_names == b.coordinate_names and a.coordinates.shape == b.coordinates.shape
    assert a.coordinates.shape[0] > 200
    np.testing.assert_array_equal(a.rows, b.rows)
    np.testing.assert_allclose(a.coordinates, b.coordinates, atol=1e-9, rtol=0)
    np.testing.assert_allclose(a.marker_error_rms, b.marker_error_rms, atol=1e-9, rtol=0)
    # the refinement reads its trials' marker files the same way
    from osimlite import read_model
    from osimlite.refine import Trial, evaluate_trials
    tc, tt = Trial.from_setup(tmp_path / "c3d_IK_Setup.xml"), Trial.from_setup(tmp_path / "trc_IK_Setup.xml")
    assert Path(tc.markers).suffix == ".c3d"
    sc, st_ = evaluate_trials(read_model(model), [tc, tt])
    assert abs(sc.rms_mm - st_.rms_mm) < 1e-9


@requires_shared
def test_marker_rotation_setup_property(t06, t06_c3d, tmp_path):
    """<marker_rotation> in an IK setup rotates the .c3d before IK: a lab file stored Z-up
    (rotated by x:+90 from the model's frame) and read with x:-90 gives the plain run's result."""
    from osimlite.formats.c3d import rotate_markers
    from osimlite.ik import run_ik_setup
    from osimlite.ik.setup import read_ik_setup
    setup = S01 / "ik_setup" / "S01_PSF_T06_IK_Settings.xml"
    st0 = read_ik_setup(setup)
    model = st0.resolve_path(st0.model_file, "model_file")
    lab = tmp_path / "T06_lab.c3d"
    write_c3d(lab, rotate_markers(read_markers(t06_c3d), "x:90"))
    text = setup.read_text().replace("../models/S01_RRA_Model_newmass.osim", str(model))
    plain = tmp_path / "plain.xml"
    plain.write_text(text.replace("../trc/S01_PSF_T06.trc", str(t06_c3d)).replace(
        "<time_range> 0.43 1.53833</time_range>", "<time_range> 0.43 0.6</time_range>"))
    rot = tmp_path / "rot.xml"
    rot.write_text(text.replace("../trc/S01_PSF_T06.trc", str(lab)).replace(
        "<time_range> 0.43 1.53833</time_range>",
        "<time_range> 0.43 0.6</time_range>\n\t\t<marker_rotation>x:-90</marker_rotation>"))
    assert read_ik_setup(rot).marker_rotation == "x:-90"
    a, b = run_ik_setup(plain, write=False), run_ik_setup(rot, write=False)
    np.testing.assert_allclose(a.coordinates, b.coordinates, atol=1e-9, rtol=0)
    # a refinement trial takes the rotation from its IK setup
    from osimlite.refine import Trial
    tr = Trial.from_setup(rot)
    np.testing.assert_array_equal(tr.markers.positions, read_markers(t06_c3d).positions)


# ------------------------------------------------------------------ the validator
@requires_shared
def test_validator_reads_c3d_trials_and_setups(t06, tmp_path):
    from osimlite import validate
    renamed = TRCData.from_arrays(t06.times, ["Sternum_X" if n == "Sternum" else n for n in t06.marker_names],
                                  t06.positions, rate=t06.rate)
    c3d = tmp_path / "T06.c3d"
    write_c3d(c3d, renamed)
    setup = tmp_path / "T06_setup.xml"
    setup.write_text((S01 / "ik_setup" / "S01_PSF_T06_IK_Settings.xml").read_text()
                     .replace("../trc/S01_PSF_T06.trc", str(c3d))
                     .replace("../models/", str(S01 / "models") + "/"))
    rep = validate.run([c3d, setup])
    assert not [f for f in rep.findings if f.rule == "OSL801"]
    # the trial was read and checked against the model the setup names: the renamed marker is seen
    assert any("Sternum" in f.message for f in rep.findings), [f.message for f in rep.findings]
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(b"\0" * 600)
    rep = validate.run([bad])
    f801 = [f for f in rep.findings if f.rule == "OSL801"]
    assert len(f801) == 1 and f801[0].severity == "error" and "not a readable C3D file" in f801[0].message


def test_validator_without_ezc3d_warns(tmp_path, monkeypatch):
    from osimlite import validate
    p = tmp_path / "any.c3d"
    write_c3d(p, TRCData.from_arrays([0, 0.01], ["A"], np.ones((2, 1, 3)), rate=100))
    monkeypatch.setitem(sys.modules, "ezc3d", None)
    f = [f for f in validate.run([p]).findings if f.rule == "OSL801"]
    assert len(f) == 1 and f[0].severity == "warning" and "osimlite[c3d]" in f[0].message
