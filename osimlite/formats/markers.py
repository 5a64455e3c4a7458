"""One reader for every marker file a setup may name: .trc, .c3d, and the .sto/.mot marker
tables OpenSim's IK accepts. All give the same :class:`~osimlite.formats.trc.TRCData`
(positions in metres)."""
from __future__ import annotations

import os
from pathlib import Path

from ..errors import ReadError
from .c3d import parse_rotation, read_c3d, rotate_markers
from .storage import read_mot
from .trc import TRCData, markers_from_table, read_trc

__all__ = ["MARKER_SUFFIXES", "read_markers"]

#: File suffixes accepted as marker data (lower case).
MARKER_SUFFIXES = (".trc", ".c3d", ".sto", ".mot")


def read_markers(path: str | os.PathLike, *, rotate: str | None = None, check: bool = True) -> TRCData:
    """Marker trajectories from ``path``, chosen by suffix: ``.c3d`` through ezc3d
    (:func:`osimlite.formats.c3d.read_c3d`, the optional ``c3d`` extra), ``.sto``/``.mot``
    tables (:func:`osimlite.formats.trc.markers_from_table`), anything else as ``.trc``.

    ``rotate`` (e.g. ``"x:-90"``, see :func:`osimlite.formats.c3d.parse_rotation`) turns the
    positions from the lab's axes into the model's, for any of the formats. Raises
    :class:`ReadError` naming the file on bad input (also for a malformed ``rotate``).

    ``check`` (default True) runs the validator's file-level checks on the data
    (:mod:`osimlite.formats.checks`: units plausible for the marker cloud, time strictly
    increasing): a ReadError listing every error-level finding, a warning for each warning.
    """
    suffix = Path(path).suffix.lower()
    if rotate is not None and not str(rotate).strip():
        rotate = None
    if rotate is not None:
        try:
            parse_rotation(rotate)
        except ValueError as exc:
            raise ReadError(str(exc), path=path) from None
    if suffix == ".c3d":
        trc = read_c3d(path, rotate=rotate)
        rotate = None
    elif suffix in (".sto", ".mot"):
        table = read_mot(path)
        trc = markers_from_table(table, path)
        _refuse_coordinate_columns(table, trc, path)
        trc.rate = table_rate(trc.times, table.attrs.get("metadata", {}).get("DataRate"))
    else:
        trc = read_trc(path)
    if check:
        from .checks import enforce, marker_data_issues
        enforce(marker_data_issues(trc, path), path)
    return rotate_markers(trc, rotate) if rotate is not None else trc


_TRIPLES = (("_x", "_y", "_z"), ("_tx", "_ty", "_tz"), ("_1", "_2", "_3"))


def _refuse_coordinate_columns(table, trc: TRCData, path) -> None:
    """A marker table has only time and marker triples; a column that is neither (``pelvis_tilt``,
    ``knee_angle_r``) means a motion of coordinates (a joint-angle ``.mot``), whose
    ``pelvis_tx/ty/tz`` would otherwise be read as one marker called ``pelvis``."""
    used = {"time"}
    for name in trc.marker_names:
        for sfx in _TRIPLES:
            trio = [name + x for x in sfx]
            if all(t in table.columns for t in trio):
                used.update(trio)
                break
    other = [str(c) for c in table.columns if c not in used]
    if other:
        shown = ", ".join(other[:5]) + (f", … ({len(other)} in all)" if len(other) > 5 else "")
        raise ReadError(f"expected a marker table (time and <name>_x/_y/_z, _tx/_ty/_tz or _1/_2/_3 columns), "
                        f"got {len(other)} other column(s): {shown}; this looks like a motion of coordinates "
                        "(e.g. IK's joint-angle .mot), not marker data", path=path)


def table_rate(times, declared=None, tol: float = 1.01e-5) -> float:
    """The frame rate (Hz) of a table's time column: its ``DataRate`` header if it has one, else
    (T-1)/span rounded to the simplest value (an integer, then 1, 2, 3 decimals) that reproduces
    the span to ``tol`` s (the 5-decimal precision of OpenSim's time column: 240 Hz, not
    240.0007218)."""
    import math
    if declared is not None:
        try:
            return float(declared)
        except (TypeError, ValueError):
            pass
    t = times
    if len(t) < 2 or not t[-1] > t[0]:
        return math.nan
    span = float(t[-1] - t[0])
    rate = (len(t) - 1) / span
    for d in (0, 1, 2, 3):
        r = round(rate, d)
        if r > 0 and abs((len(t) - 1) / r - span) <= tol:
            return float(r)
    return rate
