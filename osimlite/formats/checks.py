"""File-level checks of marker and motion data, shared by every tool and by ``osimlite.validate``.

One rule table (:data:`FILE_RULES`): the validator registers these rules as its own (same IDs,
severities, titles and hints, ``docs/validate.md``) and reports :func:`marker_data_issues` as
findings; the tools (``ik``, ``refine``, ``report``, ``convert``) run the same function on every
marker file they read (:func:`osimlite.formats.markers.read_markers`) and :func:`enforce` refuses
the file with the validator's message where the validator says *error* and warns where it warns.

Checks (cheap: one pass over the positions):

* **OSL751** the declared ``Units`` against the size of the marker cloud (median over frames of
  the bounding-box diagonal of the present markers, in file units). A human subject spans about
  0.1–3 m. *Error* when the numbers are off by a factor a unit typo explains and nothing else
  can (``m`` with a cloud over :data:`M_ERROR_SPAN` = 100 m, i.e. mm data declared as m; ``mm``
  with every value under 5 mm, i.e. m data declared as mm); *warning* for the milder cases
  (``m`` over 10 m, ``cm`` over 10 m or under 5 cm).
* **OSL803** the time column strictly increasing (error: IK would pair frames with wrong times
  and write a motion that goes back in time).
* **OSL804** a marker with no data in any frame (warning: it takes no part in IK).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import ReadError


@dataclass(frozen=True)
class Rule:
    """A check with a stable ID (``OSL<group><nn>``), its group, default severity, title and fix hint."""
    id: str
    group: str
    severity: str
    title: str
    hint: str


#: The file-level rules every tool applies before any work; ``osimlite.validate`` registers them too.
FILE_RULES = (
    Rule("OSL751", "units", "warning", "TRC Units do not match the magnitude of the data",
         "Fix the Units value in line 3 of the .trc (mm, cm or m) to match the numbers."),
    Rule("OSL803", "trial", "error", "time column not strictly increasing",
         "Remove duplicated or out-of-order rows."),
    Rule("OSL804", "trial", "warning", "marker never observed",
         "The marker has no data in the frames used; remove its task or fix the labelling."),
)

M_ERROR_SPAN = 100.0
"""A cloud declared in m that spans more than this (m) is an error: no capture volume is that big."""
M_WARN_SPAN = 10.0
"""A cloud declared in m spanning more than this (m) is a warning."""
MM_ERROR_MAX = 5.0
"""A cloud declared in mm whose largest |value| is under this (mm) is an error (the data are in m)."""


@dataclass(frozen=True)
class Issue:
    """One finding of a file-level check (rule ID, severity, what, 1-based line, element)."""
    rule: str
    severity: str
    message: str
    line: int | None = None
    element: str | None = None


_UNIT_FAMILY = {"mm": "mm", "millimeters": "mm", "MM": "mm", "cm": "cm", "centimeters": "cm", "CM": "cm",
                "m": "m", "meters": "m", "M": "m"}


def extent(pos: np.ndarray, frames=None) -> float | None:
    """Median over frames of the bounding-box diagonal of the present markers (``pos`` (T, M, 3);
    needs >= 2 markers; None when no frame has two)."""
    if pos.ndim != 3 or pos.shape[1] < 2:
        return None
    P = pos if frames is None else pos[frames]
    # np.nanmin/np.nanmax over the markers, bit for bit (fmin/fmax skip NaN; all-NaN gives NaN): a
    # reduction over the first axis of a contiguous (M, T, 3) copy is 8x faster than over axis 1
    Q = np.ascontiguousarray(np.moveaxis(P, 1, 0))
    lo, hi = np.fmin.reduce(Q, axis=0), np.fmax.reduce(Q, axis=0)
    n = np.sum(np.isfinite(P[..., 0]), axis=1)
    diag = np.linalg.norm(hi - lo, axis=1)
    ok = (n >= 2) & np.isfinite(diag)
    if not ok.any():
        return None
    return median(diag[ok])


def median(values) -> float:
    """``float(np.median(values))`` of finite values, bit for bit (for an even count the mean
    of the two middle values, (a + b) / 2, as NumPy computes it), without ``np.median``'s NaN
    check, which imports ``numpy.ma`` (~40 ms in a fresh ``python -m osimlite.ik``)."""
    a = np.asarray(values, dtype=float).ravel()
    n = a.size
    if n == 0:
        return math.nan
    k = n // 2
    if n % 2:
        return float(np.partition(a, k)[k])
    p = np.partition(a, (k - 1, k))
    return float((p[k - 1] + p[k]) / 2)


def units_issues(positions_m: np.ndarray, unit: str, factor: float, line: int | None = 3) -> list[Issue]:
    """OSL751: ``positions_m`` (T, M, 3, metres, as read with ``unit`` = ``factor`` m per file unit)."""
    fam = _UNIT_FAMILY.get(unit)
    if fam is None or positions_m.size == 0:
        return []
    finite = np.isfinite(positions_m[..., 0])
    if not finite.any():
        return []
    # max |value| over the markers whose x is finite (the others count as 0, which changes no maximum)
    absmax = float(np.max(np.abs(np.where(finite[..., None], positions_m, 0.0)))) / factor
    ext = extent(positions_m)
    ext = ext / factor if ext is not None else None

    def typical_distance() -> float:      # only for a message (or when there is no extent)
        return median(np.linalg.norm(positions_m[finite], axis=1)) / factor
    typical = typical_distance() if ext is None else None
    size = ext if ext is not None else typical
    if typical is None and ((fam == "m" and size > M_WARN_SPAN) or (fam == "cm" and size > 1000)):
        typical = typical_distance()
    out = []
    if fam == "m" and size > M_WARN_SPAN:
        sev = "error" if size > M_ERROR_SPAN else "warning"
        out.append(Issue("OSL751", sev, f"Units is {unit!r} but the marker cloud spans {size:.4g} {unit} (typical "
                         f"distance from the origin {typical:.4g}); expected about 0.1-3 m for a subject, got "
                         f"{size:.4g} m: the data are probably in mm", line, "Units"))
    elif fam == "mm" and absmax < MM_ERROR_MAX:
        out.append(Issue("OSL751", "error", f"Units is {unit!r} but the largest |value| is {absmax:.4g}; expected "
                         f"hundreds of mm for a subject, got at most {absmax:.4g} mm: the data are probably in m",
                         line, "Units"))
    elif fam == "cm":
        if size > 1000:
            out.append(Issue("OSL751", "warning", f"Units is {unit!r} but the marker cloud spans {size:.4g} cm; "
                             "expected at most a few hundred cm: the data are probably in mm", line, "Units"))
        elif absmax < 5:
            out.append(Issue("OSL751", "warning", f"Units is {unit!r} but the largest |value| is {absmax:.4g}; "
                             "expected tens of cm for a subject: the data are probably in m", line, "Units"))
    return out


def time_issues(times: np.ndarray, row_line: Callable[[int], int | None] | None = None) -> list[Issue]:
    """OSL803: ``times`` strictly increasing; ``row_line(k)`` gives the 1-based line of data row k."""
    d = np.diff(np.asarray(times, dtype=float))
    bad = np.flatnonzero(~(d > 0))
    if not bad.size:
        return []
    k = int(bad[0])
    line = row_line(k + 1) if row_line is not None else None
    more = f"; {bad.size} such steps, the first at row {k + 2}" if bad.size > 1 else ""
    return [Issue("OSL803", "error", f"expected strictly increasing times, got {times[k]:.6g} s then "
                  f"{times[k + 1]:.6g} s at row {k + 2}{more}", line, "Time")]


# ---------------------------------------------------------------- line numbers of data rows
def trc_data_line(path) -> int | None:
    """1-based line of the first data row of a ``.trc`` (the first non-blank line after line 5)."""
    try:
        with open(path, "rb") as fh:
            for k, raw in enumerate(fh, 1):
                if k > 5 and raw.strip():
                    return k
                if k > 10_000:
                    break
    except OSError:
        pass
    return None


def endheader_line(path) -> int | None:
    """1-based line of ``endheader`` in a motion file (None if not in the first 10,000 lines)."""
    try:
        with open(path, "rb") as fh:
            for k, raw in enumerate(fh, 1):
                if raw.strip() == b"endheader":
                    return k
                if k >= 10_000:
                    break
    except OSError:
        pass
    return None


def motion_row_line(path, row: int) -> int | None:
    """1-based line of data row ``row`` (0-based) of a motion file with a header (None if not found)."""
    start = endheader_line(path)
    if start is None:
        return None
    try:
        with open(path, "rb") as fh:
            seen_labels, n = False, -1
            for k, raw in enumerate(fh, 1):
                if k <= start or not raw.strip():
                    continue
                if not seen_labels:
                    seen_labels = True
                    continue
                n += 1
                if n == row:
                    return k
    except OSError:
        pass
    return None


def never_observed(positions: np.ndarray, names, frames_text: str = "", line: int | None = None) -> list[Issue]:
    """OSL804: each marker of ``positions`` (T, M, 3) with no data in any frame (the validator
    passes the frames it considers and says which in ``frames_text``)."""
    T = positions.shape[0]
    if T == 0:
        return []
    empty = np.flatnonzero(np.isnan(positions[..., 0]).all(axis=0))
    where = f" {frames_text}" if frames_text else ""
    return [Issue("OSL804", "warning", f"marker {names[j]!r} has no data in any of the {T} frames{where}; expected "
                  "it to be observed", line, names[j]) for j in empty]


def marker_data_issues(trc, path=None) -> list[Issue]:
    """Every file-level issue of marker data ``trc`` (a TRCData read from ``path``)."""
    from .trc import TRC_UNITS
    out = units_issues(trc.positions, trc.units, TRC_UNITS[trc.units]) \
        if trc.units in TRC_UNITS and not _suffix_is(path, ".c3d") else []   # C3D: POINT:UNITS, no typed header
    row_line = None
    if path is not None:
        suf = Path(path).suffix.lower()
        if suf == ".trc":
            first = trc_data_line(path)
            row_line = (lambda r: first + r) if first is not None else None
        elif suf in (".mot", ".sto"):
            row_line = lambda r: motion_row_line(path, r)  # noqa: E731
    out += time_issues(trc.times, row_line)
    out += never_observed(trc.positions, trc.marker_names, line=4 if _suffix_is(path, ".trc") else None)
    return out


def _suffix_is(path, suffix: str) -> bool:
    return path is not None and Path(path).suffix.lower() == suffix


class DataWarning(UserWarning):
    """A file-level check (OSL7xx/8xx) that the validator reports as a warning."""


def enforce(issues: list[Issue], path) -> None:
    """Warn for every warning; raise one :class:`ReadError` listing every error (the validator's
    messages, with their rule IDs)."""
    errors = [i for i in issues if i.severity == "error"]
    for i in issues:
        if i.severity == "warning":
            warnings.warn(f"{path}:{i.line}: {i.element}: {i.message} [{i.rule}]" if i.line else
                          f"{path}: {i.message} [{i.rule}]", DataWarning, stacklevel=3)
    if not errors:
        return
    first = errors[0]
    text = f"{first.message} [{first.rule}]"
    for e in errors[1:]:
        text += f"; and line {e.line}: {e.element}: {e.message} [{e.rule}]" if e.line else \
            f"; and {e.message} [{e.rule}]"
    if len(errors) > 1:
        text = f"{len(errors)} errors: " + text
    raise ReadError(text + " (python -m osimlite.validate reports the same; check=False reads the file anyway)",
                    path=path, line=first.line, element=first.element)
