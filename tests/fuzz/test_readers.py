"""Property-based fuzzing of every reader and of the validator (hypothesis).

Mutations of valid files — byte flips, truncation, line deletion / duplication / swap, cell
replacement with hostile tokens (``12.3.4``, ``inf``, ``1e309``, NUL, BOM, ``<``, ``&``, very
long strings, ...) and byte insertion — must only ever raise osimlite's own errors
(:class:`osimlite.errors.OsimliteError` subclasses) or succeed: never ``IndexError``,
``KeyError``, a plain ``ValueError``, ``UnicodeDecodeError``, ``RecursionError`` or a hang.
The validator must not raise at all and must not report an internal error (OSL000).

Each example is capped twice: hypothesis' ``deadline`` and a hard SIGALRM limit (a hang would
otherwise never end). The number of examples comes from the hypothesis profile
(``tests/conftest.py``): ``fast`` (the default, 100 per test) or ``long`` (10,000 per test):
``python -m pytest tests/fuzz --hypothesis-profile=long --hypothesis-show-statistics``.
See docs/validate.md ("Robustness").
"""
from __future__ import annotations

import random
import re
import shutil
import signal
import warnings
from contextlib import contextmanager
from datetime import timedelta
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from osimlite.errors import OsimliteError

REPO = Path(__file__).resolve().parents[2]
FIX = REPO / "fixtures" / "validate"
CORPUS = REPO / "formats"
DEMO = REPO / "osimlite" / "demo"

HARD_LIMIT_S = 30.0
"""A single example running longer than this is a hang (SIGALRM)."""
FUZZ = settings(deadline=timedelta(seconds=10), suppress_health_check=[HealthCheck.too_slow,
                                                                      HealthCheck.data_too_large],
                print_blob=True)

TOKENS = [b"", b" ", b"nan", b"NaN", b"-nan", b"inf", b"-inf", b"Infinity", b"1e309", b"-1e400", b"12.3.4",
          b"1,5", b"abc", b"1e300", b"0", b"-0", b"1e-320", b"0x1F", b"\x00", b"\xc3\xa9", b"\xe9", b"\xff\xfe",
          b"\xef\xbb\xbf", b"\r", b"\r\n", b"\t", b"\t\t\t", b"\n\n", b"<", b">", b"&", b"&amp;", b"&lol;", b"]]>",
          b"<!--", b"-->", b"\"", b"'", b"endheader", b"PathFileType", b"time", b"Frame#", b"=", b"9" * 400,
          b"x" * 5000, b"<x>", b"</x>", b"<!DOCTYPE x [<!ENTITY a 'b'>]>", b"Unassigned", b"..", b"/", b"::",
          b"true", b"false", b"-1", b"1e9", b"2147483648", b"18446744073709551616"]


def _seeds(*paths: Path) -> list[bytes]:
    return [p.read_bytes() for p in paths]


# ---------------------------------------------------------------- mutations
# Positions come from a hypothesis-controlled Random (uniform over the file, reproducible and
# shrinkable as a seed), so that mutations land everywhere rather than near byte 0.
def _flip(rnd, data: bytearray) -> bytearray:
    if data:
        data[rnd.randrange(len(data))] = rnd.randrange(256)
    return data


def _truncate(rnd, data: bytearray) -> bytearray:
    return data[: rnd.randrange(len(data) + 1)]


def _lines(data: bytearray) -> list[bytes]:
    return bytes(data).split(b"\n")


def _delete_line(rnd, data: bytearray) -> bytearray:
    ls = _lines(data)
    del ls[rnd.randrange(len(ls))]
    return bytearray(b"\n".join(ls))


def _duplicate_line(rnd, data: bytearray) -> bytearray:
    ls = _lines(data)
    ls.insert(rnd.randrange(len(ls) + 1), ls[rnd.randrange(len(ls))])
    return bytearray(b"\n".join(ls))


def _swap_lines(rnd, data: bytearray) -> bytearray:
    ls = _lines(data)
    i, j = rnd.randrange(len(ls)), rnd.randrange(len(ls))
    ls[i], ls[j] = ls[j], ls[i]
    return bytearray(b"\n".join(ls))


_CELL = re.compile(rb"[^\t\n\r<>\"' ]+")


def _replace_cell(rnd, data: bytearray) -> bytearray:
    """Replace one 'cell' (a run without tabs, spaces, quotes or tags: a number, a name, element
    text, an attribute value) by a hostile token."""
    cells = [m.span() for m in _CELL.finditer(bytes(data))]
    if not cells:
        return data
    a, b = cells[rnd.randrange(len(cells))]
    return data[:a] + rnd.choice(TOKENS) + data[b:]


_XML_VALUE = re.compile(rb'>([^<>]*)<|="([^"]*)"')
_XML_ELEMENT_LINE = re.compile(rb"^[ \t]*<([A-Za-z_][\w.:\-]*)\b[^>]*(/>|>[^<]*</\1>)[ \t]*\r?$", re.M)


def _replace_xml_value(rnd, data: bytearray) -> bytearray:
    """Replace one element text or attribute value (the document usually stays well-formed)."""
    spans = [m.span(1) if m.group(1) is not None else m.span(2) for m in _XML_VALUE.finditer(bytes(data))]
    if not spans:
        return _replace_cell(rnd, data)
    a, b = spans[rnd.randrange(len(spans))]
    return data[:a] + rnd.choice(TOKENS[:24] + [b"", b"0 0", b"1 2 3 4", b"/bodyset/nope", b"ground",
                                                b"../..", b"hip_flexion"]) + data[b:]


def _delete_element(rnd, data: bytearray) -> bytearray:
    """Delete one line holding a whole element (``<a>..</a>`` or ``<a/>``)."""
    spans = [m.span() for m in _XML_ELEMENT_LINE.finditer(bytes(data))]
    if not spans:
        return _delete_line(rnd, data)
    a, b = spans[rnd.randrange(len(spans))]
    return data[:a] + data[b:]


def _insert(rnd, data: bytearray) -> bytearray:
    pos = rnd.randrange(len(data) + 1)
    return data[:pos] + rnd.choice(TOKENS) + data[pos:]


OPS = [_flip, _truncate, _delete_line, _duplicate_line, _swap_lines, _replace_cell, _replace_cell, _insert]
XML_OPS = OPS + [_replace_xml_value] * 10 + [_delete_element] * 5


@st.composite
def mutated(draw, seeds: list[bytes], xml: bool = False) -> bytes:
    """A seed file with 1-4 random mutations (``xml``: mostly value replacements and element
    deletions, which keep the document well-formed and reach the model/setup logic)."""
    data = bytearray(draw(st.sampled_from(seeds)))
    rnd = random.Random(draw(st.integers(0, 2**63)))
    ops = XML_OPS if xml else OPS
    for _ in range(draw(st.integers(1, 4))):
        data = ops[rnd.randrange(len(ops))](rnd, data)
    return bytes(data)


# ---------------------------------------------------------------- harness
@contextmanager
def hard_limit(seconds: float = HARD_LIMIT_S):
    """Raise TimeoutError if the block runs longer than ``seconds`` (a hang)."""
    def on_alarm(signum, frame):
        raise TimeoutError(f"example ran longer than {seconds} s: a hang")
    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def only_own_errors(fn, *args, **kw):
    """Call ``fn``: success or an OsimliteError pass; anything else (incl. a hang) fails the example."""
    with hard_limit(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return fn(*args, **kw)
        except OsimliteError:
            return None


def no_internal_error(findings) -> None:
    internal = [f.message for f in findings if f.rule == "OSL000"]
    assert not internal, internal


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A folder with the valid companions the setups name (model, trials, IK setups of the demo)."""
    d = tmp_path_factory.mktemp("fuzz")
    for f in ("minimal.osim", "trial.trc"):
        shutil.copy(FIX / f, d / f)
    for f in DEMO.iterdir():
        if f.is_file():
            shutil.copy(f, d / f.name)
    return d


def _write(work: Path, name: str, data: bytes) -> Path:
    p = work / name
    p.write_bytes(data)
    return p


TRC_SEEDS = _seeds(FIX / "trial.trc", CORPUS / "trc" / "mm_basic.trc", CORPUS / "trc" / "names_with_spaces.trc",
                   CORPUS / "trc" / "nan_and_empty.trc")
MOT_SEEDS = _seeds(CORPUS / "storage" / "storage1_degrees.mot", CORPUS / "storage" / "timeseries_vec3.sto",
                   CORPUS / "storage" / "simm_legacy.mot", CORPUS / "storage" / "headerless.sto",
                   CORPUS / "storage" / "ncolums_typo.sto", CORPUS / "storage" / "storage1_key_space.mot")
MODEL_SEEDS = _seeds(FIX / "minimal.osim", FIX / "minimal_3x.osim", CORPUS / "osim" / "v4_paths.osim",
                     CORPUS / "osim" / "v3_basic.osim", CORPUS / "osim" / "v4_transitional_30508.osim",
                     REPO / "fixtures" / "models" / "all_joints.osim")
IK_SEEDS = _seeds(FIX / "ik_setup.xml", DEMO / "demo_walk_IK_Setup.xml")
REFINE_SEEDS = _seeds(DEMO / "demo_refine_setup.xml")


# ---------------------------------------------------------------- readers
@FUZZ
@given(data=mutated(TRC_SEEDS))
def test_read_trc(data, work):
    from osimlite.formats.trc import read_trc
    only_own_errors(read_trc, _write(work, "f.trc", data))


@FUZZ
@given(data=mutated(MOT_SEEDS), suffix=st.sampled_from([".mot", ".sto"]))
def test_read_mot_sto(data, suffix, work):
    from osimlite.formats.storage import read_mot
    only_own_errors(read_mot, _write(work, "f" + suffix, data))


@FUZZ
@given(data=mutated(MODEL_SEEDS, xml=True))
def test_read_model(data, work):
    from osimlite.formats.osim import read_model
    only_own_errors(read_model, _write(work, "f.osim", data))


@FUZZ
@given(data=mutated(IK_SEEDS, xml=True))
def test_read_ik_setup(data, work):
    from osimlite.ik.setup import read_ik_setup
    only_own_errors(read_ik_setup, _write(work, "f_ik.xml", data))


@FUZZ
@given(data=mutated(REFINE_SEEDS, xml=True))
def test_read_refine_setup(data, work):
    from osimlite.refine.setup import read_refine_setup
    only_own_errors(read_refine_setup, _write(work, "f_refine.xml", data))


# ---------------------------------------------------------------- the validator
def _validate(*args, **kw):
    from osimlite.validate import validate_paths
    with hard_limit(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return validate_paths(*args, **kw)


@FUZZ
@given(data=mutated(TRC_SEEDS))
def test_validate_trc(data, work):
    no_internal_error(_validate([str(work / "minimal.osim")], trc=[str(_write(work, "v.trc", data))]))


@FUZZ
@given(data=mutated(MOT_SEEDS), suffix=st.sampled_from([".mot", ".sto"]))
def test_validate_mot_sto(data, suffix, work):
    no_internal_error(_validate([str(_write(work, "v" + suffix, data))]))


@FUZZ
@given(data=mutated(MODEL_SEEDS, xml=True))
def test_validate_model(data, work):
    no_internal_error(_validate([str(_write(work, "v.osim", data))]))


@FUZZ
@given(data=mutated(IK_SEEDS, xml=True))
def test_validate_setup(data, work):
    no_internal_error(_validate([], setups=[str(_write(work, "v_ik.xml", data))]))


# ---------------------------------------------------------------- regressions found by the long profile
def test_overlong_file_names_in_setups(work):
    """A 5,000-character path made Path.exists() raise OSError (ENAMETOOLONG) in the setup readers
    and the validator; it is now 'not found' like any missing file."""
    from osimlite.errors import ReadError
    from osimlite.refine.setup import read_refine_setup
    from osimlite.validate import validate_paths
    long = "x" * 5000
    ik = (FIX / "ik_setup.xml").read_text().replace("<model_file>minimal.osim", f"<model_file>{long}")
    findings = validate_paths([], setups=[str(_write(work, "long_ik.xml", ik.encode()))])
    no_internal_error(findings)
    assert any(f.rule == "OSL906" for f in findings)
    ref = (DEMO / "demo_refine_setup.xml").read_text().replace("<ik_setup_file>demo_walk_IK_Setup.xml",
                                                               f"<ik_setup_file>{long}")
    with pytest.raises(ReadError, match="not found"):
        read_refine_setup(_write(work, "long_refine.xml", ref.encode()))


def test_motion_with_a_second_time_column(work):
    """A label line naming 'time' twice made the validator's time check crash (found by the long profile)."""
    from osimlite.formats.markers import read_markers
    from osimlite.validate import validate_paths
    mot = (CORPUS / "storage" / "storage1_degrees.mot").read_text()
    lines = mot.split("\n")
    k = next(i for i, ln in enumerate(lines) if ln.startswith("time"))
    lines[k] = "\t".join(["time"] + lines[k].split("\t")[1:-1] + ["time"])
    p = _write(work, "twice.mot", "\n".join(lines).encode())
    no_internal_error(validate_paths([str(p)]))
    sto = _write(work, "m.sto", b"m\nversion=1\nnRows=2\nnColumns=5\nendheader\ntime\tA_x\tA_y\tA_z\ttime\n"
                 b"0\t1\t2\t3\t0\n0.1\t1\t2\t3\t0.1\n")
    assert read_markers(sto).n_frames == 2
