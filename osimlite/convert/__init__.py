"""Convert marker files between formats: ``python -m osimlite.convert IN.c3d OUT.trc [--rotate x:-90]``.

Reads anything :func:`osimlite.formats.markers.read_markers` reads (.c3d, .trc, .sto/.mot
marker tables), optionally rotates it from the lab's axes into OpenSim's, and writes a .trc
in OpenSim's layout (atomically, never over the input).
"""
from __future__ import annotations

import os
from pathlib import Path

from ..errors import WriteError
from ..formats.markers import read_markers
from ..formats.trc import TRC_UNITS, TRCData, write_trc

__all__ = ["convert_markers"]


def convert_markers(src: str | os.PathLike, dst: str | os.PathLike, *, rotate: str | None = None,
                    units: str | None = None) -> TRCData:
    """Read the marker file ``src``, rotate it by ``rotate`` (e.g. ``"x:-90"``) and write ``dst``
    (.trc) in ``units`` (default: the source's units, e.g. C3D ``POINT:UNITS``). Returns the data
    written (positions in metres). Raises ReadError/WriteError naming the file."""
    dst = Path(dst)
    if dst.suffix.lower() != ".trc":
        raise WriteError(f"{dst}: the output must be a .trc file")
    if units is not None and units not in TRC_UNITS:
        raise WriteError(f"{dst}: units {units!r} is not one of {', '.join(TRC_UNITS)}")
    trc = read_markers(src, rotate=rotate)
    write_trc(dst, trc, units=units or trc.units or "mm", protect=(Path(src),))
    return trc
