"""The text map (formats/textmap.py): its vectorised tokenizer gives the regular-expression
tokenizer's map on every document, or declines; either way every element maps onto its own text."""
from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from lxml import etree

from osimlite.formats.textmap import TextMap, _fast_tokens, _regex_tokens

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared" / "data"

_names = st.sampled_from(["a", "objects", "Body", "x_y", "b2", "objects"])
_text = st.sampled_from(["", " 1 2 3 ", "x > y", "it's", '"q"', "\n\t\t", "é ü", "-->", "a -- b"])
_attr = st.sampled_from(["", ' name="n"', " name='n'", ' name="a>b"', " v='it\"s'", ' a="1" b="2"', ' n="ü"'])
_misc = st.sampled_from(["", "<!-- c -->", "<!-- <a> </b> -->", "<?pi x?>", "<!---->", "\n  "])


@st.composite
def _element(draw, depth=0):
    name, attr = draw(_names), draw(_attr)
    if depth > 3 or draw(st.booleans()):
        if draw(st.booleans()):
            return f"<{name}{attr}{draw(st.sampled_from(['/', ' /']))}>"
        return f"<{name}{attr}>{draw(_text)}</{name}>"
    kids = draw(st.lists(_element(depth + 1), max_size=4))
    body = "".join(draw(_misc) + k for k in kids) + draw(_misc)
    return f"<{name}{attr}>{body}</{name}>"


def _check(text: str) -> None:
    root = etree.fromstring(text.encode("utf-8"))
    tm = TextMap(text, root)
    ref_starts, ref_ends = _regex_tokens(text)
    els = [e for e in root.iter() if isinstance(e.tag, str)]
    assert [tm.offsets[id(e)] for e in els] == ref_starts
    assert tm.ends == ref_ends
    fast = _fast_tokens(text)
    if fast is not None:
        assert fast == (ref_starts, ref_ends)
    for e in els:   # every span is that element's own source
        s = tm.offsets[id(e)]
        again = etree.fromstring(text[s:tm.ends[s]].encode("utf-8"))
        assert again.tag == e.tag and len(again) == len(e)


@settings(max_examples=300, deadline=None)
@given(_element(), _misc, _misc)
def test_fast_map_equals_regex_map(el, before, after):
    _check(f"<?xml version='1.0' encoding='UTF-8'?>{before}\n{el}{after}\n")


def test_markup_the_fast_way_declines_is_mapped_the_general_way():
    for text in ['<a><![CDATA[<b>]]><c/></a>', '<a n="x>y"><b/></a>', "<a n='it\"s'><b>1</b></a>"]:
        assert _fast_tokens(text) is None
        _check(text)


@pytest.mark.skipif(not SHARED.is_dir(), reason="needs ../shared/data")
def test_shared_models_and_setups_take_the_fast_way():
    files = sorted(SHARED.rglob("*.osim"))[:40] + sorted(SHARED.rglob("*.xml"))[:20]
    assert files
    for f in files:
        data = f.read_bytes()
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            continue
        fast = _fast_tokens(text)
        assert fast is not None, f
        assert fast == _regex_tokens(text), f


@pytest.mark.skipif(not SHARED.is_dir(), reason="needs ../shared/data")
def test_document_swap_after_leaf_edits_writes_what_a_reread_writes():
    """formats.osim_edit.with_leaf_edits: a model whose document had only leaf texts edited
    writes, after a joint frame moves, the bytes a full re-read of the edited text writes."""
    from osimlite.errors import WriteError
    from osimlite.formats.osim import model_to_bytes, read_model, read_model_bytes
    from osimlite.formats.osim_edit import SourceEditor, with_leaf_edits
    m = read_model(SHARED / "opensim-scale" / "gait2392_subject01" / "gait2392_thelen2003muscle.osim")
    doc = m.document
    ed = SourceEditor(doc.data.decode("utf-8"), doc.tree.getroot())
    for el in doc.tree.getroot().iter("tendon_slack_length"):
        ed.set_text(el, "0.123456789")
    data = ed.result().encode("utf-8")
    full = read_model_bytes(data, m.path)
    swapped = with_leaf_edits(read_model_bytes(doc.data, m.path), data)
    for mm in (full, swapped):
        mm.set_joint_frame(mm.joints[2].name, "parent", translation=[0.01, 0.02, 0.03])
    assert model_to_bytes(swapped) == model_to_bytes(full)
    ed2 = SourceEditor(doc.data.decode("utf-8"), doc.tree.getroot())
    ed2.remove(next(doc.tree.getroot().iter("tendon_slack_length")))
    with pytest.raises(WriteError):
        with_leaf_edits(read_model_bytes(doc.data, m.path), ed2.result().encode("utf-8"))
