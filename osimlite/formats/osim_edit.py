"""Text-level edits of an OpenSim document: the minimal-diff writer's general form.

:class:`SourceEditor` maps each element of a parsed document onto its character span in the
source text, and collects edits — a leaf's text, a whole element replaced, an element removed,
text inserted at the end of an element — that are applied in one pass. Everything not edited
stays byte-identical. ``formats/osim.py`` writes marker and frame edits through the same
mapping; the Scale tool writes every scaled value through this editor.
"""
from __future__ import annotations

import re

from ..errors import WriteError
from .osim import _fmt
from .textmap import TextMap as _TextMap


def fmt_number(v: float) -> str:
    """Shortest text that reads back to exactly ``v``."""
    return _fmt(v)


def fmt_vector(vals) -> str:
    return " ".join(_fmt(v) for v in vals)


class SourceEditor:
    """Edits of one document's text, keyed by its lxml elements."""

    def __init__(self, text: str, root):
        self.text = text
        self.tmap = _TextMap.of(text, root)
        self._ends = self.tmap.ends
        self.edits: list[tuple[int, int, str]] = []

    # ------------------------------------------------------------------ spans
    def span(self, elem) -> tuple[int, int]:
        """(start, end) of the whole element in the source text."""
        s = self.tmap.offsets[id(elem)]
        return s, self._ends[s]

    def source(self, elem) -> str:
        s, e = self.span(elem)
        return self.text[s:e]

    def indent_of(self, elem) -> str:
        """The whitespace before the element's start tag on its line."""
        s = self.tmap.offsets[id(elem)]
        j = self.text.rfind("\n", 0, s)
        return self.text[j + 1:s] if self.text[j + 1:s].strip() == "" else ""

    # ------------------------------------------------------------------ edits
    def set_text(self, elem, new_text: str) -> None:
        """Replace a leaf element's text content (keeps its tags)."""
        s, e, selfclosing = self.tmap.leaf_span(elem)
        if selfclosing:
            self.edits.append((s, e, f"<{elem.tag}>{new_text}</{elem.tag}>"))
        else:
            self.edits.append((s, e, new_text))

    def set_vector(self, elem, vals) -> None:
        """A leaf of numbers, keeping the leading whitespace the file had."""
        old = elem.text or ""
        lead = old[: len(old) - len(old.lstrip())] if old.strip() else ""
        self.set_text(elem, lead + fmt_vector(vals))

    def set_attribute(self, elem, name: str, value: str) -> None:
        """Set attribute ``name`` of ``elem``'s start tag (added if absent)."""
        s = self.tmap.offsets[id(elem)]
        end, _ = self.tmap.tag_end(s)
        tag = self.text[s:end]
        esc = value.replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;")
        m = re.search(r'\s%s\s*=\s*(["\'])(.*?)\1' % re.escape(name), tag)
        if m:
            self.edits.append((s + m.start(2), s + m.end(2), esc))
        else:
            at = s + 1 + len(elem.tag)
            self.edits.append((at, at, f' {name}="{esc}"'))

    def replace(self, elem, new_source: str) -> None:
        s, e = self.span(elem)
        self.edits.append((s, e, new_source))

    def remove(self, elem) -> None:
        """Remove the element and the whitespace line it sat on."""
        s, e = self.span(elem)
        j = self.text.rfind("\n", 0, s)
        if self.text[j + 1:s].strip() == "":
            s = j if j >= 0 else s
        self.edits.append((s, e, ""))

    def insert_before_end(self, elem, new_source: str) -> None:
        """Insert text just before ``elem``'s close tag (a self-closing element is opened up)."""
        s, e = self.span(elem)
        if self.text[e - 2:e] == "/>":
            indent = self.indent_of(elem)
            self.edits.append((e - 2, e, f">{new_source}\n{indent}</{elem.tag}>"))
            return
        close = self.text.rfind("</", s, e)
        j = self.text.rfind("\n", 0, close)
        at = j if self.text[j + 1:close].strip() == "" and j > s else close
        self.edits.append((at, at, new_source))

    # ------------------------------------------------------------------ output
    def result(self) -> str:
        if not self.edits:
            return self.text
        edits = sorted(self.edits, key=lambda x: (x[0], x[1]))
        out, pos = [], 0
        for s, e, new in edits:
            if s < pos:
                raise WriteError(f"overlapping edits of the source text at offset {s}")
            out.append(self.text[pos:s])
            out.append(new)
            pos = e
        out.append(self.text[pos:])
        return "".join(out)


def reindent(source: str, old_indent: str, new_indent: str) -> str:
    """``source`` (an element's text whose first line had ``old_indent``) moved to ``new_indent``."""
    lines = source.split("\n")
    out = [lines[0]]
    for ln in lines[1:]:
        out.append(new_indent + ln[len(old_indent):] if ln.startswith(old_indent) else new_indent + ln.lstrip())
    return "\n".join(out)


def with_leaf_edits(model, data: bytes):
    """``model`` with its document replaced by ``data``: the same document with only leaf texts
    edited (values no :class:`~osimlite.Model` field holds, e.g. muscle properties), so the model's
    contents stay as they are and only the write-back records move to the new tree (element by
    element, in document order). Saves a full re-read; raises WriteError if ``data`` has another
    element structure. Returns ``model`` (changed in place)."""
    from dataclasses import replace

    from lxml import etree

    from ..xmlsafe import parse_xml_bytes
    doc = model.document
    enc = doc.text_encoding or doc.tree.docinfo.encoding or "UTF-8"
    tree = parse_xml_bytes(data if doc.text_encoding is None else data.decode(enc).encode("utf-8"), doc.path)
    old = [e for e in doc.tree.getroot().iter() if isinstance(e.tag, str)]
    new = [e for e in tree.getroot().iter() if isinstance(e.tag, str)]
    if len(old) != len(new) or any(a.tag != b.tag for a, b in zip(old, new)):
        raise WriteError("with_leaf_edits: the new document's elements differ from the model's document")
    where = {id(e): k for k, e in enumerate(old)}

    def move(rec):
        return tuple(new[where[id(v)]] if isinstance(v, etree._Element) and id(v) in where else v for v in rec)
    model.document = replace(doc, data=data, tree=tree,
                             markers={k: move(v) for k, v in doc.markers.items()},
                             frames={k: move(v) for k, v in doc.frames.items()},
                             coordinates={k: move(v) for k, v in doc.coordinates.items()})
    return model
