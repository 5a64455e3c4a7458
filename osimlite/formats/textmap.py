"""Where each element of a parsed XML document sits in its source text.

:class:`TextMap` maps lxml elements onto the character offsets of their start tags and of their
ends (just after the close tag or the ``/>``): what the minimal-diff writer (``formats/osim.py``)
and the source editor (``formats/osim_edit.py``) splice their edits into. Everything else of the
text stays byte-identical, so the mapping must be exact.

Two ways to the same map:

* the fast one, vectorised with NumPy over the characters: every ``<`` outside comments and
  processing instructions opens a start or a close tag, which ends at the next ``>``; elements
  are paired with their close tags by nesting depth (at each depth, opens and closes alternate
  in a well-formed document). It applies when the text has no CDATA section or DOCTYPE and every
  start tag's quotes are balanced up to its first ``>`` (no ``>`` inside an attribute value);
* the general one, a regular-expression tokenizer (comments, CDATA, processing instructions,
  declarations, quoted attribute values), used for every other document and whenever the fast
  one's own checks fail.

Both check that the start tags found are the document's elements, in order and by name.
"""
from __future__ import annotations

import re

import numpy as np

from ..errors import WriteError

_LT, _GT, _SLASH, _BANG, _QMARK, _DASH, _DQ, _SQ = (ord(c) for c in "<>/!?-\"'")


class TextMap:
    """Maps lxml elements to character offsets of their start tags in the source text.

    ``offsets``: id(element) → offset of its ``<``; ``ends``: start offset → offset just after
    the element's end. The element proxies are kept alive (``_alive``), so that lxml hands out the
    same objects (and ids) for these nodes later."""

    def __init__(self, text: str, root):
        self.text = text
        elements = [e for e in root.iter() if isinstance(e.tag, str)]
        found = _fast_tokens(text)
        if found is None or not _names_match(text, found[0], elements, strict=True):
            found = _regex_tokens(text)
            if len(found[0]) != len(elements):
                raise WriteError("cannot map the model's elements onto its source text (unexpected markup)")
            _names_match(text, found[0], elements, strict=False)
        starts, ends = found
        self.offsets: dict[int, int] = dict(zip(map(id, elements), starts))
        self._ends: dict[int, int] = ends
        self._alive = elements

    @classmethod
    def of(cls, text: str, root) -> "TextMap":
        """The map of ``text`` parsed as ``root``, reused while the same document is mapped again
        (a model is edited, then written; a scaled model's placed copy shares its document)."""
        key = (id(root), hash(text))
        hit = _CACHE.get(key)
        if hit is not None and hit.text == text:
            return hit
        tm = cls(text, root)
        _CACHE[key] = tm
        while len(_CACHE) > 4:
            del _CACHE[next(iter(_CACHE))]
        return tm

    @property
    def ends(self) -> dict[int, int]:
        """Start-tag offset -> offset just after the element's end (close tag or ``/>``)."""
        return self._ends

    def tag_end(self, off: int) -> tuple[int, bool]:
        """Offset just after the start tag at ``off``, and whether it is self-closing."""
        t, i, q = self.text, off + 1, None
        while i < len(t):
            ch = t[i]
            if q:
                if ch == q:
                    q = None
            elif ch in "\"'":
                q = ch
            elif ch == ">":
                return i + 1, t[i - 1] == "/"
            i += 1
        raise WriteError("unterminated start tag in the source text")

    def leaf_span(self, elem) -> tuple[int, int, bool]:
        """(start, end, self_closing) of a leaf element's text content."""
        off = self.offsets[id(elem)]
        end, selfclosing = self.tag_end(off)
        if selfclosing:
            return off, end, True
        close = self.text.find("</", end)
        return end, close, False


def _names_match(text: str, starts, elements, strict: bool) -> bool:
    """Whether the start tags at ``starts`` name ``elements`` in order. ``strict``: a plain
    comparison (False on any difference); else namespaced and ``::`` names are compared by their
    local part and a difference raises WriteError."""
    if len(starts) != len(elements):
        return False
    for off, e in zip(starts, elements):
        tag = e.tag
        n = len(tag) + 1
        if text.startswith(tag, off + 1) and (text[off + n:off + n + 1] in " \t\r\n/>"):
            continue
        if strict:
            return False
        m = _NAME.match(text, off + 1)
        name = m.group(0) if m else ""
        local = tag.split("}")[-1]
        if local != name and local != name.replace("::", "__").split(":")[-1]:
            raise WriteError(f"cannot map element <{tag}> onto the source text (found <{name}>)")
    return True


_NAME = re.compile(r"[^\s/>]+")
#: the last documents mapped (a map keeps its root element alive, so its id stays that root's)
_CACHE: dict[tuple[int, int], TextMap] = {}


def _fast_tokens(text: str) -> tuple[list[int], dict[int, int]] | None:
    """(start-tag offsets in document order, start → end) by array operations, or None where the
    text has markup this way does not handle (the regular-expression tokenizer then maps it)."""
    if "<![CDATA[" in text or "<!DOCTYPE" in text:
        return None
    a = np.frombuffer(text.encode("ascii"), np.uint8) if text.isascii() else \
        np.frombuffer(text.encode("utf-32-le"), np.uint32)
    n = a.size
    lt = np.flatnonzero(a == _LT)
    gt = np.flatnonzero(a == _GT)
    if lt.size == 0 or gt.size == 0 or lt[-1] + 3 >= n:
        return None
    nxt = a[lt + 1]
    # comments and processing instructions: masked, with everything inside them
    spans = []
    com = lt[(nxt == _BANG) & (a[np.minimum(lt + 2, n - 1)] == _DASH) & (a[np.minimum(lt + 3, n - 1)] == _DASH)]
    if com.size:
        cend = gt[(gt >= 2) & (a[gt - 1] == _DASH) & (a[gt - 2] == _DASH)]
        k = np.searchsorted(cend, com + 4)
        if np.any(k >= cend.size):
            return None
        spans.append((com, cend[k]))
    pis = lt[nxt == _QMARK]
    if pis.size:
        pend = gt[(gt >= 1) & (a[gt - 1] == _QMARK)]
        k = np.searchsorted(pend, pis + 2)
        if np.any(k >= pend.size):
            return None
        spans.append((pis, pend[k]))
    keep = np.ones(lt.size, bool)
    if spans:
        s0 = np.concatenate([s for s, _ in spans])
        s1 = np.concatenate([e for _, e in spans])
        o = np.argsort(s0, kind="stable")
        s0, s1 = s0[o], s1[o]
        # spans in document order; one opened inside another is part of it (a '<?' in a comment)
        top = np.maximum.accumulate(s1)
        outer = np.ones(s0.size, bool)
        outer[1:] = s0[1:] > top[:-1]
        s0, s1 = s0[outer], s1[outer]
        j = np.searchsorted(s0, lt, side="right") - 1
        keep = ~((j >= 0) & (lt <= s1[np.maximum(j, 0)]))
    tok = lt[keep]
    if tok.size == 0:
        return None
    kind = a[tok + 1]
    if np.any(kind == _BANG) or np.any(kind == _QMARK):
        return None
    is_close = kind == _SLASH
    k = np.searchsorted(gt, tok)
    if np.any(k >= gt.size):
        return None
    tend = gt[k]                                   # each tag's '>'
    # a tag ends before the next '<' (else a '>' or '<' sits in an attribute value: not handled here)
    nxt_lt = np.append(lt, n)[np.searchsorted(lt, tok, side="right")]
    if np.any(tend > nxt_lt):
        return None
    for q in (_DQ, _SQ):                            # quotes balanced inside every tag
        qs = np.flatnonzero(a == q)
        if qs.size and np.any((np.searchsorted(qs, tend) - np.searchsorted(qs, tok)) % 2):
            return None
    selfclosing = ~is_close & (a[tend - 1] == _SLASH)
    delta = np.where(is_close, -1, np.where(selfclosing, 0, 1))
    depth = np.cumsum(delta)
    if depth.size and (depth.min() < 0 or depth[-1] != 0):
        return None
    paired = delta != 0
    level = (depth - (delta == 1))[paired]
    o = np.argsort(level, kind="stable")
    order, lv = np.flatnonzero(paired)[o], level[o]
    d = delta[order]
    if d.size % 2 or np.any(d[0::2] != 1) or np.any(d[1::2] != -1) or np.any(lv[0::2] != lv[1::2]):
        return None
    starts = tok[~is_close]
    end = np.empty(tok.size, np.int64)
    end[selfclosing] = tend[selfclosing] + 1
    end[order[0::2]] = tend[order[1::2]] + 1
    return starts.tolist(), dict(zip(starts.tolist(), end[~is_close].tolist()))


# comments, CDATA, processing instructions, DOCTYPE, close tags (group 1), and start tags (group 2: the
# name, group 3: the attributes, ending in "/" when the element is empty)
_TOKENS = re.compile(r"<!--.*?(?:-->|\Z)|<!\[CDATA\[.*?(?:\]\]>|\Z)|<\?.*?(?:\?>|\Z)|<!(?:[^\[>]|\[[^\]]*\])*>?"
                     r"|(</)[^>]*>?|<([^\s/>]+)((?:[^>\"']+|\"[^\"]*\"|'[^']*')*)>?", re.S)


def _regex_tokens(text: str) -> tuple[list[int], dict[int, int]]:
    """(start-tag offsets, start → end) from one regular-expression pass over any XML text."""
    starts, ends, stack = [], {}, []
    for m in _TOKENS.finditer(text):
        if m.group(1) is not None:
            if stack:
                ends[stack.pop()] = m.end()
        elif m.group(2) is not None:
            starts.append(m.start())
            if (m.group(3) or "").endswith("/"):
                ends[m.start()] = m.end()
            else:
                stack.append(m.start())
    return starts, ends
