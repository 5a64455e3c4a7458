"""One reader for every marker file a setup may name: .trc, .c3d, and the .sto/.mot marker
tables OpenSim's IK accepts. All give the same :class:`~osimlite.formats.trc.TRCData`
(positions in metres)."""
from __future__ import annotations

import os
from pathlib import Path

from ..errors import ReadError
from .storage import read_mot
from .trc import TRCData, markers_from_table, read_trc

__all__ = ["MARKER_SUFFIXES", "read_markers"]

#: File suffixes accepted as marker data (lower case).
MARKER_SUFFIXES = (".trc", ".c3d", ".sto", ".mot")


def read_markers(path: str | os.PathLike, *, rotate: str | None = None) -> TRCData:
    """Marker trajectories from ``path``, chosen by suffix: ``.c3d`` through ezc3d
    (:func:`osimlite.formats.c3d.read_c3d`, the optional ``c3d`` extra), ``.sto``/``.mot``
    tables (:func:`osimlite.formats.trc.markers_from_table`), anything else as ``.trc``.

    ``rotate`` (e.g. ``"x:-90"``, see :func:`osimlite.formats.c3d.parse_rotation`) turns the
    positions from the lab's axes into the model's, for any of the formats. Raises
    :class:`ReadError` naming the file on bad input (also for a malformed ``rotate``).
    """
    suffix = Path(path).suffix.lower()
    if rotate is not None and not str(rotate).strip():
        rotate = None
    if rotate is not None or suffix == ".c3d":   # (not imported by a plain .trc run)
        from .c3d import parse_rotation, read_c3d, rotate_markers
    if rotate is not None:
        try:
            parse_rotation(rotate)
        except ValueError as exc:
            raise ReadError(str(exc), path=path) from None
    if suffix == ".c3d":
        return read_c3d(path, rotate=rotate)
    if suffix in (".sto", ".mot"):
        trc = markers_from_table(read_mot(path), path)
    else:
        trc = read_trc(path)
    return rotate_markers(trc, rotate) if rotate is not None else trc
