"""Safe XML parsing shared by every XML reader (models, setup files).

External entities are never resolved and no network or DTD is loaded; documents that
declare entities are rejected (billion-laughs and XXE).
"""
from __future__ import annotations

import re
from pathlib import Path

from lxml import etree

from .errors import ReadError

_ENTITY_DECL = re.compile(rb"<!ENTITY", re.IGNORECASE)
# OpenSim writes some element names with "::" (e.g. HuntCrossleyForce::ContactParametersSet),
# which is not a valid XML QName; they are read as "__".
_CPP_SCOPE = re.compile(rb"(</?[A-Za-z_][\w.\-]*)::")


def parse_xml_bytes(data: bytes, path: str | Path | None = None) -> etree._ElementTree:
    """Parse ``data`` with entity expansion, DTD loading and network access disabled.

    Raises :class:`ReadError` naming ``path`` and the line for malformed XML or for a
    document that declares entities.
    """
    if not data.strip(b" \t\r\n\x00"):
        raise ReadError("the file is empty; expected an XML document (<OpenSimDocument ...>)", path=path, line=1)
    m = _ENTITY_DECL.search(data)
    if m is not None:
        line = data.count(b"\n", 0, m.start()) + 1
        raise ReadError("the document declares XML entities (<!ENTITY>); osimlite refuses to expand "
                        "entities (external or internal) for safety; remove the DOCTYPE",
                        path=path, line=line)
    parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False,
                             dtd_validation=False, huge_tree=False, remove_comments=False)
    if b"::" in data:
        data = _CPP_SCOPE.sub(rb"\1__", data)
    try:
        tree = etree.ElementTree(etree.fromstring(data, parser))
    except etree.XMLSyntaxError as exc:
        line = getattr(exc, "lineno", None)
        msg = str(exc.msg) if getattr(exc, "msg", None) else str(exc)
        raise ReadError(f"not well-formed XML: {msg}", path=path, line=line) from None
    except ValueError as exc:  # e.g. unicode strings with encoding declaration
        raise ReadError(f"cannot parse XML: {exc}", path=path) from None
    _reject_entities(data, tree, path)
    return tree


def _reject_entities(data: bytes, tree, path) -> None:
    """Refuse documents whose internal DTD declares entities, in any encoding.

    ``xmlsafe`` already rejects ``<!ENTITY`` in ASCII-compatible bytes; a UTF-16 document
    gets past that byte search (lxml then leaves the references unexpanded), so check the
    parsed DTD as well.
    """
    dtd = tree.docinfo.internalDTD
    if dtd is None or next(iter(dtd.entities()), None) is None:
        return
    line = None
    try:
        src = data.decode(tree.docinfo.encoding or "utf-8")
        i = src.find("<!ENTITY")
        line = src.count("\n", 0, i) + 1 if i >= 0 else None
    except (LookupError, UnicodeDecodeError):
        pass
    raise ReadError("the document declares XML entities (<!ENTITY>); osimlite refuses to expand entities "
                    "(external or internal) for safety; remove the DOCTYPE", path=path, line=line)


def read_xml(path: str | Path) -> tuple[bytes, etree._ElementTree]:
    """Read and safely parse an XML file; returns (raw bytes, tree)."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise ReadError("file not found", path=path) from None
    except OSError as exc:
        raise ReadError(f"cannot read file: {exc.strerror or exc}", path=path) from None
    return data, parse_xml_bytes(data, path)


def child(elem, tag: str):
    """The first direct child element named ``tag`` (or None)."""
    if tag and "*" not in tag and "{" not in tag and hasattr(elem, "iterchildren"):
        return next(elem.iterchildren(tag), None)   # lxml's C-level filter: ~2x faster than the loop
    for c in elem:
        if c.tag == tag:
            return c
    return None


def children(elem, tag: str | None = None) -> list:
    """Direct child elements (comments skipped), optionally only those named ``tag``."""
    return [c for c in elem if isinstance(c.tag, str) and (tag is None or c.tag == tag)]


def text(elem, tag: str, default: str | None = None) -> str | None:
    """Stripped text of direct child ``tag``, or ``default`` if absent."""
    c = child(elem, tag)
    if c is None:
        return default
    return (c.text or "").strip()


_COMMENT = re.compile(rb"<!--.*?-->", re.S)
_PI = re.compile(rb"<[?!][^>]*>")
_TAG = re.compile(rb"<([A-Za-z_][\w.\-]*)")


def tool_element(path) -> str | None:
    """The tool element of an OpenSim setup file, without parsing it: the first element inside
    ``<OpenSimDocument>`` (or the root when there is none), comments, declarations and
    processing instructions skipped (``InverseKinematicsTool``, ``MarkerRefinementTool``,
    ``ScaleTool``, ``Model`` …). None when the file cannot be read or holds no element in its
    first 64 kB."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(65536)
    except OSError:
        return None
    head = _PI.sub(b"", _COMMENT.sub(b"", head))
    tags = [m.group(1).decode("ascii", "replace") for m in _TAG.finditer(head)]
    if not tags:
        return None
    if tags[0] == "OpenSimDocument":
        return tags[1] if len(tags) > 1 else None
    return tags[0]
