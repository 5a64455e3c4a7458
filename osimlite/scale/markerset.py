"""Marker sets: reading a ``<MarkerSet>`` file, replacing a model's markers as OpenSim's
``Model::updateMarkerSet`` and ``deleteUnusedMarkers`` do, and writing a MarkerSet document as
``Model::writeMarkerFile`` does (MarkerPlacer's ``output_marker_file``).

The model's document is edited at the text level: only the ``<MarkerSet>``'s ``<objects>`` is
rewritten, markers the edit keeps are copied from the source verbatim.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ModelError, ReadError
from ..fileio import atomic_write
from ..formats.osim import read_model_bytes
from ..formats.osim_edit import SourceEditor, reindent
from ..model.model import Model
from ..xmlsafe import child, children, read_xml

_C_PARENT = ("<!--Path to a Component that satisfies the Socket 'parent_frame' of type PhysicalFrame (description: "
             "The frame to which this station is fixed.).-->")
_C_LOCATION = "<!--The fixed location of the station expressed in its parent frame.-->"
_C_FIXED = ("<!--Flag (true or false) specifying whether the marker is fixed in its parent frame during the marker "
            "placement step of scaling.  If false, the marker is free to move within its parent Frame to match its "
            "experimental counterpart.-->")


def g17(v: float) -> str:
    """A number as OpenSim 4.6 writes it in XML (17 significant digits, ``%.17g``)."""
    v = float(v)
    return "0" if v == 0 else "%.17g" % v


@dataclass
class MarkerSpec:
    """A marker of a marker-set file: ``body`` is the base name of its parent frame."""
    name: str
    parent: str            # frame path in the model, e.g. /bodyset/torso
    location: np.ndarray   # m, in the parent frame
    fixed: bool = False
    line: int | None = None


def read_marker_set(path, model: Model) -> list[MarkerSpec]:
    """The markers of a MarkerSet file (3.x ``<body>`` or 4.x ``<socket_parent_frame>``), each
    resolved against ``model``'s frames; a ReadError names a marker on an unknown body."""
    path = Path(path)
    _, tree = read_xml(path)
    root = tree.getroot()
    mset = root if root.tag == "MarkerSet" else child(root, "MarkerSet")
    if mset is None:
        raise ReadError(f"expected a <MarkerSet> as the root (or below <{root.tag}>)", path=path, line=root.sourceline)
    objs = child(mset, "objects")
    out = []
    frames = {b.name: b.path for b in model.bodies}
    frames.update({model.ground_name: "/ground", "ground": "/ground"})
    paths = set(frames.values()) | set(model.frames)
    for el in children(objs) if objs is not None else []:
        if el.tag != "Marker":
            continue
        name = (el.get("name") or "").strip()
        where = f"/MarkerSet/objects/Marker[{name}]"
        ref_el = child(el, "socket_parent_frame")
        if ref_el is None:
            ref_el = child(el, "body")
        ref = (ref_el.text or "").strip() if ref_el is not None else ""
        if ref in frames:
            parent = frames[ref]
        elif ref.startswith("/") and ref in paths:
            parent = ref
        elif ref.rsplit("/", 1)[-1] in frames:
            parent = frames[ref.rsplit("/", 1)[-1]]
        else:
            import difflib
            close = difflib.get_close_matches(ref.rsplit("/", 1)[-1], list(frames), n=1)
            raise ReadError(f"marker {name!r} is on {ref!r}, which is not a body of model {model.name!r}"
                            + (f" (did you mean {close[0]!r}?)" if close else ""),
                            path=path, line=el.sourceline, element=where)
        loc_el = child(el, "location")
        try:
            loc = np.array([float(v) for v in (loc_el.text or "").split()] if loc_el is not None else [0, 0, 0])
        except ValueError:
            loc = np.zeros(0)
        if loc.shape != (3,) or not np.all(np.isfinite(loc)):
            raise ReadError(f"marker {name!r}: <location> must hold three finite numbers, got "
                            f"{(loc_el.text or '').strip() if loc_el is not None else ''!r}",
                            path=path, line=el.sourceline if loc_el is None else loc_el.sourceline, element=where)
        fx = child(el, "fixed")
        fixed = (fx.text or "").strip().lower() in ("true", "1") if fx is not None else False
        out.append(MarkerSpec(name, parent, loc, fixed, el.sourceline))
    return out


def _marker_source(spec: MarkerSpec, model: Model, indent: str, loc: str | None = None) -> str:
    """A new <Marker> element in the model's document dialect (no leading indent on line one);
    ``loc``: the text of its <location> (default: the spec's location, ``%.17g``)."""
    i1 = indent + "\t"
    loc = " ".join(g17(v) for v in spec.location) if loc is None else loc
    fixed = "true" if spec.fixed else "false"
    if model.version < 30000:
        body = spec.parent.rsplit("/", 1)[-1] if spec.parent != "/ground" else model.ground_name
        return (f'<Marker name="{spec.name}">\n{i1}<body>{body}</body>\n{i1}<location>{loc}</location>\n'
                f"{i1}<fixed>{fixed}</fixed>\n{indent}</Marker>")
    return (f'<Marker name="{spec.name}">\n{i1}{_C_PARENT}\n{i1}<socket_parent_frame>{spec.parent}'
            f"</socket_parent_frame>\n{i1}{_C_LOCATION}\n{i1}<location>{loc}</location>\n{i1}{_C_FIXED}\n"
            f"{i1}<fixed>{fixed}</fixed>\n{indent}</Marker>")


def rewrite_markers(model: Model, markers: list[str | MarkerSpec], name: str | None = None) -> Model:
    """A new model whose MarkerSet holds ``markers`` in that order: a name keeps the model's own
    marker (its source text copied verbatim), a :class:`MarkerSpec` is written anew; ``name``: a new
    ``<Model name>`` too."""
    doc = model.document
    if doc is None:
        raise ModelError("rewriting markers needs a model read from a file")
    enc = doc.text_encoding or doc.tree.docinfo.encoding or "UTF-8"
    ed = SourceEditor(doc.data.decode(enc), doc.tree.getroot())
    edit_marker_set(ed, doc.tree.getroot(), model, markers, name)
    return read_model_bytes(ed.result().encode(enc), model.path)


def own_markers(root) -> dict:
    """Name → <Marker> element of the document's MarkerSet (the first of a name)."""
    model_el = child(root, "Model") if root.tag == "OpenSimDocument" else root
    mset = child(model_el, "MarkerSet")
    own = {}
    if mset is not None and child(mset, "objects") is not None:
        for el in children(child(mset, "objects")):
            if el.tag == "Marker":
                own.setdefault(el.get("name"), el)
    return own


def edit_marker_set(ed: SourceEditor, root, model: Model, markers: list[str | MarkerSpec], name: str | None = None,
                    location_text=None) -> None:
    """The edits of :func:`rewrite_markers` added to ``ed`` (an editor of ``model``'s document,
    whose root element is ``root``). ``location_text(marker)`` (a MarkerSpec, or a document
    <Marker> element): the new text of its <location>, or None to keep it."""
    model_el = child(root, "Model") if root.tag == "OpenSimDocument" else root
    mset = child(model_el, "MarkerSet")
    own = own_markers(root)
    if mset is None:
        ind = ed.indent_of(child(model_el, "BodySet")) if child(model_el, "BodySet") is not None else "\t\t"
        chunks = _chunks(markers, own, ed, model, ind + "\t\t", location_text)
        body = "".join(f"\n{ind}\t\t{c}" for c in chunks)
        ed.insert_before_end(model_el, f"\n{ind}<MarkerSet name=\"markerset\">\n{ind}\t<objects>{body}\n{ind}\t</objects>"
                                       f"\n{ind}\t<groups />\n{ind}</MarkerSet>")
    else:
        objs = child(mset, "objects")
        ind = ed.indent_of(mset)
        chunks = _chunks(markers, own, ed, model, ind + "\t\t", location_text)
        body = "".join(f"\n{ind}\t\t{c}" for c in chunks)
        new_objs = f"<objects>{body}\n{ind}\t</objects>" if chunks else "<objects />"
        if objs is None:
            ed.insert_before_end(mset, f"\n{ind}\t{new_objs}")
        else:
            ed.replace(objs, new_objs)
    if name and name != model.name:
        ed.set_attribute(model_el, "name", name)


def _chunks(markers, own, ed: SourceEditor, model: Model, indent: str, location_text=None) -> list[str]:
    out = []
    for m in markers:
        if isinstance(m, MarkerSpec):
            out.append(_marker_source(m, model, indent, location_text(m) if location_text else None))
        else:
            el = own[m]
            src = ed.source(el)
            new = location_text(el) if location_text else None
            if new is not None:   # the <location> leaf's text replaced inside the element's source
                s0 = ed.span(el)[0]
                a, b, _ = ed.tmap.leaf_span(child(el, "location"))
                src = src[:a - s0] + new + src[b - s0:]
            out.append(reindent(src, ed.indent_of(el), indent))
    return out


@dataclass
class PendingMarkerSet:
    """GenericModelMaker's MarkerSet not yet written into the model's document: ``markers`` in
    order (a name: the document's own marker; a :class:`MarkerSpec`: a marker-set file's), and the
    new ``<Model name>``. :func:`osimlite.scale.scaler.scale_model` writes it in the same pass as
    the scaling; :func:`materialized` writes it alone."""
    markers: list
    name: str | None = None
    doc_name: str | None = None   # the document's own <Model name>


def marker_set_model(model: Model, specs: list[MarkerSpec], name: str | None = None) -> Model:
    """``Model::updateMarkerSet`` in memory (:func:`update_marker_set` without writing and
    re-reading the document): a copy of ``model`` with updateMarkerSet's markers, its document
    still ``model``'s with the rewrite pending (``.pending_markers``)."""
    from ..model.model import Marker
    new_names = {s.name for s in specs}
    keep = [m.name for m in model.markers if m.name not in new_names]
    new = model.copy()
    mine = {m.name: m for m in new.markers}
    new.markers = [mine[n] for n in keep] + [Marker(s.name, s.parent, np.array(s.location, float), s.fixed, s.line)
                                             for s in specs]
    new._marker_index = {m.name: i for i, m in enumerate(new.markers)}
    new._kin = None
    if name:
        new.name = name
    new.pending_markers = PendingMarkerSet(keep + list(specs), name, model.name)
    return new


def materialized(model: Model) -> Model:
    """The model with its pending MarkerSet (:func:`marker_set_model`) written and read back
    (the model itself when nothing is pending)."""
    pending = getattr(model, "pending_markers", None)
    if pending is None:
        return model
    base = model.copy()
    base.pending_markers = None
    base.name = pending.doc_name
    return rewrite_markers(base, pending.markers, pending.name)


def update_marker_set(model: Model, specs: list[MarkerSpec], name: str | None = None) -> Model:
    """``Model::updateMarkerSet``: each marker of ``specs`` replaces the model's marker of that
    name (which is removed) and is appended; the model's other markers keep their order."""
    new_names = {s.name for s in specs}
    keep: list[str | MarkerSpec] = [m.name for m in model.markers if m.name not in new_names]
    return rewrite_markers(model, keep + list(specs), name)


def delete_unused_markers(model: Model, names) -> tuple[Model, list[str]]:
    """``Model::deleteUnusedMarkers``: drop the model markers not in ``names``; returns the new
    model (the same object when nothing is dropped) and the dropped names."""
    names = set(names)
    dropped = [m.name for m in model.markers if m.name not in names]
    if not dropped:
        return model, []
    return rewrite_markers(model, [m.name for m in model.markers if m.name in names]), dropped


def write_marker_set_file(model: Model, path, protect: tuple = ()) -> None:
    """The model's markers as a MarkerSet document, laid out as OpenSim 4.6 writes it."""
    lines = ['<?xml version="1.0" encoding="UTF-8" ?>', '<OpenSimDocument Version="40600">',
             '\t<MarkerSet name="markerset">', "\t\t<objects>"]
    for m in model.markers:
        spec = MarkerSpec(m.name, m.parent_frame, m.location, m.fixed)
        lines.append("\t\t\t" + _marker_source_4x(spec, "\t\t\t"))
    lines += ["\t\t</objects>", "\t\t<groups />", "\t</MarkerSet>", "</OpenSimDocument>", ""]
    with atomic_write(path, protect=protect) as fh:
        fh.write("\n".join(lines))


def _marker_source_4x(spec: MarkerSpec, indent: str) -> str:
    class _V4:
        version = 40600
    return _marker_source(spec, _V4, indent)  # type: ignore[arg-type]
