"""Loading XML documents for validation: size guard, security scan, safe parsing, element paths.

Nothing here raises for bad input: problems become findings and the loader returns None
when the document cannot be checked further.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ReadError
from ..xmlsafe import parse_xml_bytes
from .findings import Reporter

MAX_BYTES = int(float(os.environ.get("OSIMLITE_VALIDATE_MAX_MB", "200")) * 1024 * 1024)
"""Files larger than this are not parsed / scanned for data (OSL107)."""

XINCLUDE_NS = "http://www.w3.org/2001/XInclude"
TOOL_TAGS = ("InverseKinematicsTool", "ScaleTool", "AnalyzeTool", "ForwardTool", "CMCTool", "RRATool",
             "InverseDynamicsTool", "IKTool", "MarkerPlacer", "ModelScaler", "GenericModelMaker")
_LIST_PROPS = {"objects", "groups", "coordinates", "frames", "components", "attached_geometry", "CoordinateSet", "Joint"}
SQRT_EPS = 1.4901161193847656e-08


@dataclass
class XmlDoc:
    """A parsed OpenSim XML document."""
    path: Path
    file: str              # label used in findings
    data: bytes            # as parsed (``A::B`` tags renamed, see :func:`qualified_tags`)
    tree: Any
    root: Any
    kind: str              # "model", "ik_setup", "tool", "other"
    top: Any               # <Model>, the tool element, or the root
    version: int | None


def size_ok(path: Path, file: str, rep: Reporter) -> bool:
    """False (with a finding) when ``path`` is not a regular file (OSL101; FIFOs would block) or is
    larger than :data:`MAX_BYTES` (OSL107)."""
    import stat
    try:
        st = path.stat()
    except FileNotFoundError:
        rep.add("OSL101", "file not found", file)
        return False
    except OSError as exc:
        rep.add("OSL101", f"cannot read file: {exc.strerror or exc}", file)
        return False
    if not stat.S_ISREG(st.st_mode):
        rep.add("OSL101", "expected a regular file" + (", got a directory" if stat.S_ISDIR(st.st_mode) else ""),
                file)
        return False
    size = st.st_size
    if size > MAX_BYTES:
        rep.add("OSL107", f"file is {size / 2**20:.4g} MB, above the {MAX_BYTES / 2**20:.4g} MB limit; "
                f"expected a smaller file, content checks skipped", file)
        return False
    return True


def read_bytes(path: Path, file: str, rep: Reporter) -> bytes | None:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        rep.add("OSL101", "file not found", file)
    except IsADirectoryError:
        rep.add("OSL101", "expected a file, got a directory", file)
    except OSError as exc:
        rep.add("OSL101", f"cannot read file: {exc.strerror or exc}", file)
    return None


def _prolog(data: bytes) -> tuple[bytes, int]:
    """The document type declaration (or b"") and its offset, found by scanning the prolog."""
    i, n = 0, len(data)
    if data.startswith(b"\xef\xbb\xbf"):
        i = 3
    while i < n:
        while i < n and data[i:i + 1] in b" \t\r\n":
            i += 1
        if data.startswith(b"<?", i):
            j = data.find(b"?>", i)
            i = n if j < 0 else j + 2
        elif data.startswith(b"<!--", i):
            j = data.find(b"-->", i + 4)
            i = n if j < 0 else j + 3
        elif data.startswith(b"<!DOCTYPE", i) or data.startswith(b"<!doctype", i):
            depth, j, q = 0, i, None
            while j < n:
                ch = data[j:j + 1]
                if q:
                    if ch == q:
                        q = None
                elif ch in (b'"', b"'"):
                    q = ch
                elif ch == b"[":
                    depth += 1
                elif ch == b"]":
                    depth -= 1
                elif ch == b">" and depth <= 0:
                    break
                j += 1
            return data[i:j + 1], i
        else:
            break
    return b"", -1


def _scan_bytes(data: bytes) -> bytes:
    """An ASCII-compatible view of ``data`` for the prolog scan (UTF-16/32 documents decoded first,
    so an entity declaration cannot hide behind the encoding)."""
    enc = None
    if data.startswith((b"\xff\xfe\x00\x00", b"\x00\x00\xfe\xff")):
        enc = "utf-32"
    elif data.startswith((b"\xff\xfe", b"\xfe\xff")):
        enc = "utf-16"
    elif data.startswith(b"\x00<\x00"):
        enc = "utf-16-be"
    elif data.startswith(b"<\x00") and data[3:4] == b"\x00":
        enc = "utf-16-le"
    if enc is None:
        return data
    try:
        return data.decode(enc, errors="replace").encode("utf-8", errors="replace")
    except LookupError:
        return data


def _wide_xml(data: bytes) -> str | None:
    """"UTF-16"/"UTF-32" when an XML document is in a wide encoding."""
    if data.startswith((b"\xff\xfe\x00\x00", b"\x00\x00\xfe\xff", b"\x00\x00\x00<", b"<\x00\x00\x00")):
        return "UTF-32"
    if data.startswith((b"\xff\xfe", b"\xfe\xff", b"\x00<\x00", b"<\x00")):
        return "UTF-16"
    return None


_QTAG = re.compile(rb"(</?)([A-Za-z_][\w.\-]*)::(?=[A-Za-z_])")


def qualified_tags(data: bytes) -> bytes:
    """OpenSim writes nested C++ class names as tags (``<HuntCrossleyForce::ContactParametersSet>``),
    which libxml2's namespace handling rejects; rename ``A::B`` to ``A__B`` (same length of lines)."""
    if b"::" not in data:
        return data
    prev = None
    while prev != data:
        prev, data = data, _QTAG.sub(rb"\1\2__", data)
    return data


def security_ok(data: bytes, file: str, rep: Reporter) -> bool:
    """Reject entity declarations and external references (OSL151, OSL152)."""
    ok = True
    data = _scan_bytes(data)
    doctype, off = _prolog(data)
    if doctype:
        line = data.count(b"\n", 0, off) + 1
        ents = list(re.finditer(rb"<!ENTITY\s+(%\s*)?([^\s>]+)", doctype, re.IGNORECASE))
        if ents:
            names = ", ".join(sorted({e.group(2).decode("latin-1") for e in ents}))
            eline = line + doctype.count(b"\n", 0, ents[0].start())
            rep.add("OSL151", f"the document declares XML entities ({names}); expected no <!DOCTYPE> entity "
                    f"declarations (osimlite refuses to expand entities); the file was not checked further",
                    file, eline)
            ok = False
        ext = re.search(rb"\b(SYSTEM|PUBLIC)\s*[\"']", doctype)
        if ext:
            rep.add("OSL152", "the document references an external DTD or entity (SYSTEM/PUBLIC identifier); "
                    "expected a self-contained document; the file was not checked further", file,
                    line + doctype.count(b"\n", 0, ext.start()))
            ok = False
    elif re.search(rb"<!ENTITY", data, re.IGNORECASE):
        m = re.search(rb"<!ENTITY", data, re.IGNORECASE)
        rep.add("OSL151", "the document contains an <!ENTITY> declaration; expected none; the file was not "
                "checked further", file, data.count(b"\n", 0, m.start()) + 1)
        ok = False
    return ok


def element_path(el: Any) -> str:
    """OpenSim-style path of ``el``: component names, set names, and property tags.

    ``<CustomJoint name="knee_r">/<SpatialTransform>/<TransformAxis name="translation1">`` gives
    ``/jointset/knee_r/SpatialTransform/translation1``; a 3.x joint nested in its body maps to
    ``/jointset/<joint>``, the 3.x ground body to ``/ground``; tools keep their tag
    (``/InverseKinematicsTool/IKTaskSet/R.ASIS``).
    """
    parts: list[str] = []
    e = el
    while e is not None:
        tag = e.tag
        parent = e.getparent()
        if not isinstance(tag, str):
            e = parent
            continue
        if tag == "OpenSimDocument":
            break
        if parent is None or parent.tag == "OpenSimDocument":
            if tag != "Model":
                parts.append(tag)
            break
        name = e.get("name")
        gp = parent.getparent()
        if parent.tag == "Joint" and gp is not None and gp.tag == "Body":
            parts.extend([name or tag, "jointset"])
            break
        if tag == "Body" and name == "ground" and parent.tag == "objects":
            parts.append("ground")
            break
        if parent.tag == "Model" and tag.endswith("Set"):
            parts.append(name or tag.lower())
        elif name:
            parts.append(name)
        elif tag in _LIST_PROPS and any(isinstance(c.tag, str) for c in e):
            pass
        else:
            parts.append(tag)
        e = parent
    return "/" + "/".join(reversed(parts))


MAX_ATTRIBUTE_CHARS = 4096
"""Attribute values longer than this are reported (OSL110)."""


def _long_values(root: Any, file: str, rep: Reporter, limit: int = 5) -> None:
    """OSL110 for the first ``limit`` attribute values longer than :data:`MAX_ATTRIBUTE_CHARS`."""
    n = 0
    for el in root.iter():
        if not isinstance(el.tag, str) or not el.attrib:
            continue
        for k, v in el.attrib.items():
            if len(v) > MAX_ATTRIBUTE_CHARS:
                rep.add("OSL110", f"attribute {k}= of <{el.tag}> is {len(v):,} characters long ({v[:24]!r}...); "
                        f"expected at most {MAX_ATTRIBUTE_CHARS:,} (OpenSim and osimlite load it, but it is surely "
                        "not meant)", file, el.sourceline, element_path(el) if k != "name" else
                        element_path(el.getparent()) if el.getparent() is not None else None)
                n += 1
                if n >= limit:
                    return


def classify(root: Any) -> tuple[str, Any]:
    """(kind, top element) of a parsed document."""
    if root.tag == "InverseKinematicsTool":
        return "ik_setup", root
    if root.tag != "OpenSimDocument":
        return "other", root
    for c in root:
        if not isinstance(c.tag, str):
            continue
        if c.tag == "Model":
            return "model", c
        if c.tag == "InverseKinematicsTool":
            return "ik_setup", c
        if c.tag in TOOL_TAGS or c.tag.endswith("Tool"):
            return "tool", c
        return "opensim_other", c
    return "empty", root


def _latin1_fallback(data: bytes, file: str, exc: ReadError, rep: Reporter):
    """The tree of a document declared UTF-8 (or undeclared) holding bytes invalid in UTF-8, read
    as Latin-1 as OpenSim 4.6 and osimlite's model reader do (OSL102 as a warning); None otherwise."""
    if "Invalid bytes in character encoding" not in exc.reason:
        return None
    try:
        tree = parse_xml_bytes(data.decode("latin-1").encode("utf-8"), file)
    except ReadError:
        return None
    if (tree.docinfo.encoding or "UTF-8").upper().replace("-", "") != "UTF8":
        return None
    rep.add("OSL102", f"{exc.reason}: bytes invalid in UTF-8; OpenSim 4.6 and osimlite read them as Latin-1; "
            "expected UTF-8 (re-save the file as UTF-8)", file, exc.line, severity="warning")
    return tree


def load_xml(path: Path, file: str, rep: Reporter) -> XmlDoc | None:
    """Read, scan and parse ``path``; None (with findings) when it cannot be checked further."""
    if not size_ok(path, file, rep):
        return None
    data = read_bytes(path, file, rep)
    if data is None:
        return None
    if not security_ok(data, file, rep):
        return None
    wide = _wide_xml(data)
    if wide:
        rep.add("OSL813", f"the document is {wide}-encoded; osimlite reads it but OpenSim 4.6 fails to load it "
                "(measured: 'The given Node was not an Element'); expected UTF-8", file, 1)
    data = qualified_tags(data)
    try:
        tree = parse_xml_bytes(data, file)
    except ReadError as exc:
        tree = _latin1_fallback(data, file, exc, rep)
        if tree is None:
            if "entities" in exc.reason or "entity" in exc.reason.lower() and "amplification" in exc.reason.lower():
                rep.add("OSL151", exc.reason + "; expected no entities", file, exc.line)
            else:
                rep.add("OSL102", exc.reason + ("" if "expected" in exc.reason else "; expected well-formed XML"),
                        file, exc.line)
            return None
    root = tree.getroot()
    for el in root.iter():
        if isinstance(el.tag, str) and el.tag.startswith("{" + XINCLUDE_NS + "}"):
            rep.add("OSL152", "the document uses XInclude; expected a self-contained document; the file was not "
                    "checked further", file, el.sourceline, element_path(el.getparent()) if el.getparent()
                    is not None else None)
            return None
    _long_values(root, file, rep)
    kind, top = classify(root)
    version = None
    vraw = root.get("Version") if root.tag == "OpenSimDocument" else None
    if vraw is not None:
        try:
            version = int(vraw.strip())
        except ValueError:
            version = None
    return XmlDoc(path, file, data, tree, root, kind, top, version)


# ------------------------------------------------------------------ value parsing
def numbers(text: str | None) -> list[float] | None:
    """Whitespace-separated numbers (inf/nan allowed), or None if a token is not a number."""
    out = []
    for tok in (text or "").split():
        try:
            out.append(float(tok))
        except ValueError:
            low = tok.lower()
            if low in ("infinity", "+infinity", "-infinity", "1.#inf", "-1.#inf"):
                out.append(-math.inf if low.startswith("-") else math.inf)
            else:
                return None
    return out


def boolean(text: str | None) -> bool | None:
    low = (text or "").strip().lower()
    if low in ("true", "1"):
        return True
    if low in ("false", "0"):
        return False
    return None


def leaf_text(el: Any, tag: str) -> tuple[Any, str | None]:
    """(element, stripped text) of the first direct child ``tag`` (or (None, None))."""
    for c in el:
        if c.tag == tag:
            return c, (c.text or "").strip()
    return None, None


def kids(el: Any, tag: str | None = None) -> list:
    return [c for c in el if isinstance(c.tag, str) and (tag is None or c.tag == tag)]
