"""Tests of osimlite.formats.trc: corpus, round trips, properties, OpenSim oracle."""
from __future__ import annotations

import json
import re
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from osimlite.errors import ReadError, WriteError
from osimlite.formats.trc import TRC_UNITS, TRCData, TRCWarning, read_trc, write_trc
from tests.conftest import CORPUS, SHARED, oracle, requires_shared
from tests.formats.roundtrip import assert_arrays_equal, assert_roundtrip, assert_same_bytes
from tests.oracle_util import run_opensim

DIR = CORPUS / "trc"
EXPECTED = {k: v for k, v in json.loads((DIR / "expected.json").read_text()).items() if not k.startswith("_")}
GOOD = sorted(k for k, v in EXPECTED.items() if "error" not in v)
BAD = sorted(k for k, v in EXPECTED.items() if "error" in v)
S01_TRC = SHARED / "price2019" / "S01" / "trc" / "S01_PSF_T06.trc"
RTOL = 2e-15  # 16 significant digits + one unit conversion each way


def _nan(rows):
    return np.array([[np.nan if v is None else v for v in r] for r in rows], dtype=float)


def read_quiet(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TRCWarning)
        return read_trc(path)


def same_trc(a: TRCData, b: TRCData) -> None:
    assert b.marker_names == a.marker_names
    assert b.units == a.units
    assert_arrays_equal(a.times, b.times, rtol=RTOL, what="times")
    assert_arrays_equal(a.positions, b.positions, rtol=RTOL, what="positions")
    assert np.array_equal(a.frame_numbers, b.frame_numbers)
    assert b.rate == pytest.approx(a.rate, rel=1e-15, nan_ok=True)


# ---------------------------------------------------------------- corpus
def test_every_corpus_file_has_an_expectation():
    files = {p.name for p in DIR.glob("*.trc")}
    assert files == set(EXPECTED), f"files without entry: {files - set(EXPECTED)}; " \
                                   f"entries without file: {set(EXPECTED) - files}"


@pytest.mark.parametrize("name", GOOD)
def test_corpus_good(name):
    exp = EXPECTED[name]
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        trc = read_trc(DIR / name)
    got = [str(w.message) for w in rec if issubclass(w.category, TRCWarning)]
    assert len(got) == len(exp["warnings"]), got
    for pat in exp["warnings"]:
        assert any(re.search(pat, g) for g in got), (pat, got)
    assert trc.marker_names == exp["markers"]
    assert trc.units == exp["units"]
    assert trc.rate == exp["rate"]
    assert trc.positions.shape == (len(exp["times"]), len(exp["markers"]), 3)
    assert_arrays_equal(exp["times"], trc.times, what="times")
    assert trc.frame_numbers.tolist() == exp["frame_numbers"]
    assert_arrays_equal(_nan(exp["first_row"]), trc.positions[0], rtol=1e-15, what="first row (m)")
    assert_arrays_equal(_nan(exp["last_row"]), trc.positions[-1], rtol=1e-15, what="last row (m)")
    missing = np.argwhere(np.isnan(trc.positions).any(axis=2)).tolist()
    assert missing == exp["missing"]
    # a marker is missing as a whole Vec3
    assert np.array_equal(np.isnan(trc.positions).any(axis=2), np.isnan(trc.positions).all(axis=2))
    assert set(trc.metadata) == {"DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                                 "OrigDataStartFrame", "OrigNumFrames", "header"}
    assert trc.metadata["header"].startswith("PathFileType")
    assert trc.path == DIR / name


@pytest.mark.parametrize("name", BAD)
def test_corpus_bad(name):
    exp = EXPECTED[name]["error"]
    with pytest.raises(ReadError, match=exp["match"]) as ei:
        read_quiet(DIR / name)
    assert ei.value.line == exp["line"]
    assert ei.value.path == str(DIR / name)
    assert str(DIR / name) in str(ei.value)


@pytest.mark.parametrize("name", GOOD)
def test_corpus_roundtrip(name, tmp_path):
    assert_roundtrip(read_quiet, write_trc, DIR / name, tmp_path, same_trc)


def test_written_layout_is_opensims(tmp_path):
    """Byte layout of the writer (what TRCFileAdapter.write produces; see the oracle test too)."""
    trc = TRCData.from_arrays([0.0, 0.1], ["A", "B b"],
                              np.array([[[0.001, 0.0025, np.nan], [1.5, -0.0001, 0.0]],
                                        [[1 / 3000, 0.0025, 7.0], [1.5, -0.0001, 0.0]]]), rate=10)
    write_trc(tmp_path / "x.trc", trc)
    expected = (b"PathFileType\t4\t(X/Y/Z)\tx.trc\n"
                b"DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
                b"10\t10\t2\t2\tmm\t10\t1\t2\n"
                b"Frame#\tTime\tA\t\t\tB b\t\t\t\n"
                b"\t\tX1\tY1\tZ1\tX2\tY2\tZ2\t\n"
                b"\n"
                b"1\t0\tnan\tnan\tnan\t1500\t-0.1\t0\t\n"
                b"2\t0.1\t0.3333333333333333\t2.5\t7000\t1500\t-0.1\t0\t\n")
    assert_same_bytes(expected, tmp_path / "x.trc")


@pytest.mark.parametrize("units", ["m", "cm", "mm", "METERS"])
def test_write_converts_units(tmp_path, units):
    trc = TRCData.from_arrays([0.0], ["A"], np.array([[[1.25, -0.5, 0.0]]]), units=units)
    write_trc(tmp_path / "u.trc", trc)
    row = (tmp_path / "u.trc").read_text().splitlines()[-1].split("\t")
    assert [float(v) for v in row[2:5]] == pytest.approx(np.array([1.25, -0.5, 0.0]) / TRC_UNITS[units], rel=1e-15)
    back = read_trc(tmp_path / "u.trc")
    assert back.units == units
    assert_arrays_equal(trc.positions, back.positions, rtol=RTOL)


def test_write_override_units(tmp_path):
    trc = read_trc(DIR / "mm_basic.trc")
    write_trc(tmp_path / "m.trc", trc, units="m")
    back = read_trc(tmp_path / "m.trc")
    assert back.units == "m"
    assert_arrays_equal(trc.positions, back.positions, rtol=RTOL)


# ---------------------------------------------------------------- units and header rules
@pytest.mark.parametrize("units", sorted(TRC_UNITS))
def test_every_accepted_unit(tmp_path, units):
    text = (DIR / "mm_basic.trc").read_text().replace("\t100\t3\t2\tmm\t", f"\t100\t3\t2\t{units}\t")
    (tmp_path / "u.trc").write_text(text)
    trc = read_trc(tmp_path / "u.trc")
    assert trc.units == units
    assert trc.positions[0, 0, 0] == pytest.approx(1000 * TRC_UNITS[units], rel=1e-15)


@pytest.mark.parametrize("units", ["Meters", "Mm", "mM", "metres", "inch", "Millimeters", "CentiMeters", "-"])
def test_unknown_units_rejected(tmp_path, units):
    text = (DIR / "mm_basic.trc").read_text().replace("\t100\t3\t2\tmm\t", f"\t100\t3\t2\t{units}\t")
    (tmp_path / "u.trc").write_text(text)
    with pytest.raises(ReadError, match="mm, millimeters, MM, MILLIMETERS, cm, centimeters") as ei:
        read_trc(tmp_path / "u.trc")
    assert ei.value.line == 3 and "u.trc" in str(ei.value) and repr(units) in str(ei.value)


def test_space_separated_header_lines_accepted(tmp_path):
    lines = (DIR / "mm_basic.trc").read_text().split("\n")
    lines[1] = lines[1].replace("\t", " ")
    lines[2] = lines[2].replace("\t", "  ")
    (tmp_path / "s.trc").write_text("\n".join(lines))
    same_trc(read_trc(DIR / "mm_basic.trc"), read_trc(tmp_path / "s.trc"))


def test_lower_case_xyz_labels_and_bom_accepted(tmp_path):
    lines = (DIR / "mm_basic.trc").read_text().split("\n")
    lines[4] = lines[4].lower()
    (tmp_path / "l.trc").write_bytes(b"\xef\xbb\xbf" + "\n".join(lines).encode())
    same_trc(read_trc(DIR / "mm_basic.trc"), read_trc(tmp_path / "l.trc"))


def test_numbers_read_are_written_unchanged(tmp_path):
    """%.16g alone would print 64.192 mm (read as 0.064192 m) as 64.19199999999999."""
    text = (DIR / "mm_basic.trc").read_text().replace("\t1000\t", "\t64.192\t").replace("\t-10.5\t", "\t501.57\t")
    (tmp_path / "in.trc").write_text(text)
    write_trc(tmp_path / "out.trc", read_trc(tmp_path / "in.trc"))
    row = (tmp_path / "out.trc").read_text().split("\n")[6].split("\t")
    assert row[2] == "64.192" and row[5] == "501.57"


def test_wrong_column_count_message(tmp_path):
    lines = (DIR / "mm_basic.trc").read_text().split("\n")
    lines[7] = lines[7] + "5\t6"        # 10 fields: two extra non-empty ones
    (tmp_path / "w.trc").write_text("\n".join(lines))
    with pytest.raises(ReadError, match=r"expected 2\+3\*2 = 8 fields, got 10") as ei:
        read_trc(tmp_path / "w.trc")
    assert ei.value.line == 8


def test_non_integer_frame_number_warns(tmp_path):
    text = (DIR / "mm_basic.trc").read_text().replace("\n2\t0.01\t", "\nx\t0.01\t")
    (tmp_path / "f.trc").write_text(text)
    with pytest.warns(TRCWarning, match="Frame# 'x' is not an integer"):
        trc = read_trc(tmp_path / "f.trc")
    assert trc.frame_numbers.tolist() == [1, 2, 3]


def test_missing_file():
    with pytest.raises(ReadError, match="cannot read file"):
        read_trc(DIR / "does_not_exist.trc")


def test_truncated_header(tmp_path):
    (tmp_path / "t.trc").write_text("PathFileType\t4\n")
    with pytest.raises(ReadError, match="fewer than 5 header lines"):
        read_trc(tmp_path / "t.trc")


def test_duplicate_marker_names(tmp_path):
    text = (DIR / "mm_basic.trc").read_text().replace("\tB\t\t\t", "\tA\t\t\t")
    (tmp_path / "d.trc").write_text(text)
    with pytest.raises(ReadError, match="duplicate marker names: A") as ei:
        read_trc(tmp_path / "d.trc")
    assert ei.value.line == 4


# ---------------------------------------------------------------- the TRCData API
def test_api():
    trc = read_trc(DIR / "nan_and_empty.trc")
    assert (trc.n_frames, trc.n_markers) == (4, 3)
    assert trc.marker_index("B") == 1
    with pytest.raises(KeyError, match="no marker 'Q'"):
        trc.marker_index("Q")
    sub = trc.select(["C", "A"])
    assert sub.marker_names == ["C", "A"]
    assert_arrays_equal(trc.positions[:, [2, 0]], sub.positions)
    sub.positions[:] = 0
    assert not np.all(trc.positions[~np.isnan(trc.positions)] == 0), "select must copy"
    df = trc.to_dataframe()
    assert list(df.columns) == ["time", "A_x", "A_y", "A_z", "B_x", "B_y", "B_z", "C_x", "C_y", "C_z"]
    assert df.index.name == "frame" and df.index.tolist() == [1, 2, 3, 4]
    assert_arrays_equal(trc.positions.reshape(4, 9), df.iloc[:, 1:].to_numpy())
    assert df.attrs["units"] == "m" and df.attrs["file_units"] == "mm"


def test_from_arrays_defaults_and_validation():
    pos = np.zeros((3, 2, 3))
    pos[1, 0, 2] = np.nan
    trc = TRCData.from_arrays([0, 0.5, 1.0], ["a", "b"], pos)
    assert trc.rate == 2.0 and trc.units == "mm" and trc.frame_numbers.tolist() == [1, 2, 3]
    assert np.isnan(trc.positions[1, 0]).all(), "a NaN component makes the whole Vec3 NaN"
    assert not np.isnan(pos[1, 0, :2]).any(), "from_arrays must not modify its input"
    assert np.isnan(TRCData.from_arrays([0.0], ["a"], np.zeros((1, 1, 3))).rate)
    with pytest.raises(ValueError, match="shape"):
        TRCData.from_arrays([0, 1], ["a"], np.zeros((2, 2, 3)))
    with pytest.raises(ValueError, match="duplicate"):
        TRCData.from_arrays([0], ["a", "a"], np.zeros((1, 2, 3)))
    with pytest.raises(ValueError, match="cannot be written"):
        TRCData.from_arrays([0], ["a\tb"], np.zeros((1, 1, 3)))
    with pytest.raises(ValueError, match="units"):
        TRCData.from_arrays([0], ["a"], np.zeros((1, 1, 3)), units="Meters")


def test_write_refuses_to_overwrite_its_input(tmp_path):
    src = tmp_path / "in.trc"
    src.write_bytes((DIR / "mm_basic.trc").read_bytes())
    trc = read_trc(src)
    with pytest.raises(WriteError, match="refusing to overwrite"):
        write_trc(src, trc)
    assert src.read_bytes() == (DIR / "mm_basic.trc").read_bytes()


# ---------------------------------------------------------------- real data
@requires_shared
def test_s01_roundtrip_and_speed(tmp_path):
    read_trc(S01_TRC)
    t0 = time.perf_counter()
    trc = read_trc(S01_TRC)
    elapsed = time.perf_counter() - t0
    assert trc.positions.shape[1:] == (51, 3) and trc.n_frames > 400
    assert elapsed < 0.1, f"reading {S01_TRC.name} took {elapsed * 1e3:.1f} ms"
    # raw file numbers x 0.001, exactly
    row = S01_TRC.read_text().split("\n")[6].split("\t")
    raw = np.array([float(v) for v in row[2:]]).reshape(51, 3) * 0.001
    assert_arrays_equal(raw, trc.positions[0])
    _, _, out = assert_roundtrip(read_trc, write_trc, S01_TRC, tmp_path, same_trc)
    # numbers read from a file are written back unchanged (no 64.19199999999999 artefacts)
    src = [r.split("\t")[:-1] if r.endswith("\t") else r.split("\t") for r in S01_TRC.read_text().split("\n")[6:] if r]
    ours = [r.split("\t")[:-1] for r in out.read_text().split("\n")[6:] if r]
    assert len(src) == len(ours)
    for a, b in zip(src, ours):
        assert [x if x != "NaN" else "nan" for x in a[1:]] == b[1:]


# ---------------------------------------------------------------- properties
_name_chars = st.characters(min_codepoint=33, max_codepoint=0x24F, blacklist_categories=("Cs", "Cc", "Z"))
_names = st.lists(st.text(_name_chars, min_size=1, max_size=8).flatmap(
    lambda s: st.sampled_from([s, s[:1] + " " + s[1:]] if len(s) > 1 else [s])),
    min_size=0, max_size=5, unique=True)
_value = st.one_of(st.just(0.0), st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False).filter(
    lambda v: v == 0 or abs(v) > 1e-6))


@st.composite
def trc_data(draw):
    names = draw(_names)
    T = draw(st.integers(1, 6))
    vals = np.array(draw(st.lists(_value, min_size=T * len(names) * 3, max_size=T * len(names) * 3)),
                    dtype=float).reshape(T, len(names), 3)
    mask = np.array(draw(st.lists(st.booleans(), min_size=vals.size, max_size=vals.size)), dtype=bool)
    vals[mask.reshape(vals.shape) & draw(st.booleans())] = np.nan
    times = np.cumsum(draw(st.lists(st.floats(1e-4, 10), min_size=T, max_size=T))) - 1.0
    units = draw(st.sampled_from(sorted(TRC_UNITS)))
    return TRCData.from_arrays(times, names, vals, units=units, rate=draw(st.sampled_from([60, 100, 240.5])))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(trc=trc_data())
def test_property_write_read(trc):
    with tempfile.TemporaryDirectory() as d:
        assert_roundtrip(read_trc, write_trc, trc, Path(d), same_trc, suffix=".trc", idempotent=False)


@st.composite
def trc_text_variants(draw):
    """The same data in every tolerated layout: CRLF, blank lines, trailing tabs, spaces."""
    nl = draw(st.sampled_from(["\n", "\r\n"]))
    blank = draw(st.integers(0, 3))
    trailing = draw(st.sampled_from(["", "\t", "\t\t", "\t \t"]))
    spaces = draw(st.booleans())
    lines = (DIR / "mm_basic.trc").read_text().split("\n")
    head, rows = lines[:5], [r for r in lines[6:] if r]
    rows = [(" ".join(r.split()) if spaces else r.rstrip("\t") + trailing) for r in rows]
    return nl.join(head + [""] * blank + rows) + nl * draw(st.integers(0, 2)), spaces, trailing


@settings(max_examples=40, deadline=None)
@given(v=trc_text_variants())
def test_property_layout_variants(v):
    text, spaces, trailing = v
    ref = read_trc(DIR / "mm_basic.trc")
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "v.trc"
        p.write_bytes(text.encode())
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            got = read_trc(p)
    msgs = [str(w.message) for w in rec]
    assert any("space-separated" in m for m in msgs) == spaces
    assert any("more than one tab" in m for m in msgs) == (not spaces and len(trailing) > 1)
    same_trc(ref, got)


# ---------------------------------------------------------------- OpenSim oracle
_READ_ALL = """
import math
out = {}
for f in FILES:
    try:
        t = osim.TimeSeriesTableVec3(f)
        m = [[[t.getRowAtIndex(i)[j][k] for k in range(3)] for j in range(t.getNumColumns())]
             for i in range(t.getNumRows())]
        out[f] = {"labels": list(t.getColumnLabels()), "times": list(t.getIndependentColumn()),
                  "units": t.getTableMetaDataString("Units"),
                  "raw": [[[None if math.isnan(v) else v for v in p] for p in r] for r in m]}
    except Exception as e:
        out[f] = {"error": str(e)}
print(json.dumps(out))
"""


def _opensim_read(files, cwd):
    return run_opensim(f"FILES = {json.dumps([str(f) for f in files])}\n" + _READ_ALL, cwd=cwd)


def _check_same(got: dict, trc: TRCData, what: str):
    assert "error" not in got, f"{what}: OpenSim failed: {got.get('error')}"
    assert got["labels"] == trc.marker_names, what
    assert_arrays_equal(trc.times, got["times"], rtol=RTOL, what=f"{what} times")
    raw = _nan([[v for p in r for v in p] for r in got["raw"]]).reshape(trc.positions.shape) \
        if trc.n_frames and trc.n_markers else np.zeros(trc.positions.shape)
    partial = np.isnan(raw).any(axis=2) & ~np.isnan(raw).all(axis=2)
    raw[np.isnan(raw).any(axis=2)] = np.nan     # our rule: one missing component -> whole Vec3 NaN
    assert_arrays_equal(trc.positions, raw * TRC_UNITS[got["units"]], rtol=1e-15, what=f"{what} positions")
    return partial


@oracle
def test_oracle_corpus_as_recorded(tmp_path):
    """OpenSim 4.6 does with each corpus file what expected.json records."""
    res = _opensim_read([DIR / n for n in sorted(EXPECTED)], cwd=tmp_path)
    for name, exp in EXPECTED.items():
        got = res[str(DIR / name)]
        if exp["opensim"] == "error":
            assert "error" in got, f"{name}: OpenSim read it"
        elif exp["opensim"] == "accepts":
            assert "error" not in got, f"{name}: OpenSim rejected it: {got.get('error')}"
        else:
            partial = _check_same(got, read_quiet(DIR / name), name)
            # OpenSim's table keeps the numeric components of a marker with a non-numeric field
            assert partial.any() == (exp["opensim"] == "same_but_partial_nan"), name


@oracle
def test_oracle_reads_what_we_write(tmp_path):
    rng = np.random.default_rng(7)
    files, objs = [], []
    for k, units in enumerate(["mm", "m", "cm", "MILLIMETERS"]):
        pos = rng.normal(scale=0.8, size=(25, 7, 3)) * 10.0 ** rng.integers(-3, 2, size=(25, 7, 1))
        pos[rng.random((25, 7)) < 0.15] = np.nan
        pos[3, 2, 1] = np.nan            # a single NaN component
        trc = TRCData.from_arrays(np.arange(25) / 240 + 0.1, [f"M{j}" if j % 2 else f"Mk {j}" for j in range(7)],
                                  pos, units=units, rate=240)
        f = tmp_path / f"ours_{k}.trc"
        write_trc(f, trc)
        files.append(f)
        objs.append(trc)
    if SHARED.is_dir():
        s01 = read_trc(S01_TRC)
        write_trc(tmp_path / "s01.trc", s01)
        files.append(tmp_path / "s01.trc")
        objs.append(s01)
    res = _opensim_read(files, cwd=tmp_path)
    for f, trc in zip(files, objs):
        _check_same(res[str(f)], trc, f.name)


@oracle
@requires_shared
def test_oracle_reads_s01_like_us(tmp_path):
    res = _opensim_read([S01_TRC], cwd=tmp_path)[str(S01_TRC)]
    _check_same(res, read_trc(S01_TRC), S01_TRC.name)


@oracle
def test_oracle_writer_bytes(tmp_path):
    """Our writer gives the bytes OpenSim's TRCFileAdapter.write gives for the same table."""
    # binary-exact values: 16 and 15 significant digits print the same (see _format_numbers)
    trc = TRCData.from_arrays([0.0, 0.125, 0.5], ["A", "B b", "C"],
                              np.array([[[0.125, 1.5, np.nan], [-0.25, 0.0625, 2.0], [1.0, 0.5, 4.0]]] * 3),
                              rate=240, units="m")
    ours = tmp_path / "ours" / "x.trc"
    ours.parent.mkdir()
    write_trc(ours, trc)
    script = f"""
t = osim.TimeSeriesTableVec3({str(ours)!r})
osim.TRCFileAdapter().write(t, {str(tmp_path / 'x.trc')!r})
print(json.dumps({{"ok": True}}))
"""
    run_opensim(script, cwd=tmp_path)
    assert_same_bytes(tmp_path / "x.trc", ours)


# ---------------------------------------------------------------- the vectorised number parser
_PLAIN = st.from_regex(r"[+-]?[0-9]{0,9}(\.[0-9]{0,8})?", fullmatch=True)
_ODD = st.sampled_from(["", "NaN", "nan", "-nan", "1e5", "1.5E-3", "abc", "+", "-", ".", "5.", ".5", "-.5", "-0",
                        "1.2.3", "1-2", " 3.5", "3.5 ", "007.25", "1_0", "inf", "-inf", "12345678901234567890",
                        "9007199254740993", "900719925474099.3", "0.1000000000000000055", "+-1", "1+", "1..2"])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(_PLAIN, _PLAIN, _PLAIN, _ODD), min_size=4, max_size=400), st.integers(1, 4))
def test_block_parser_equals_float_of_every_field(tokens, n_fields):
    """The vectorised parser of the data block gives exactly float(token) (NaN where the
    row-by-row reader gives NaN) and flags the same malformed cells, on short (one 64-bit word
    per field) and long fields alike."""
    from osimlite.formats.trc import _parse_block, _parse_tokens
    tokens = tokens[:len(tokens) // n_fields * n_fields]
    if not tokens:
        return
    n_rows = len(tokens) // n_fields
    got, bad, toks = _parse_block(("\t".join(tokens) + "\t").encode(), n_rows, n_fields)
    want, bad_want = _parse_tokens(tokens, n_rows, n_fields)
    same = ((got == want) | (np.isnan(got) & np.isnan(want))) & (np.signbit(got) == np.signbit(want))
    assert same.all(), [(tokens[i], got.flat[i], want.flat[i]) for i in np.flatnonzero(~same.ravel())[:3]]
    assert bad == bad_want
    assert [toks[i] for i in range(len(tokens))] == tokens


def test_word_parser_every_sign_point_and_length_is_float():
    """The 8-byte word path of ``_parse_block`` (byte classes by SWAR, the point's position by one
    multiply) against ``float`` for tokens of every length 1..16 with every point position and
    sign, and odd spellings; empty and unparsable fields are NaN."""
    import random

    from osimlite.formats.trc import _parse_block
    rng = random.Random(11)
    toks = []
    for n in range(1, 17):
        for dot in range(-1, n):
            for sign in ("", "-", "+"):
                for _ in range(4):
                    d = [rng.choice("0123456789") for _ in range(n)]
                    if dot >= 0:
                        d[dot] = "."
                    toks.append(sign + "".join(d))
        toks += ["".join(rng.choice("0123456789.-+eE x,") for _ in range(n)) for _ in range(40)]
    toks += ["", "NaN", "nan", ".", "-.", "+", "-", "1e5", " 1.0", "1.0 ", "..1", "1..", "-0", "-0.0", ".5", "5.",
             "+.5", "-5.", "+-1", "1-", "00000000", "-0000000", "99999999", "9007199254740993"]
    short = [t for t in toks if len(t) <= 8]          # one word per field (K = 1), then two (K = 2)
    for tokens in (short, toks):
        tokens = tokens + ["1"] * (-len(tokens) % 7)
        flat = _parse_block(("\t".join(tokens) + "\t").encode(), len(tokens) // 7, 7)[0].ravel()
        for t, v in zip(tokens, flat.tolist()):
            try:
                ref = float(t)
            except ValueError:
                ref = float("nan")
            assert (v == ref and np.signbit(v) == np.signbit(ref)) or (np.isnan(v) and np.isnan(ref)), (t, v, ref)
