"""Tests of osimlite.formats.storage: corpus, byte-exact OpenSim files, properties, oracle."""
from __future__ import annotations

import json
import re
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, strategies as st

from osimlite.errors import ReadError, WriteError
from osimlite.formats.storage import (MOTION_DESCRIPTION, StorageWarning, read_mot, read_sto, write_mot,
                                      write_sto)
from tests.conftest import CORPUS, SHARED, oracle, requires_shared
from tests.formats.roundtrip import assert_arrays_equal, assert_roundtrip, assert_same_bytes
from tests.oracle_util import run_opensim

DIR = CORPUS / "storage"
EXPECTED = {k: v for k, v in json.loads((DIR / "expected.json").read_text()).items() if not k.startswith("_")}
GOOD = sorted(k for k, v in EXPECTED.items() if "error" not in v)
BAD = sorted(k for k, v in EXPECTED.items() if "error" in v)
PRICE = SHARED / "price2019"
MODELS = SHARED / "opensim-models"


def _ik_outputs():
    if not PRICE.is_dir():
        return []
    return sorted(PRICE.glob("S0*/reference/opensim-4.6*/manual/*_ik*.*"))


def read_quiet(path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StorageWarning)
        return read_mot(path, **kw)


def write_like(path, df):
    """Write ``df`` back with the header it was read with."""
    a = df.attrs
    write_mot(path, df, in_degrees=bool(a.get("inDegrees")), name=a.get("name") or "table",
              description=a.get("description", []))


def same_table(a: pd.DataFrame, b: pd.DataFrame) -> None:
    assert list(a.columns) == list(b.columns)
    assert_arrays_equal(a.to_numpy(), b.to_numpy(), what="values")


def as_printed(df: pd.DataFrame) -> np.ndarray:
    """The values as '%16.8f' writes them."""
    return np.vectorize(lambda v: float("%.8f" % v), otypes=[float])(df.to_numpy(dtype=float))


# ---------------------------------------------------------------- corpus
def test_every_corpus_file_has_an_expectation():
    files = {p.name for p in DIR.iterdir() if p.suffix in (".mot", ".sto")}
    assert files == set(EXPECTED), f"files without entry: {files - set(EXPECTED)}; " \
                                   f"entries without file: {set(EXPECTED) - files}"


@pytest.mark.parametrize("name", GOOD)
def test_corpus_good(name):
    exp = EXPECTED[name]
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        df = read_mot(DIR / name)
    got = [str(w.message) for w in rec if issubclass(w.category, StorageWarning)]
    assert len(got) == len(exp["warnings"]), got
    for pat in exp["warnings"]:
        assert any(re.search(pat, g) for g in got), (pat, got)
    assert list(df.columns) == exp["columns"]
    assert len(df) == exp["n_rows"]
    a = df.attrs
    assert a["format"] == exp["format"]
    for key in ("name", "version", "inDegrees", "nRows", "nColumns"):
        assert a[key] == exp[key], key
    if "description" in exp:
        assert a["description"] == exp["description"]
    assert_arrays_equal(np.array(exp["first_row"], dtype=float), df.iloc[0].to_numpy(), what="first row")
    assert_arrays_equal(np.array(exp["last_row"], dtype=float), df.iloc[-1].to_numpy(), what="last row")
    assert a["path"] == str(DIR / name)
    assert isinstance(a["metadata"], dict)


@pytest.mark.parametrize("name", BAD)
def test_corpus_bad(name):
    exp = EXPECTED[name]["error"]
    with pytest.raises(ReadError, match=exp["match"]) as ei:
        read_quiet(DIR / name)
    assert ei.value.line == exp["line"]
    assert str(DIR / name) in str(ei.value)


@pytest.mark.parametrize("name", GOOD)
def test_corpus_roundtrip(name, tmp_path):
    exact = EXPECTED[name].get("byte_exact", False)
    assert_roundtrip(read_quiet, write_like, DIR / name, tmp_path,
                     lambda a, b: assert_arrays_equal(as_printed(a), b.to_numpy(), what=name),
                     same_bytes_as_src=exact)


def test_read_sto_is_read_mot():
    assert read_sto is read_mot


def test_headerless_labels():
    df = read_mot(DIR / "headerless.sto", labels=["time", "tse", "rms", "max"])
    assert list(df.columns) == ["time", "tse", "rms", "max"]
    with pytest.raises(ReadError, match="3 labels given for a headerless file with 4 columns"):
        read_mot(DIR / "headerless.sto", labels=["time", "a", "b"])


def test_metadata_raw_values():
    a = read_mot(DIR / "simm_legacy.mot").attrs
    assert a["metadata"]["range"] == "0.000000 0.020000"
    assert a["metadata"]["#"] == "SIMM Motion File Header:"
    assert a["metadata"]["datacolumns"] == "3" and a["metadata"]["otherdata"] == "1"
    b = read_mot(DIR / "timeseries_vec3.sto").attrs
    assert b["metadata"]["Units"] == "m" and b["metadata"]["OpenSimVersion"] == "4.6"
    assert b["DataType"] == "Vec3"


# ---------------------------------------------------------------- header edge cases
def _write(tmp_path, text, name="x.mot"):
    p = tmp_path / name
    p.write_bytes(text.encode())
    return p


def test_angles_line_version0(tmp_path):
    p = _write(tmp_path, "m\nnRows=1\nnColumns=2\nAngles are in radians.\nendheader\ntime\tq\n0\t1\n")
    assert read_mot(p).attrs["inDegrees"] is False  # overrides the .mot-is-degrees rule


def test_bad_indegrees_value_warns(tmp_path):
    p = _write(tmp_path, "m\nversion=1\nnRows=1\nnColumns=2\ninDegrees=maybe\nendheader\ntime\tq\n0\t1\n")
    with pytest.warns(StorageWarning, match="inDegrees='maybe'"):
        assert read_mot(p).attrs["inDegrees"] is None


def test_non_integer_nrows(tmp_path):
    p = _write(tmp_path, "m\nversion=1\nnRows=three\nnColumns=2\nendheader\ntime\tq\n0\t1\n")
    with pytest.raises(ReadError, match="nRows='three' is not an integer") as ei:
        read_mot(p)
    assert ei.value.line == 3


def test_unsupported_datatype(tmp_path):
    p = _write(tmp_path, "DataType=Mat33\nversion=3\nendheader\ntime\tq\n0\t1\n", "x.sto")
    with pytest.raises(ReadError, match="DataType='Mat33' is not supported") as ei:
        read_mot(p)
    assert ei.value.line == 1


def test_vec3_wrong_component_count(tmp_path):
    p = _write(tmp_path, "DataType=Vec3\nversion=3\nendheader\ntime\tA\n0\t1,2,3\n0.1\t1,2\n", "x.sto")
    with pytest.raises(ReadError, match="expected 3 comma-separated components") as ei:
        read_mot(p)
    assert ei.value.line == 6


def test_empty_and_missing_file(tmp_path):
    with pytest.raises(ReadError, match="file is empty"):
        read_mot(_write(tmp_path, "\n\n"))
    with pytest.raises(ReadError, match="cannot read file"):
        read_mot(tmp_path / "nope.mot")
    with pytest.raises(ReadError, match="no column labels"):
        read_mot(_write(tmp_path, "m\nversion=1\nendheader\n\n"))


def test_bom_and_case_of_time_label(tmp_path):
    p = tmp_path / "b.mot"
    p.write_bytes(b"\xef\xbb\xbfm\nversion=1\nnRows=1\nnColumns=2\nendheader\nTime\tq\n0\t1\n")
    df = read_mot(p)
    assert list(df.columns) == ["time", "q"] and df.attrs["name"] == "m"


def test_ncolumns_mismatch_warns(tmp_path):
    p = _write(tmp_path, "m\nversion=1\nnRows=1\nnColumns=3\nendheader\ntime\tq\n0\t1\n")
    with pytest.warns(StorageWarning, match="nColumns=3 but the label line has 2 labels"):
        read_mot(p)


def test_storage_skips_blank_lines_in_data(tmp_path):
    p = _write(tmp_path, "m\nversion=1\nnRows=2\nnColumns=2\nendheader\n\ntime\tq\n\n0\t1\n\n0.1\t2\n")
    df = read_mot(p)
    assert df["q"].tolist() == [1.0, 2.0]


@requires_shared
def test_simm_file_with_duplicate_labels():
    f = MODELS / "gait2392_simbody" / "OutputReference" / "subject01_walk1_ik.mot"
    with pytest.warns(StorageWarning, match="duplicate column labels kept"):
        df = read_mot(f)
    assert df.shape == (211, 165) and df.attrs["format"] == "simm" and df.attrs["inDegrees"] is True
    assert df.attrs["name"] == "first trial"
    assert list(df.columns).count("ground_force_vx") == 2
    assert df["time"].iloc[0] == 0.5 and df["pelvis_tx"].iloc[0] == 0.5897903832585103


@requires_shared
def test_price_ikerrors_with_typo():
    files = sorted(PRICE.glob("S0*/reference/paper-opensim-3.3/manual/*_ik_marker_errors.sto"))
    assert len(files) >= 15
    for f in files:
        df = read_quiet(f)
        assert list(df.columns) == ["time", "total_squared_error", "marker_error_RMS", "marker_error_max"], f
        assert len(df) == df.attrs["nRows"] and df.attrs["inDegrees"] is False
        assert np.all(np.diff(df["time"]) > 0) and np.all(df.iloc[:, 1:] >= 0)


# ---------------------------------------------------------------- byte-exact against OpenSim's own files
@requires_shared
@pytest.mark.parametrize("src", _ik_outputs(), ids=lambda p: f"{p.parts[-5]}/{p.parts[-3]}/{p.name}")
def test_byte_exact_ik_outputs(src, tmp_path):
    """What the IK tool will call: write_mot(p, q) / write_sto(p, errors, name) reproduce OpenSim."""
    df = read_mot(src)
    out = tmp_path / src.name
    if src.suffix == ".mot":
        assert df.attrs["inDegrees"] is True and df.attrs["description"] == MOTION_DESCRIPTION
        write_mot(out, df)
    else:
        assert df.attrs["inDegrees"] is False
        write_sto(out, df, "Model Marker Errors from IK")
    assert_same_bytes(src, out)


@requires_shared
@pytest.mark.parametrize("src", [
    "gait2392_simbody/reference/opensim-4.6/subject01_static_output.mot",
    "gait2392_simbody/reference/opensim-4.6/subject01_walk1_ik.mot",
    "gait2392_simbody/reference/opensim-4.6/subject01_walk1_ik_marker_errors.sto",
    "arm26/reference/opensim-4.6/arm26_elbow_flex_ik.mot",
    "arm26/OutputReference/arm26_InverseKinematics.mot",   # older OpenSim: 'Angles are in degrees.'
])
def test_byte_exact_other_opensim_files(src, tmp_path):
    assert_roundtrip(read_mot, write_like, MODELS / src, tmp_path, same_table, same_bytes_as_src=True)


def test_writer_layout(tmp_path):
    df = pd.DataFrame({"time": [0.0, 0.00833333333], "q": [-0.0339442312, 123456.123456789],
                       "r": [np.nan, -0.0]})
    write_mot(tmp_path / "a.mot", df)
    expected = ("Coordinates\nversion=1\nnRows=2\nnColumns=3\ninDegrees=yes\n\n"
                "Units are S.I. units (second, meters, Newtons, ...)\n"
                "If the header above contains a line with 'inDegrees', this indicates whether rotational values "
                "are in degrees (yes) or radians (no).\n\nendheader\n"
                "time\tq\tr\n"
                "      0.00000000\t     -0.03394423\t             nan\n"
                "      0.00833333\t 123456.12345679\t     -0.00000000\n").encode()
    assert_same_bytes(expected, tmp_path / "a.mot")
    write_mot(tmp_path / "b.sto", df.set_index("time"), in_degrees=False, name="states",
              description="free text\nsecond line")
    assert (tmp_path / "b.sto").read_text().startswith(
        "states\nversion=1\nnRows=2\nnColumns=3\ninDegrees=no\nfree text\nsecond line\nendheader\ntime\tq\tr\n")


def test_writer_rejects(tmp_path):
    df = pd.DataFrame({"time": [0.0], "a b": [1.0]})
    with pytest.raises(ValueError, match="split labels on whitespace"):
        write_mot(tmp_path / "x.mot", df)
    with pytest.raises(ValueError, match="needs a 'time' column"):
        write_mot(tmp_path / "x.mot", pd.DataFrame({"a": [1.0]}))
    with pytest.raises(ValueError, match="first column must be 'time'"):
        write_mot(tmp_path / "x.mot", pd.DataFrame({"a": [1.0], "time": [0.0]}))
    with pytest.raises(ValueError, match="one non-empty line"):
        write_mot(tmp_path / "x.mot", pd.DataFrame({"time": [0.0]}), name="two\nlines")
    assert not list(tmp_path.iterdir()), "nothing may be written when the writer refuses"


def test_write_refuses_to_overwrite_its_input(tmp_path):
    src = tmp_path / "in.mot"
    src.write_bytes((DIR / "storage1_degrees.mot").read_bytes())
    with pytest.raises(WriteError, match="refusing to overwrite"):
        write_mot(src, read_mot(src))


# ---------------------------------------------------------------- properties
_label = st.text(st.characters(min_codepoint=33, max_codepoint=0x17F, blacklist_categories=("Cs", "Cc", "Z")),
                 min_size=1, max_size=10).filter(lambda s: s.lower() != "time")
_num = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@st.composite
def tables(draw):
    labels = draw(st.lists(_label, min_size=0, max_size=6, unique=True))
    n = draw(st.integers(0, 6))
    data = {"time": np.sort(np.array(draw(st.lists(st.floats(0, 100), min_size=n, max_size=n)), dtype=float))}
    for lab in labels:
        col = np.array(draw(st.lists(_num, min_size=n, max_size=n)), dtype=float)
        if n and draw(st.booleans()):
            col[draw(st.integers(0, n - 1))] = draw(st.sampled_from([np.nan, np.inf, -np.inf, -0.0]))
        data[lab] = col
    return pd.DataFrame(data)


@settings(max_examples=60, deadline=None)
@given(df=tables(), deg=st.booleans(), name=st.sampled_from(["Coordinates", "Model Marker Errors from IK", "x"]),
       desc=st.sampled_from([None, "", ["", "some text", ""], "a\nb\n"]))
def test_property_write_read(df, deg, name, desc):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "t.mot"
        write_mot(p, df, in_degrees=deg, name=name, description=desc)
        back = read_mot(p)
        assert list(back.columns) == list(df.columns)
        assert_arrays_equal(as_printed(df), back.to_numpy(), what="values")
        a = back.attrs
        assert (a["name"], a["version"], a["inDegrees"], a["nRows"], a["nColumns"], a["format"]) == \
               (name, 1, deg, len(df), df.shape[1], "storage1")
        expected_desc = MOTION_DESCRIPTION if desc is None else \
            ([] if desc == "" else (desc if isinstance(desc, list) else desc.splitlines()))
        assert a["description"] == expected_desc
        # writing what we read gives the same bytes (the printed precision is a fixed point)
        write_like(Path(d) / "u.mot", back)
        assert_same_bytes(p, Path(d) / "u.mot")


@st.composite
def header_variants(draw):
    """One small table under every header spelling the readers accept."""
    fmt = draw(st.sampled_from(["storage1", "simm", "timeseries"]))
    sep = "\t" if fmt == "timeseries" else draw(st.sampled_from(["\t", " ", "  ", " \t"]))
    sp = draw(st.sampled_from(["", " ", "\t"]))                    # trailing whitespace on header lines
    kv = lambda k, v: draw(st.sampled_from([f"{k}={v}", f"{k} = {v}"] if fmt == "timeseries"
                                           else [f"{k}={v}", f"{k} {v}", f"{k}\t{v}"])) + sp
    deg = draw(st.sampled_from([None, True, False]))
    lines = []
    name = draw(st.sampled_from([None, "Coordinates", "my motion"])) if fmt != "timeseries" else None
    if name:
        lines.append(name + sp)
    keys = []
    if fmt == "storage1":
        keys.append(kv("version", 1))
    if fmt == "timeseries":
        keys += [kv("DataType", "double"), kv("version", 3)]
    keys.append(kv(draw(st.sampled_from(["nRows", "nr", "datarows"])), 3))
    keys.append(kv(draw(st.sampled_from(["nColumns", "nc", "datacolumns"])), 3))
    if deg is not None:
        keys.append(kv("inDegrees", draw(st.sampled_from(["yes", "y"] if deg else ["no", "n"]))))
    lines += draw(st.permutations(keys))
    lines += draw(st.lists(st.sampled_from(["", "Units are S.I. units", "free comment (x, y)"]), max_size=3))
    lines.append(draw(st.sampled_from(["endheader", "endheader ", " endheader\t"])))
    lines += [""] * draw(st.integers(0, 2)) if fmt != "timeseries" else []
    lines.append(sep.join(["time", "q1", "q2"]) + draw(st.sampled_from(["", sep])) * (sep != " \t"))
    rows = [[0, 1.5, -2], [0.01, 2.5e-3, 1e5], [0.02, -0.0, 3.25]]
    style = draw(st.sampled_from(["%g", "%.8f", "%16.8f", "%r"]))
    for r in rows:
        lines.append(sep.join((style % v) if style != "%r" else repr(float(v)) for v in r))
    nl = draw(st.sampled_from(["\n", "\r\n"]))
    suffix = draw(st.sampled_from([".mot", ".sto"]))
    text = nl.join(lines) + nl
    if deg is None and fmt == "simm" and suffix == ".mot":
        deg = True
    return text, suffix, fmt, deg, name, np.array(rows, dtype=float)


@settings(max_examples=80, deadline=None)
@given(v=header_variants())
def test_property_header_variants(v):
    text, suffix, fmt, deg, name, rows = v
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"h{suffix}"
        p.write_bytes(text.encode())
        with warnings.catch_warnings():
            warnings.simplefilter("error", StorageWarning)   # a consistent header gives no warning
            df = read_mot(p)
    assert list(df.columns) == ["time", "q1", "q2"]
    assert_arrays_equal(rows, df.to_numpy(), what=repr(text))
    a = df.attrs
    assert (a["format"], a["inDegrees"], a["name"], a["nRows"], a["nColumns"]) == (fmt, deg, name, 3, 3), text


# ---------------------------------------------------------------- OpenSim oracle
_READ_ALL = """
import math
def clean(x): return None if math.isnan(x) else x
out = {}
for f in FILES:
    r = {}
    try:
        s = osim.Storage(f)
        lab = s.getColumnLabels()
        rows = []
        for i in range(s.getSize()):
            sv = s.getStateVector(i); d = sv.getData()
            rows.append([sv.getTime()] + [clean(d.get(k)) for k in range(d.getSize())])
        r["storage"] = {"labels": [lab.get(i) for i in range(lab.getSize())], "rows": rows,
                        "inDegrees": s.isInDegrees()}
    except Exception as e:
        r["storage"] = {"error": str(e)}
    try:
        t = osim.TimeSeriesTable(f)
        r["table"] = {"labels": ["time"] + list(t.getColumnLabels()),
                      "rows": [[t.getIndependentColumn()[i]] + [clean(t.getRowAtIndex(i)[j]) for j in range(t.getNumColumns())]
                               for i in range(t.getNumRows())]}
    except Exception as e:
        r["table"] = {"error": str(e)}
    out[f] = r
print(json.dumps(out))
"""


def _opensim_read(files, cwd):
    return run_opensim(f"FILES = {json.dumps([str(f) for f in files])}\n" + _READ_ALL, cwd=cwd)


def _rows(got):
    return np.array([[np.nan if v is None else v for v in r] for r in got["rows"]], dtype=float)


def _same(got: dict, df: pd.DataFrame, what: str, printed: bool = False) -> bool:
    if "error" in got or got["labels"] != list(df.columns):
        return False
    mine = as_printed(df) if printed else df.to_numpy(dtype=float)
    theirs = _rows(got).reshape(mine.shape) if len(got["rows"]) else np.zeros(mine.shape)
    return theirs.shape == mine.shape and np.array_equal(theirs, mine, equal_nan=True)


@oracle
def test_oracle_corpus_as_recorded(tmp_path):
    """OpenSim's Storage and TimeSeriesTable readers do with each corpus file what expected.json records."""
    names = sorted(EXPECTED)
    res = _opensim_read([DIR / n for n in names], cwd=tmp_path)
    for name in names:
        exp, got = EXPECTED[name], res[str(DIR / name)]
        df = None if "error" in exp else read_quiet(DIR / name)
        for reader in ("storage", "table"):
            want = exp[f"opensim_{reader}"]
            g = got[reader]
            if want == "error":
                assert "error" in g, f"{name}: OpenSim {reader} read it"
            elif want == "differs":
                assert "error" not in g, f"{name}: OpenSim {reader} rejected it: {g['error']}"
            else:
                assert _same(g, df, name), f"{name}: OpenSim {reader} read {g}"
        if df is not None and "error" not in got["storage"]:
            assert got["storage"]["inDegrees"] == bool(df.attrs["inDegrees"]), name


@oracle
def test_oracle_reads_what_we_write(tmp_path):
    rng = np.random.default_rng(3)
    files, frames = [], []
    for k, (deg, desc, nan) in enumerate([(True, None, False), (False, "", False), (True, ["", "free text", ""], False),
                                          (True, None, True)]):
        df = pd.DataFrame(rng.normal(scale=10.0 ** k, size=(40, 6)), columns=[f"c{j}" for j in range(6)])
        df.insert(0, "time", np.arange(40) / 120)
        if nan:
            df.iloc[5, 3] = np.nan
        f = tmp_path / f"w{k}.{'mot' if k != 1 else 'sto'}"
        write_mot(f, df, in_degrees=deg, description=desc)
        files.append(f)
        frames.append(df)
    res = _opensim_read(files, cwd=tmp_path)
    for f, df in zip(files, frames):
        got = res[str(f)]
        assert got["storage"]["inDegrees"] == (f.name != "w1.sto")
        assert _same(got["table"], df, f.name, printed=True), got["table"]
        if df.isna().any().any():
            # OpenSim's legacy Storage reader (C++ stream >>) cannot parse 'nan' (which OpenSim's
            # own writer prints too): the NaN becomes 0, the rest of that row is stale, and it stops
            theirs = _rows(got["storage"])
            assert theirs.shape == (6, 7)
            assert np.array_equal(theirs[:5], as_printed(df.iloc[:5]))
            assert theirs[5, 3] == 0.0 and not np.array_equal(theirs[5, 4:], as_printed(df.iloc[5:6])[0, 4:])
        else:
            assert _same(got["storage"], df, f.name, printed=True), got["storage"]
