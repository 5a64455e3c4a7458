"""Tests of osimlite.formats.osim: corpus, determinism, write-back with minimal diffs, atomic and
safe saving, exact float round trips, robustness, and the OpenSim 4.6 oracle.

The corpus (``formats/osim``, ``expected.json``) records what OpenSim 4.6 reports for each file;
the oracle tests re-check it. Models used: every good corpus file, ``fixtures/models/*.osim`` and
every ``.osim`` under the shared data.
"""
from __future__ import annotations

import json
import os
import re
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from lxml import etree

import osimlite
from osimlite.errors import ModelError, ReadError, WriteError
from osimlite.formats.osim import model_to_bytes, read_model, read_model_bytes, write_model
from osimlite.model.model import MOTION_TYPE_NAMES, Marker
from tests.conftest import CORPUS, FIXTURES, HAVE_OPENSIM, SHARED, oracle, requires_shared
from tests.formats.roundtrip import assert_same_bytes
from tests.oracle_util import run_opensim

DIR = CORPUS / "osim"
EXPECTED = {k: v for k, v in json.loads((DIR / "expected.json").read_text()).items() if not k.startswith("_")}
GOOD = sorted(k for k, v in EXPECTED.items() if "error" not in v)
BAD = sorted(k for k, v in EXPECTED.items() if "error" in v)
SHARED_MODELS = sorted(SHARED.rglob("*.osim")) if SHARED.is_dir() else []
FIXTURE_MODELS = sorted((FIXTURES / "models").glob("*.osim"))
ALL_MODELS = [DIR / g for g in GOOD] + FIXTURE_MODELS + SHARED_MODELS
_READ = {p: read_model(p) for p in ALL_MODELS}      # for choosing parameters at collection time
S01 = SHARED / "price2019" / "S01" / "models" / "S01_RRA_Model_newmass.osim"
GAIT = SHARED / "opensim-models" / "gait2392_simbody" / "OutputReference" / "subject01_simbody.osim"


def _id(p: Path) -> str:
    return p.name if p.parent == DIR else f"{p.parent.name}/{p.name}"


def bits(a) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64)).view(np.uint64)


def changed_lines(a: bytes, b: bytes) -> list[int]:
    """1-based numbers of the lines that differ (the texts must have the same number of lines)."""
    la, lb = a.split(b"\n"), b.split(b"\n")
    assert len(la) == len(lb), f"line count changed: {len(la)} -> {len(lb)}"
    return [i + 1 for i, (x, y) in enumerate(zip(la, lb)) if x != y]


def xml_line(data: bytes, xpath: str, **names) -> int:
    """Line of the single element matching ``xpath`` in an independent parse of ``data``."""
    root = etree.fromstring(data, etree.XMLParser(resolve_entities=False, no_network=True))
    found = root.xpath(xpath, **names)
    assert len(found) == 1, (xpath, names, len(found))
    return found[0].sourceline


def marker_xpath(model, tag: str) -> str:
    return f"/OpenSimDocument/Model/MarkerSet/objects/Marker[@name=$m]/{tag}"


def parent_tag(model, name: str, data: bytes) -> str:
    root = etree.fromstring(data, etree.XMLParser(resolve_entities=False, no_network=True))
    mel = root.xpath("/OpenSimDocument/Model/MarkerSet/objects/Marker[@name=$m]", m=name)[0]
    for tag in ("socket_parent_frame", "socket_parent_frame_connectee_name", "connector_parent_frame_connectee_name",
                "body", "connectors/Connector_PhysicalFrame_[@name='parent_frame']/connectee_name"):
        if mel.find(tag) is not None:
            return tag
    raise AssertionError(f"marker {name} has no parent element")


def frame_lines(model, path: str, data: bytes) -> tuple[int, int]:
    """Lines of the (translation, orientation) properties behind offset frame ``path``, found
    independently of the reader: 3.x joint offsets live in the joint element inside the child
    body (``location_in_parent``/``orientation_in_parent`` for ``<parent>_offset``,
    ``location``/``orientation`` for ``<child>_offset``); 4.x frames are where their path says."""
    root = etree.fromstring(data, etree.XMLParser(resolve_entities=False, no_network=True))
    parts = path.strip("/").split("/")
    if model.version < 30505:  # the k-th joint of the file (nameless joints get OpenSim's names)
        k = model.joint_names.index(parts[1])
    if model.version < 30505 and not root.xpath("/OpenSimDocument/Model/JointSet"):
        jel = [j for j in root.xpath("/OpenSimDocument/Model/BodySet/objects/Body/Joint/*")][k]
        child_body = jel.getparent().getparent().get("name")
        parent_body = jel.findtext("parent_body").strip()
        if parts[2] == f"{parent_body}_offset":
            tags = ("location_in_parent", "orientation_in_parent")
        else:
            assert parts[2] == f"{child_body}_offset", path
            tags = ("location", "orientation")
        return tuple(jel.find(tag).sourceline for tag in tags)
    if model.version < 30505:  # 30500..30504: offsets are properties of the JointSet's joint
        jel = root.xpath("/OpenSimDocument/Model/JointSet/objects/*")[k]
        parent = jel.xpath("connectors/*[@name='parent_body' or @name='parent_frame']/connectee_name")[0]
        side = "parent" if parts[2] == parent.text.strip().split("/")[-1] + "_offset" else "child"
        return tuple(jel.find(f"{q}_in_{side}").sourceline for q in ("location", "orientation"))
    if parts[0] == "ground":
        x, rest = "/OpenSimDocument/Model/Ground", parts[1:]
    elif parts[0] == "bodyset":
        x, rest = f"/OpenSimDocument/Model/BodySet/objects/Body[@name='{parts[1]}']", parts[2:]
    elif parts[0] == "jointset":
        x, rest = f"/OpenSimDocument/Model/JointSet/objects/*[@name='{parts[1]}']/frames", parts[2:]
        x += f"/PhysicalOffsetFrame[@name='{rest[0]}']"
        rest = rest[1:]
    elif model.version < 30512 and len(parts) == 1 and root.xpath(
            f"/OpenSimDocument/Model/FrameSet/objects/PhysicalOffsetFrame[@name='{parts[0]}']"):
        x, rest = f"/OpenSimDocument/Model/FrameSet/objects/PhysicalOffsetFrame[@name='{parts[0]}']", []
    else:
        x, rest = "/OpenSimDocument/Model", parts
    for i, name in enumerate(rest):  # frames may sit inside a StationDefinedFrame's components, a joint's frames
        x += f"/*[self::components or self::frames]/{'PhysicalOffsetFrame' if i == len(rest) - 1 else '*'}[@name='{name}']"
    return xml_line(data, x + "/translation"), xml_line(data, x + "/orientation")


def random_poses(model, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo = np.array([max(c.range[0], -np.pi) for c in model.coordinates])
    hi = np.array([min(c.range[1], np.pi) for c in model.coordinates])
    return rng.uniform(np.minimum(lo, hi), np.maximum(lo, hi), size=(n, model.n_coordinates))


def summary(model) -> dict:
    """Everything the reader produces, in comparable form (arrays as bit patterns)."""
    fns = []
    xs = np.linspace(-2.5, 2.5, 11)
    for j in model.joints:
        for ax in j.axes:
            n = len(ax.coordinates or [ax.coordinate])
            vals = None if ax.function is None else (ax.function.value(xs) if n == 1 else
                                                     ax.function.value_n(np.stack([xs] * n, axis=-1)))
            fns.append((j.name, ax.name, ax.coordinate, tuple(ax.coordinates or ()), tuple(bits(ax.axis)),
                        None if vals is None else tuple(bits(vals))))
    return dict(
        name=model.name, version=model.version,
        bodies=[(b.name, b.path, b.mass, tuple(bits(b.mass_center)), tuple(bits(b.inertia))) for b in model.bodies],
        frames=[(p, f.parent, tuple(bits(f.translation)), tuple(bits(f.orientation))) for p, f in model.frames.items()],
        joints=[(j.name, j.kind, j.parent_frame, j.child_frame, tuple(j.coordinates),
                 None if j.radii is None else tuple(bits(j.radii))) for j in model.joints],
        axes=fns,
        coordinates=[(c.name, c.joint, c.default_value, c.range, c.clamped, c.locked, c.prescribed, c.motion_type)
                     for c in model.coordinates],
        markers=[(m.name, m.parent_frame, tuple(bits(m.location)), m.fixed) for m in model.markers],
        couplers=[(c.name, c.dependent, tuple(c.independent), c.scale_factor, c.enforced) for c in model.couplers],
        unsupported=[(u.kind, u.name, u.element) for u in model.unsupported],
    )


_CACHE: dict[Path, bytes] = {}


def fresh(path: Path):
    """A newly read model (the file's bytes are cached: reading is deterministic, see below)."""
    if path not in _CACHE:
        _CACHE[path] = path.read_bytes()
    return read_model_bytes(_CACHE[path], path=str(path))


# ================================================================ corpus
def test_every_corpus_file_has_an_expectation():
    files = {p.name for p in DIR.glob("*.osim")}
    assert files == set(EXPECTED), f"files without entry: {files - set(EXPECTED)}; " \
                                   f"entries without file: {set(EXPECTED) - files}"


def test_corpus_readme_lists_every_file():
    readme = (CORPUS / "README.md").read_text()
    missing = [n for n in EXPECTED if f"`{n}`" not in readme]
    assert not missing, f"formats/README.md has no row for {missing}"


@pytest.mark.parametrize("name", GOOD)
def test_corpus_good(name):
    exp = EXPECTED[name]
    m = read_model(DIR / name)
    assert m.version == exp["version"]
    assert m.coordinate_names == exp["coordinates"]
    assert [MOTION_TYPE_NAMES[t] for t in m.motion_types()] == exp["motion_types"]
    assert m.default_coordinates().tolist() == exp["defaults"]
    assert [[mk.name, mk.parent_frame] for mk in m.markers] == exp["markers"]
    assert [[j.name, j.kind, j.parent_frame, j.child_frame] for j in m.joints] == exp["joints"]
    assert [[c.name, c.enforced] for c in m.couplers] == exp["couplers"]
    assert set(m.frames) == set(exp["frames"])
    for p, (parent, t, o) in exp["frames"].items():
        f = m.frames[p]
        assert f.parent == parent, p
        assert f.translation.tolist() == t, p    # exact: incl. the 3.x 6-digit rounding
        assert f.orientation.tolist() == o, p
    assert m.marker_positions(m.default_coordinates()).shape == (len(m.markers), 3)


@pytest.mark.parametrize("name", BAD)
def test_corpus_bad(name):
    exp = EXPECTED[name]["error"]
    path = DIR / name
    with pytest.raises(ReadError, match=exp["match"]) as ei:
        read_model(path)
    assert ei.value.line == exp["line"]
    assert ei.value.path == str(path)
    assert str(ei.value).startswith(f"{path}:{exp['line']}")
    # the same from memory: the line is kept, the path is whatever the caller says
    with pytest.raises(ReadError, match=exp["match"]) as ei2:
        read_model_bytes(path.read_bytes())
    assert ei2.value.line == exp["line"] and ei2.value.path is None


def test_3x_offsets_are_rounded_like_opensim():
    """OpenSim's converter prints 3.x joint offsets with 6 significant digits; marker locations keep all."""
    m = read_model(DIR / "v3_basic.osim")
    f = m.frames["/jointset/hip_r/pelvis_offset"]
    assert f.translation.tolist() == [-0.0913564, -0.0854124, 0.107896]   # file: -0.0913564002822526 ...
    assert f.orientation.tolist() == [0.0123457, -0.2, 0.3]              # file: 0.0123456789
    assert m.marker_location("R.ASIS").tolist() == [0.0123456789012345, 0.0200000000000001, 0.128]


@pytest.mark.parametrize("text", [
    b"", b"   \n", b"\x00\x01\x02garbage", b"<OpenSimDocument Version='40000'><Model name='x'>",
    b"<?xml version='1.0'?><OpenSimDocument Version='abc'><Model/></OpenSimDocument>",
    b"<?xml version='1.0'?><OpenSimDocument Version='20000'><Model/></OpenSimDocument>",
    "<?xml version='1.0' encoding='ISO-8859-1'?><OpenSimDocument Version='40000'><Model name='\xe9'>"
    "<Ground name='ground'/></Model></OpenSimDocument>".encode("latin-1"),
], ids=["empty", "blank", "binary", "truncated", "bad-version", "old-version", "latin1-ok"])
def test_other_inputs(tmp_path, text):
    p = tmp_path / "in.osim"
    p.write_bytes(text)
    if text.startswith(b"<?xml version='1.0' encoding='ISO-8859-1'"):
        assert read_model(p).name == "\xe9"
        assert model_to_bytes(read_model(p)) == text
        return
    with pytest.raises(ReadError) as ei:
        read_model(p)
    assert ei.value.path == str(p) and str(p) in str(ei.value)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ReadError, match="file not found"):
        read_model(tmp_path / "nope.osim")
    with pytest.raises(ReadError, match="cannot read file"):
        read_model(tmp_path)


# ---------------------------------------------------------------- entities (XXE, billion laughs)
def test_entities_are_rejected_without_expansion(tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("TOP-SECRET-CONTENT")
    xxe = (DIR / "bad_xxe.osim").read_text().replace("file:///etc/passwd", secret.as_uri())
    for enc in ("utf-8", "utf-16"):       # UTF-16 hides "<!ENTITY" from a byte search
        p = tmp_path / f"xxe_{enc}.osim"
        p.write_bytes(xxe.replace('encoding="UTF-8"', f'encoding="{enc.upper()}"').encode(enc))
        with pytest.raises(ReadError, match="declares XML entities") as ei:
            read_model(p)
        assert "TOP-SECRET" not in str(ei.value)
        assert ei.value.line == 4
    laughs = (DIR / "bad_billion_laughs.osim").read_text()
    p = tmp_path / "lol16.osim"
    p.write_bytes(laughs.replace('encoding="UTF-8"', 'encoding="UTF-16"').encode("utf-16"))
    t0 = time.perf_counter()
    with pytest.raises(ReadError, match="declares XML entities|entity amplification"):   # libxml2 stops it first
        read_model(p)
    with pytest.raises(ReadError, match="declares XML entities"):
        read_model(DIR / "bad_billion_laughs.osim")
    assert time.perf_counter() - t0 < 1.0   # nothing was expanded


# ================================================================ determinism, byte-identical save
@pytest.mark.parametrize("path", ALL_MODELS, ids=_id)
def test_reading_is_deterministic(path):
    a, b = read_model(path), read_model(path)
    c = read_model_bytes(path.read_bytes(), path=str(path))
    assert summary(a) == summary(b) == summary(c)
    if a.n_coordinates:
        Q = random_poses(a, 3, seed=3)
        np.testing.assert_array_equal(bits(a.body_transforms(Q)), bits(c.body_transforms(Q)))
        if a.markers:
            np.testing.assert_array_equal(bits(a.marker_positions(Q)), bits(b.marker_positions(Q)))


@pytest.mark.parametrize("path", ALL_MODELS, ids=_id)
def test_unmodified_model_saves_byte_identical(path, tmp_path):
    m = read_model(path)
    out = tmp_path / path.name
    m.save(out)
    assert_same_bytes(path, out)
    # edits that restore the read values are no edits
    if m.markers:
        name = m.marker_names[0]
        loc = m.marker_location(name)
        m.set_marker_location(name, loc + 1.0)
        m.set_marker_location(name, loc)
    if m.joints and m.joints[-1].parent_frame in m.frames:
        f = m.frames[m.joints[-1].parent_frame]
        t = f.translation.copy()
        m.set_joint_frame(m.joints[-1].name, "parent", translation=t + 1.0)
        m.set_joint_frame(m.joints[-1].name, "parent", translation=t)
    assert model_to_bytes(m) == path.read_bytes()


# ================================================================ minimal diffs
def _marker_picks(model) -> list[str]:
    n = len(model.markers)
    return sorted({model.marker_names[i] for i in (0, n // 2, n - 1)}) if n else []


@pytest.mark.parametrize("path", [p for p in ALL_MODELS if _READ[p].markers], ids=_id)
def test_moving_one_marker_changes_only_its_location_line(path):
    src = path.read_bytes()
    model = fresh(path)
    for k, name in enumerate(_marker_picks(model)):
        m = fresh(path)
        old = m.marker_location(name)
        new = old + np.array([0.001234567890123, -0.02, 1e-5 * (k + 1)])
        m.set_marker_location(name, new)
        out = model_to_bytes(m)
        line = xml_line(src, marker_xpath(m, "location"), m=name)
        assert changed_lines(src, out) == [line], name
        old_line, new_line = src.split(b"\n")[line - 1], out.split(b"\n")[line - 1]
        # only the numbers inside <location>...</location> changed
        pre, post = old_line.split(b">")[0], old_line.rsplit(b"<", 1)[1]
        assert new_line.startswith(pre + b">") and new_line.endswith(b"<" + post)
        back = read_model_bytes(out)
        assert bits(back.marker_location(name)).tolist() == bits(new).tolist()
        for other in back.markers:
            if other.name != name:
                assert bits(other.location).tolist() == bits(m.marker_location(other.name)).tolist()
        assert summary(back)["frames"] == summary(m)["frames"]


def _joints_with_offset_frames(model):
    out = []
    for j in model.joints:
        for which, p in (("parent", j.parent_frame), ("child", j.child_frame)):
            if p in model.frames and model.frames[p].rotation is None:  # not a StationDefinedFrame
                out.append((j.name, which, p))
    return out


@pytest.mark.parametrize("path", [p for p in ALL_MODELS if _joints_with_offset_frames(_READ[p])], ids=_id)
def test_changing_a_joint_frame_changes_only_its_lines(path):
    src = path.read_bytes()
    picks = _joints_with_offset_frames(fresh(path))
    for jname, which, fpath in sorted({picks[0], picks[len(picks) // 2], picks[-1]}):
        m = fresh(path)
        f = m.frames[fpath]
        t_line, o_line = frame_lines(m, fpath, src)
        # translation only
        m.set_joint_frame(jname, which, translation=f.translation + [0.01, -0.002, 0.0005])
        out = model_to_bytes(m)
        assert changed_lines(src, out) == [t_line], (jname, which)
        # and orientation: exactly the two lines
        m.set_joint_frame(jname, which, orientation=f.orientation + [0.1, 0.0, -0.05])
        out = model_to_bytes(m)
        assert changed_lines(src, out) == sorted({t_line, o_line}), (jname, which)
        back = read_model_bytes(out)
        assert bits(back.frames[fpath].translation).tolist() == bits(m.frames[fpath].translation).tolist()
        assert bits(back.frames[fpath].orientation).tolist() == bits(m.frames[fpath].orientation).tolist()
        for p, g in back.frames.items():
            if p != fpath:
                assert bits(g.translation).tolist() == bits(m.frames[p].translation).tolist(), p
        if m.markers:
            Q = random_poses(m, 2, seed=5)
            np.testing.assert_array_equal(bits(back.marker_positions(Q)), bits(m.marker_positions(Q)))


def _other_body(model, frame: str) -> str:
    """A body other than the one ``frame`` is fixed to ("ground" if there is none)."""
    base = frame
    while base in model.frames:
        base = model.frames[base].parent
    for b in model.bodies:
        if b.path != base:
            return b.name
    return "ground"


@pytest.mark.parametrize("path", [p for p in ALL_MODELS if _READ[p].markers], ids=_id)
def test_set_marker_parent_changes_only_the_parent_element(path):
    src = path.read_bytes()
    m = fresh(path)
    name = _marker_picks(m)[-1]
    tag = parent_tag(m, name, src)
    parent_line = xml_line(src, marker_xpath(m, tag), m=name)
    target = _other_body(m, m.marker(name).parent_frame)
    m.set_marker_parent(name, target)
    out = model_to_bytes(m)
    assert changed_lines(src, out) == [parent_line]
    new_line = out.split(b"\n")[parent_line - 1].decode()
    want = target if tag == "body" else m.resolve_frame(target)
    leaf = tag.split("/")[-1]
    assert re.search(rf"<{leaf}>\s*{re.escape(want)}\s*</{leaf}>", new_line), new_line
    back = read_model_bytes(out)
    assert back.marker(name).parent_frame == m.resolve_frame(target)
    assert bits(back.marker_location(name)).tolist() == bits(m.marker_location(name)).tolist()
    # keeping the ground position re-expresses the location too: exactly two lines
    m2 = fresh(path)
    q = m2.default_coordinates()
    before = m2.marker_positions(q)[m2.marker_index(name)]
    m2.set_marker_parent(name, target, keep_ground_position=True)
    out2 = model_to_bytes(m2)
    loc_line = xml_line(src, marker_xpath(m2, "location"), m=name)
    assert changed_lines(src, out2) == sorted({parent_line, loc_line})
    back2 = read_model_bytes(out2)
    np.testing.assert_allclose(back2.marker_positions(q)[back2.marker_index(name)], before, rtol=0, atol=1e-12)


def test_3x_markers_can_only_move_to_bodies(tmp_path):
    m = read_model(DIR / "v3_basic.osim")
    m.set_marker_parent("R.Knee", "/jointset/hip_r/femur_r_offset")
    out = tmp_path / "out.osim"
    with pytest.raises(WriteError, match="can only attach markers to bodies"):
        m.save(out)
    assert not out.exists() and not list(tmp_path.iterdir())
    m.set_marker_parent("R.Knee", "ground")
    m.save(out)
    assert "<body>ground</body>" in out.read_text()
    assert read_model(out).marker("R.Knee").parent_frame == "/ground"


def test_3x_joint_frames_are_rounded_like_opensim_will():
    """Bug fixed in model.set_joint_frame: OpenSim rounds 3.x offsets to 6 significant digits when it
    loads the saved file, so the model must hold the rounded values (else FK differs by ~1e-7 m)."""
    m3 = read_model(DIR / "v3_basic.osim")
    m3.set_joint_frame("hip_r", "parent", translation=[0.0123456789, -0.1, 1e-9 / 3],
                       orientation=[0.3333333333, 0, 0])
    f = m3.frames["/jointset/hip_r/pelvis_offset"]
    assert f.translation.tolist() == [0.0123457, -0.1, 3.33333e-10]
    assert f.orientation.tolist() == [0.333333, 0.0, 0.0]
    back = read_model_bytes(model_to_bytes(m3))
    assert back.frames["/jointset/hip_r/pelvis_offset"].translation.tolist() == f.translation.tolist()
    m4 = read_model(DIR / "v4_basic.osim")
    m4.set_joint_frame("hip", "parent", translation=[0.0123456789, -0.1, 1e-9 / 3])
    assert m4.frames["/jointset/hip/pelvis_offset"].translation.tolist() == [0.0123456789, -0.1, 1e-9 / 3]
    with pytest.raises(ModelError, match="finite"):
        m4.set_joint_frame("hip", "parent", translation=[np.nan, 0, 0])


def test_negative_zero_is_written_as_negative_zero():
    """Bug fixed in osim._fmt: -0.0 was written as '0'."""
    m = read_model(DIR / "v4_basic.osim")
    m.set_marker_location("Knee", [-0.0, 0.0, -1e-300])
    back = read_model_bytes(model_to_bytes(m))
    assert bits(back.marker_location("Knee")).tolist() == bits([-0.0, 0.0, -1e-300]).tolist()


def test_line_endings_bom_and_indentation_are_kept():
    src = (DIR / "v4_basic.osim").read_bytes().replace(b"\n", b"\r\n")
    src = b"\xef\xbb\xbf" + src
    m = read_model_bytes(src)
    assert model_to_bytes(m) == src
    m.set_marker_location("Knee", [1.5, -2.25, 0.125])
    out = model_to_bytes(m)
    n = xml_line(src, "/OpenSimDocument/Model/MarkerSet/objects/Marker[@name='Knee']/location")
    assert changed_lines(src, out) == [n]
    assert out.split(b"\n")[n - 1] == b"\t\t\t\t\t<location>1.5 -2.25 0.125</location>\r"
    assert out.startswith(b"\xef\xbb\xbf") and out.count(b"\r\n") == src.count(b"\r\n")


def test_missing_and_empty_properties_are_written():
    """A marker without <location> (OpenSim's default 0 0 0) gets one when it is moved; so does a
    3.x joint without <location_in_parent>. An empty <location/> is a ReadError (not 3 numbers)."""
    src = (DIR / "v4_basic.osim").read_text()
    src = src.replace("<location>0 0 0</location>\n", "", 1)          # Hip.Center: no <location> at all
    m = read_model_bytes(src.encode())
    assert m.marker_location("Hip.Center").tolist() == [0, 0, 0]
    m.set_marker_location("Hip.Center", [0.25, 0, -1])
    out = model_to_bytes(m)
    back = read_model_bytes(out)
    assert back.marker_location("Hip.Center").tolist() == [0.25, 0, -1]
    assert out.replace(b"\n\t\t\t\t\t<location> 0.25 0 -1</location>", b"", 1) == src.encode()   # one line inserted
    assert summary(back)["markers"] == summary(m)["markers"]
    src3 = (DIR / "v3_reverse.osim").read_text().replace("<location_in_parent>0.1 0.2 0.3</location_in_parent>", "")
    m3 = read_model_bytes(src3.encode())
    m3.set_joint_frame("ga", "parent", translation=[0.5, 0, 0])
    assert read_model_bytes(model_to_bytes(m3)).frames["/jointset/ga/ground_offset"].translation.tolist() == [0.5, 0, 0]
    with pytest.raises(ReadError, match="must hold 3 numbers, got 0"):
        read_model_bytes(src.replace("<location>0.5 0 -0.25</location>", "<location/>").encode())
    assert summary(back)["markers"] == summary(m)["markers"]


# ================================================================ saving: input protection, atomicity
def test_save_refuses_to_overwrite_the_input(tmp_path):
    p = tmp_path / "model.osim"
    p.write_bytes((DIR / "v4_basic.osim").read_bytes())
    m = read_model(p)
    m.set_marker_location("Knee", [1, 2, 3])
    for target in (p, tmp_path / "." / "model.osim", Path(os.path.relpath(p))):
        with pytest.raises(WriteError, match="refusing to overwrite the input file"):
            m.save(target)
    link = tmp_path / "link.osim"
    link.symlink_to(p)
    with pytest.raises(WriteError, match="refusing to overwrite"):
        write_model(m, link)
    assert p.read_bytes() == (DIR / "v4_basic.osim").read_bytes()
    assert sorted(x.name for x in tmp_path.iterdir()) == ["link.osim", "model.osim"]
    m.save(p, overwrite_input=True)     # explicitly allowed
    assert read_model(p).marker_location("Knee").tolist() == [1, 2, 3]


def test_save_is_atomic(tmp_path, monkeypatch):
    out = tmp_path / "out.osim"
    out.write_bytes(b"previous content")
    m = read_model(DIR / "v3_basic.osim")
    m.set_marker_location("R.Knee", [0.1, 0.2, 0.3])

    def failing_replace(a, b):
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(osimlite.fileio.os, "replace", failing_replace)
    with pytest.raises(OSError, match="simulated"):
        m.save(out)
    monkeypatch.undo()
    assert out.read_bytes() == b"previous content"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.osim"]    # no temporary left behind
    # an error while producing the text: nothing is opened at all
    m.markers.append(Marker("NEW", "/ground", np.zeros(3)))
    with pytest.raises(WriteError, match="added through the API"):
        m.save(out)
    assert out.read_bytes() == b"previous content"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.osim"]
    with pytest.raises(WriteError, match="does not exist"):
        read_model(DIR / "v3_basic.osim").save(tmp_path / "no" / "such" / "dir.osim")
    m.markers.pop()
    removed = m.markers.pop(0)         # removing (or renaming) a marker is refused too: the file would keep it
    with pytest.raises(WriteError, match="removed or renamed"):
        m.save(out)
    assert out.read_bytes() == b"previous content"
    m.markers.insert(0, removed)
    m.save(out)
    assert read_model(out).marker_location("R.Knee").tolist() == [0.1, 0.2, 0.3]


# ================================================================ properties
_FINITE = st.floats(allow_nan=False, allow_infinity=False, width=64)
_XYZ = st.tuples(_FINITE, _FINITE, _FINITE)
_SMALL = [DIR / "v4_basic.osim", DIR / "v3_basic.osim"]


@pytest.mark.parametrize("path", _SMALL, ids=_id)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_marker_locations_round_trip_exactly(path, data):
    m = fresh(path)
    names = data.draw(st.lists(st.sampled_from(m.marker_names), min_size=1, max_size=3, unique=True))
    want = {}
    for n in names:
        xyz = data.draw(_XYZ)
        m.set_marker_location(n, xyz)
        want[n] = xyz
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "m.osim"
        m.save(out)
        back = read_model(out)
        src, new = path.read_bytes(), out.read_bytes()
    for n, xyz in want.items():
        assert bits(back.marker_location(n)).tolist() == bits(xyz).tolist(), (n, xyz)
    expected_lines = sorted({xml_line(src, marker_xpath(m, "location"), m=n) for n, xyz in want.items()
                             if bits(xyz).tolist() != bits(fresh(path).marker_location(n)).tolist()})
    assert changed_lines(src, new) == expected_lines


@settings(max_examples=40, deadline=None)
@given(t=_XYZ, o=_XYZ)
def test_joint_frames_round_trip(t, o):
    m4 = fresh(DIR / "v4_paths.osim")
    m4.set_joint_frame("wrist", "child", translation=t, orientation=o)
    back = read_model_bytes(model_to_bytes(m4))
    assert bits(back.frames["/jointset/wrist/hand_offset"].translation).tolist() == bits(t).tolist()
    assert bits(back.frames["/jointset/wrist/hand_offset"].orientation).tolist() == bits(o).tolist()
    m3 = fresh(DIR / "v3_reverse.osim")
    m3.set_joint_frame("ab", "parent", translation=t, orientation=o)    # 'parent' of a reversed joint: b_offset
    back3 = read_model_bytes(model_to_bytes(m3))
    f = back3.frames["/jointset/ab/b_offset"]
    assert f.translation.tolist() == [float("%g" % v) for v in t]
    assert f.orientation.tolist() == [float("%g" % v) for v in o]


_FUZZ_SRC = (DIR / "v4_basic.osim").read_bytes()


@settings(max_examples=150, deadline=None)
@given(cut=st.integers(0, len(_FUZZ_SRC)), pos=st.integers(0, len(_FUZZ_SRC) - 1),
       junk=st.binary(min_size=0, max_size=4))
def test_damaged_documents_raise_read_error_or_read(cut, pos, junk):
    """Truncated or mutated input never escapes as a raw lxml/numpy/Python error."""
    for data in (_FUZZ_SRC[:cut], _FUZZ_SRC[:pos] + junk + _FUZZ_SRC[pos + 1:]):
        try:
            m = read_model_bytes(data, path="fuzz.osim")
        except ReadError as exc:
            assert exc.path == "fuzz.osim"
            continue
        with np.errstate(all="ignore"):     # mutated numbers may overflow (1e999 -> inf)
            m.marker_positions(m.default_coordinates())
        model_to_bytes(m)


# ================================================================ OpenSim oracle
ORACLE = r"""
jobs = json.load(open({jobs!r}))
def vec(v):
    return [v.get(k) for k in range(3)]
res = {{}}
for job in jobs:
    try:
        m = osim.Model(job["path"])
        s = m.initSystem()
    except Exception as exc:
        res[job["key"]] = {{"ok": False, "error": str(exc)[-1500:]}}
        continue
    cs, ms, bs, js = m.getCoordinateSet(), m.getMarkerSet(), m.getBodySet(), m.getJointSet()
    C = [cs.get(i) for i in range(cs.getSize())]
    M = [ms.get(i) for i in range(ms.getSize())]
    m.realizePosition(s)
    r = {{"ok": True}}
    r["coords"] = [[c.getName(), int(c.getMotionType()), c.getDefaultValue(), c.getRangeMin(), c.getRangeMax(),
                    bool(c.getDefaultClamped()), bool(c.getDefaultLocked())] for c in C]
    r["q0"] = [c.getValue(s) for c in C]
    r["markers"] = [[k.getName(), k.getParentFrame().getAbsolutePathString(), vec(k.get_location())] for k in M]
    r["P0"] = [vec(k.getLocationInGround(s)) for k in M]
    r["joints"] = [[js.get(i).getName(), js.get(i).getConcreteClassName(),
                    js.get(i).getParentFrame().getAbsolutePathString(),
                    js.get(i).getChildFrame().getAbsolutePathString()] for i in range(js.getSize())]
    r["frames"] = {{}}
    for f in m.getComponentsList():
        if f.getConcreteClassName() == "PhysicalOffsetFrame":
            po = osim.PhysicalOffsetFrame.safeDownCast(f)
            r["frames"][f.getAbsolutePathString()] = [po.getParentFrame().getAbsolutePathString(),
                                                     vec(po.get_translation()), vec(po.get_orientation())]
    ct = m.getConstraintSet()
    r["constraints"] = [[ct.get(i).getName(), bool(ct.get(i).get_isEnforced())] for i in range(ct.getSize())]
    # every Body: the BodySet's, then those in <components> lists (Model::addComponent)
    BB = [bs.get(i) for i in range(bs.getSize())]
    inset = {{b.getAbsolutePathString() for b in BB}}
    BB += [osim.Body.safeDownCast(c) for c in m.getComponentsList()
           if c.getConcreteClassName() == "Body" and c.getAbsolutePathString() not in inset]
    r["body_paths"] = [b.getAbsolutePathString() for b in BB]
    r["coord_paths"] = [c.getAbsolutePathString() for c in C]
    P, B, R = [], [], []
    for c in C:                    # a locked coordinate refuses setValue; FK ignores locks
        c.setLocked(s, False)
    for q in job.get("Q", []):
        for c, v in zip(C, q):
            c.setValue(s, float(v), False)
        m.realizePosition(s)
        P.append([vec(k.getLocationInGround(s)) for k in M])
        T = [b.getTransformInGround(s) for b in BB]
        B.append([vec(t.p()) for t in T])
        R.append([[[t.R().get(a, b) for b in range(3)] for a in range(3)] for t in T])
    r["P"], r["B"], r["R"] = P, B, R
    res[job["key"]] = r
print(json.dumps(res))
"""


def opensim_batch(jobs: list[dict], workdir: Path) -> dict:
    """Run OpenSim once over ``jobs`` ({key, path, Q}); returns key -> what OpenSim saw."""
    jf = workdir / "jobs.json"
    jf.write_text(json.dumps(jobs))
    return run_opensim(ORACLE.format(jobs=str(jf)), cwd=workdir)


def assert_fk_matches(model, Q, seen, atol=1e-9, what=""):
    X = model.body_transforms(Q)
    assert sorted(seen["body_paths"]) == sorted(b.path for b in model.bodies), what
    order = [seen["body_paths"].index(b.path) for b in model.bodies]     # OpenSim's body order -> ours
    B = np.array(seen["B"]).reshape(len(Q), -1, 3)[:, order]
    R = np.array(seen["R"]).reshape(len(Q), -1, 3, 3)[:, order]
    np.testing.assert_allclose(X[..., :3, 3], B.reshape(X[..., :3, 3].shape), rtol=0, atol=atol, err_msg=what)
    np.testing.assert_allclose(X[..., :3, :3], R.reshape(X[..., :3, :3].shape), rtol=0, atol=atol, err_msg=what)
    if model.markers:
        np.testing.assert_allclose(model.marker_positions(Q), np.array(seen["P"]), rtol=0, atol=atol, err_msg=what)


@pytest.fixture(scope="module")
def corpus_oracle(tmp_path_factory):
    """What OpenSim 4.6 makes of every corpus file that may be given to it (one subprocess)."""
    if not HAVE_OPENSIM:
        pytest.skip("opensim (the oracle) is not installed")
    jobs = []
    for name, exp in EXPECTED.items():
        if exp["opensim"] == "not_run":
            continue
        job = {"key": name, "path": str(DIR / name)}
        if "error" not in exp and exp["opensim"] == "same":
            job["Q"] = random_poses(read_model(DIR / name), 5, seed=11).tolist()
        jobs.append(job)
    return opensim_batch(jobs, tmp_path_factory.mktemp("oracle_corpus"))


@oracle
@pytest.mark.parametrize("name", [n for n in EXPECTED if EXPECTED[n]["opensim"] != "not_run"])
def test_corpus_matches_opensim(name, corpus_oracle):
    exp, seen = EXPECTED[name], corpus_oracle[name]
    if exp["opensim"] == "error":
        assert not seen["ok"], f"OpenSim now loads {name}; update expected.json"
        return
    assert seen["ok"], seen.get("error")
    if "error" in exp:           # "accepts": OpenSim loads what we reject
        assert exp["opensim"] == "accepts"
        return
    assert [c[0] for c in seen["coords"]] == exp["coordinates"]
    assert [MOTION_TYPE_NAMES[c[1]] for c in seen["coords"]] == exp["motion_types"]
    assert [c[2] for c in seen["coords"]] == exp["defaults"]
    assert [mk[:2] for mk in seen["markers"]] == exp["markers"]
    assert seen["joints"] == exp["joints"]
    assert seen["constraints"] == exp["couplers"]
    assert seen["frames"] == exp["frames"]
    model = read_model(DIR / name)
    Q = random_poses(model, 5, seed=11)
    assert_fk_matches(model, Q, seen, what=name)
    np.testing.assert_allclose(model.marker_positions(model.default_coordinates()), np.array(seen["P0"]).reshape(-1, 3),
                               rtol=0, atol=1e-9)


def _edit_for_oracle(model):
    """Move a marker, re-parent another (keeping its ground position), change two joint frames."""
    names = model.marker_names
    model.set_marker_location(names[0], model.marker_location(names[0]) + [0.0123456789012345, -0.01, 0.002])
    target = _other_body(model, model.marker(names[-1]).parent_frame)
    model.set_marker_parent(names[-1], target, keep_ground_position=True)
    picks = _joints_with_offset_frames(model)
    for jname, which, fpath in (picks[1], picks[-1]):
        f = model.frames[fpath]
        model.set_joint_frame(jname, which, translation=f.translation + [0.00123456789, -0.002, 0.003],
                              orientation=f.orientation + [0.0123456789, 0.0, -0.02])
    return names[0], names[-1]


@oracle
@requires_shared
def test_saved_models_load_in_opensim_where_we_said(tmp_path):
    """S01 (3.x) and a 4.x model: moved marker, re-parented marker, changed joint frames."""
    jobs, models = [], {}
    for src in (S01, GAIT, DIR / "v4_paths.osim"):
        m = read_model(src)
        moved, reparented = _edit_for_oracle(m)
        out = tmp_path / f"edited_{src.name}"
        m.save(out)
        models[src.name] = (m, moved, reparented)
        jobs.append({"key": src.name, "path": str(out), "Q": random_poses(m, 3, seed=2).tolist()})
    seen_all = opensim_batch(jobs, tmp_path)
    for key, (m, moved, reparented) in models.items():
        seen = seen_all[key]
        assert seen["ok"], seen.get("error")
        np.testing.assert_array_equal(seen["q0"], m.default_coordinates())     # no constraints to assemble
        P0 = m.marker_positions(m.default_coordinates())
        np.testing.assert_allclose(np.array(seen["P0"]), P0, rtol=0, atol=1e-9, err_msg=key)
        by_name = {mk[0]: mk for mk in seen["markers"]}
        assert by_name[moved][2] == m.marker_location(moved).tolist()
        assert by_name[reparented][1] == m.marker(reparented).parent_frame
        assert by_name[reparented][2] == m.marker_location(reparented).tolist()
        for p, f in m.frames.items():
            if p in seen["frames"]:
                assert seen["frames"][p][1:] == [f.translation.tolist(), f.orientation.tolist()], (key, p)
        assert_fk_matches(m, np.array(jobs[[j["key"] for j in jobs].index(key)]["Q"]), seen, what=key)


def _rewrite_everything(path: Path, workdir: Path, tag: str) -> Path:
    """Read, move every marker and joint frame away, save A; read A, put everything back, save B.
    B's numbers are re-printed by our writer (OpenSim 4.6's %.17g) wherever we could edit; OpenSim must see the
    original (and a file OpenSim 4.x wrote comes back byte for byte)."""
    orig = read_model(path)
    a = read_model(path)
    for mk in a.markers:
        a.set_marker_location(mk.name, mk.location + [0.01, -0.02, 0.03])
        a.set_marker_parent(mk.name, "ground")
    picks = _joints_with_offset_frames(a)
    for jname, which, fpath in picks:
        f = a.frames[fpath]
        a.set_joint_frame(jname, which, translation=f.translation + 0.01, orientation=f.orientation + 0.02)
    pa = workdir / f"A_{tag}_{path.name}"
    a.save(pa)
    b = read_model(pa)
    for mk in orig.markers:
        b.set_marker_parent(mk.name, mk.parent_frame)
        b.set_marker_location(mk.name, mk.location)
    for jname, which, fpath in picks:
        f = orig.frames[fpath]
        b.set_joint_frame(jname, which, translation=f.translation, orientation=f.orientation)
    pb = workdir / f"B_{tag}_{path.name}"
    b.save(pb)
    assert summary(read_model(pb))["markers"] == summary(orig)["markers"]
    assert summary(read_model(pb))["frames"] == summary(orig)["frames"]
    if orig.markers or picks:
        assert pa.read_bytes() != path.read_bytes()      # the edits were written
    return pb


@oracle
@requires_shared
def test_read_then_save_changes_nothing_opensim_sees(tmp_path):
    """Every shared and fixture model: OpenSim sees the same coordinates, markers and FK in the original
    and in a copy whose markers and joint frames were all rewritten by our writer."""
    paths = SHARED_MODELS + FIXTURE_MODELS
    jobs = []
    rewritten = {}
    for i, p in enumerate(paths):
        m = read_model(p)
        Q = random_poses(m, 3, seed=13).tolist()
        rewritten[p] = pb = _rewrite_everything(p, tmp_path, str(i))
        jobs += [{"key": f"orig:{p}", "path": str(p), "Q": Q}, {"key": f"B:{p}", "path": str(pb), "Q": Q}]
    seen = opensim_batch(jobs, tmp_path)
    for p in paths:
        o, b = seen[f"orig:{p}"], seen[f"B:{p}"]
        assert o["ok"] and b["ok"], (p, o.get("error"), b.get("error"))
        for k in ("coords", "q0", "markers", "P0", "joints", "frames", "constraints", "P", "B", "R"):
            assert o[k] == b[k], (p.name, k)
        m = read_model(rewritten[p])
        assert [c[0] for c in b["coords"]] == m.coordinate_names
        assert_fk_matches(m, np.array(jobs[[j["key"] for j in jobs].index(f"B:{p}")]["Q"]), b, what=p.name)


def test_components_outside_the_sets_are_read_at_their_paths():
    """Bodies and joints in <components> lists are bodies/joints at their component paths (OpenSim
    4.6 loads them; the FK oracle tests compare every Body); a Marker there is not in OpenSim's
    MarkerSet and is listed as unsupported, kinematics unaffected."""
    m = read_model(FIXTURES / "models" / "body_in_components.osim")
    assert [b.path for b in m.bodies] == ["/bodyset/pelvis", "/bodyset/femur", "/bodyset/femur/patella", "/tibia"]
    pf = m.joints[0]
    assert (pf.name, pf.path, pf.parent_frame, pf.child_frame) == (
        "patellofemoral", "/patellofemoral", "/patellofemoral/femur_patella_offset", "/bodyset/femur/patella")
    assert m.coordinate_names[0] == "patella_angle"       # OpenSim: the model's components come first
    assert "TIBIA_EXTRA" not in m.marker_names and m.marker("ANKLE").parent_frame == "/tibia"
    assert [(u.kind, u.name, u.affects_kinematics) for u in m.unsupported] == [("Marker", "TIBIA_EXTRA", False)]


@requires_shared
def test_numbers_are_written_as_opensim_4_6_writes_them(tmp_path):
    """Issue 23: a changed number is written as OpenSim 4.6 writes doubles (%.17g): every number of
    OpenSim 4.6's own scaled gait2392 (1311 of them) is that text; unchanged lines stay byte-identical,
    and a model OpenSim 4.6 wrote comes back byte for byte after moving a marker there and back."""
    import re
    ref = SHARED / "opensim-scale/gait2392_subject01/reference/opensim-4.6/scaled_placed.osim"
    text = ref.read_text()
    nums = [t for _, v in re.findall(r"<(location|orientation|translation|inertia|mass_center)>([^<]*)</", text)
            for t in v.split()]
    assert len(nums) > 1000
    from osimlite.formats.osim import _fmt
    assert [_fmt(float(t)) for t in nums] == nums
    m = read_model(ref)
    name = m.marker_names[0]
    loc = m.marker_location(name).copy()
    m.set_marker_location(name, [0.140751, loc[1], loc[2]])
    out = tmp_path / "moved.osim"
    m.save(out)
    changed = [(a, b) for a, b in zip(text.split("\n"), out.read_text().split("\n")) if a != b]
    assert len(changed) == 1 and ">0.14075099999999999 " in changed[0][1]   # %.17g, as OpenSim; repr: 0.140751
    m.set_marker_location(name, loc)
    m.save(out)
    assert out.read_bytes() == ref.read_bytes()
