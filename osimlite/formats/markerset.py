"""A model's markers as an OpenSim ``<MarkerSet>`` document (``.xml``), as OpenSim 4.6's
``model.getMarkerSet().print(file)`` writes it: ``<socket_parent_frame>`` (the body or frame path),
``<location>`` in that frame (m, C's ``%.17g`` as every OpenSim 4.6 double) and ``<fixed>``.

Such a file is what ScaleTool's ``<marker_set_file>`` (ModelScaler, MarkerPlacer) and
``Model.updateMarkerSet`` take: ``osimlite refine --marker-set FILE`` writes the refined markers
so that a lab can carry them to another model of the subject.
"""
from __future__ import annotations

import os
from xml.sax.saxutils import escape, quoteattr

from ..fileio import atomic_write
from ..model.model import Model


def _num(v: float) -> str:
    return format(float(v), ".17g")      # OpenSim 4.6's double format


def marker_set_text(model: Model, names=None, set_name: str = "markerset") -> str:
    """The ``<MarkerSet>`` document of ``model``'s markers (``names``: a subset, in that order)."""
    markers = model.markers if names is None else [model.marker(n) for n in names]
    out = ['<?xml version="1.0" encoding="UTF-8" ?>', '<OpenSimDocument Version="40000">',
           f"\t<MarkerSet name={quoteattr(set_name)}>", "\t\t<objects>"]
    for m in markers:
        out += [f"\t\t\t<Marker name={quoteattr(m.name)}>",
                f"\t\t\t\t<socket_parent_frame>{escape(m.parent_frame)}</socket_parent_frame>",
                f"\t\t\t\t<location>{' '.join(_num(v) for v in m.location)}</location>",
                f"\t\t\t\t<fixed>{'true' if m.fixed else 'false'}</fixed>",
                "\t\t\t</Marker>"]
    out += ["\t\t</objects>", "\t\t<groups />", "\t</MarkerSet>", "</OpenSimDocument>", ""]
    return "\n".join(out)


def write_marker_set(path: str | os.PathLike, model: Model, names=None, protect: tuple = ()) -> None:
    """Write :func:`marker_set_text` to ``path`` atomically (never over a file in ``protect``)."""
    with atomic_write(path, protect=(*protect, model.path)) as fh:
        fh.write(marker_set_text(model, names))
