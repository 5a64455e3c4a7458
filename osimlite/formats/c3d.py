"""Read marker trajectories from .c3d motion-capture files (through ezc3d), as OpenSim's
``C3DFileAdapter`` does, and rotate marker data from the lab's axes into OpenSim's.

ezc3d is an optional dependency: ``pip install 'osimlite[c3d]'``. The conventions, taken from
opensim-core's ``OpenSim/Common/C3DFileAdapter.cpp`` (which also reads through ezc3d) and
stated in ``docs/formats.md``:

* markers are the POINT labels (``POINT:LABELS`` then ``LABELS2``, ``LABELS3`` ...) except
  those listed in ``POINT:ANGLES``, ``FORCES``, ``MOMENTS``, ``POWERS`` and ``SCALARS``;
  labels are taken as ezc3d returns them (trailing blanks trimmed), in file order;
* a point whose residual is negative (the C3D "invalid" flag) or whose value is not finite is
  missing (NaN);
* times are ``frame_index / POINT:RATE`` starting at **0** whatever the header's first frame
  (OpenSim's adapter does the same); frame numbers are 1..T, as OpenSim's ``TRCFileAdapter``
  numbers the rows it writes;
* ``POINT:UNITS`` (``mm``, ``cm``, ``m`` and the spellings OpenSim's ``Units`` class knows)
  scales positions into **metres**, the product OpenSim's IK computes from the table's
  ``Units``.

Rotations (:func:`parse_rotation`) follow OpenSim's ``osimC3D.rotateData(axis, degrees)``:
each step is the active rotation ``SimTK::Rotation(angle, axis)`` applied to every marker
position (``p' = R p``); steps apply in the order given.
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from ..errors import ReadError
from .trc import TRC_UNITS, TRCData

__all__ = ["C3D_EXTRA", "parse_rotation", "read_c3d", "rotate_markers", "rotation_matrix"]

#: The pip extra that installs the C3D reader.
C3D_EXTRA = "c3d"
#: POINT parameters listing labels that are not markers (OpenSim excludes them).
NON_MARKER_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS")

_STEP = re.compile(r"^\s*([xyzXYZ])\s*[:=]?\s*([-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?)\s*$")


def _ezc3d(path):
    try:
        import ezc3d
    except ImportError:
        raise ReadError("reading .c3d files needs the ezc3d package, which is not installed; install "
                        f"it with: pip install 'osimlite[{C3D_EXTRA}]' (or pip install ezc3d)", path=path) from None
    return ezc3d


def _param(params, group: str, name: str):
    try:
        return params[group][name]["value"]
    except (KeyError, TypeError):
        return None


def _labels(params, group: str, base: str) -> list[str]:
    """``base``, ``base2``, ``base3`` ... concatenated, as ezc3d's ``pointNames()``."""
    out: list[str] = []
    first = _param(params, group, base)
    if first is None:
        return out
    out.extend(str(s) for s in first)
    i = 2
    while True:
        more = _param(params, group, f"{base}{i}")
        if more is None:
            return out
        out.extend(str(s) for s in more)
        i += 1


def read_c3d(path: str | os.PathLike, *, rotate: str | None = None) -> TRCData:
    """Marker trajectories of a .c3d file as :class:`TRCData` (positions in metres, lab axes
    unless ``rotate`` names a rotation, see :func:`parse_rotation`).

    ``units`` is the file's ``POINT:UNITS`` spelling; ``metadata`` holds the TRC header keys
    (``DataRate`` … as OpenSim's ``TRCFileAdapter`` writes them for a table read from C3D) and
    ``C3DFirstFrame`` (the header's first frame, informational). Raises :class:`ReadError`
    naming the file when ezc3d is missing, the file cannot be parsed, it holds no markers, or
    its rate, units or labels are unusable.
    """
    path = Path(path)
    ezc3d = _ezc3d(path)
    if not path.is_file():
        raise ReadError("no such file", path=path)
    try:
        c3d = ezc3d.c3d(str(path))
    except Exception as exc:  # ezc3d raises RuntimeError/IOError/std::exception wrappers
        raise ReadError(f"not a readable C3D file ({type(exc).__name__}: {exc})", path=path) from None
    params = c3d["parameters"]
    if "POINT" not in params:
        raise ReadError("no POINT parameter group: expected a C3D file with 3-D marker data", path=path)
    used = _param(params, "POINT", "USED")
    n_used = int(np.asarray(used).reshape(-1)[0]) if used is not None and np.asarray(used).size else 0
    points = np.asarray(c3d["data"]["points"], dtype=np.float64)          # (4, P, T)
    if n_used == 0 or points.ndim != 3 or points.shape[1] == 0:
        raise ReadError("the file holds no 3-D points (POINT:USED = 0): no marker data", path=path)
    n_points, n_frames = points.shape[1], points.shape[2]
    rate_v = _param(params, "POINT", "RATE")
    rate = float(np.asarray(rate_v).reshape(-1)[0]) if rate_v is not None and np.asarray(rate_v).size else math.nan
    if not (math.isfinite(rate) and rate > 0):
        raise ReadError(f"POINT:RATE must be a positive number of frames per second, got {rate:g}", path=path)
    units_v = _param(params, "POINT", "UNITS")
    units = str(units_v[0]).strip() if units_v is not None and len(units_v) else ""
    if units not in TRC_UNITS:
        raise ReadError(f"POINT:UNITS {units!r} is not a length unit OpenSim knows; expected one of "
                        f"{', '.join(TRC_UNITS)}", path=path)
    labels = [s.strip() for s in _labels(params, "POINT", "LABELS")]
    if len(labels) < n_points:
        raise ReadError(f"POINT:LABELS names {len(labels)} points but the data hold {n_points}", path=path)
    labels = labels[:n_points]
    non_marker = {s.strip() for g in NON_MARKER_GROUPS for s in _labels(params, "POINT", g)}
    keep = [i for i, s in enumerate(labels) if s not in non_marker]
    if not keep:
        raise ReadError("every POINT is an angle, force, moment, power or scalar: no marker data", path=path)
    names = [labels[i] for i in keep]
    seen: dict[str, int] = {}
    for i, n in zip(keep, names):
        if not n:
            raise ReadError(f"POINT {i + 1} has an empty label; every marker needs a name", path=path)
        if n in seen:
            raise ReadError(f"duplicate marker label {n!r} (POINT {seen[n] + 1} and {i + 1})", path=path)
        seen[n] = i
    pos = np.transpose(points[:3][:, keep, :], (2, 1, 0)) * TRC_UNITS[units]   # (T, M, 3) metres
    try:
        resid = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=np.float64)   # (1, P, T)
    except (KeyError, TypeError):
        resid = np.zeros(0)
    if resid.shape == (1, n_points, n_frames):
        pos[resid[0][keep, :].T < 0] = np.nan        # the C3D "invalid point" flag
    pos[~np.isfinite(pos).all(axis=2)] = np.nan
    times = np.arange(n_frames, dtype=np.float64) / rate
    try:
        first = int(c3d["header"]["points"]["first_frame"]) + 1   # ezc3d counts from 0, the C3D header from 1
    except (KeyError, TypeError, ValueError):
        first = 1
    r_s = f"{rate:.16g}"
    metadata = {"DataRate": r_s, "CameraRate": r_s, "OrigDataRate": r_s, "OrigDataStartFrame": "0",
                "OrigNumFrames": str(n_frames), "C3DFirstFrame": str(first)}
    trc = TRCData.from_arrays(times, names, pos, rate=rate, units=units, metadata=metadata)
    trc.path = path
    if rotate:
        trc = rotate_markers(trc, rotate)
    return trc


def parse_rotation(spec: str) -> list[tuple[str, float]]:
    """``"x:-90"`` or ``"x:-90,y:180"`` (axis and degrees; ``x-90``/``x=-90`` also accepted) →
    [(axis, degrees), ...]. Raises ValueError with the expected form on anything else."""
    steps = []
    for tok in str(spec).replace(";", ",").split(","):
        if not tok.strip():
            continue
        m = _STEP.match(tok)
        if m is None:
            raise ValueError(f"rotation {tok.strip()!r}: expected AXIS:DEGREES with AXIS one of x, y, z "
                             "(e.g. 'x:-90' or 'x:-90,y:180')")
        deg = float(m.group(2))
        if not math.isfinite(deg):
            raise ValueError(f"rotation {tok.strip()!r}: degrees must be finite")
        steps.append((m.group(1).lower(), deg))
    if not steps:
        raise ValueError(f"rotation {spec!r} names no step; expected AXIS:DEGREES, e.g. 'x:-90'")
    return steps


def rotation_matrix(spec: str | list[tuple[str, float]]) -> np.ndarray:
    """The 3×3 matrix R with p_opensim = R p_lab for a rotation spec (steps applied in order,
    each ``SimTK::Rotation(deg·π/180, axis)``). Multiples of 90° are exact."""
    steps = parse_rotation(spec) if isinstance(spec, str) else spec
    R = np.eye(3)
    for axis, deg in steps:
        q = deg % 360.0
        exact = {0.0: (1.0, 0.0), 90.0: (0.0, 1.0), 180.0: (-1.0, 0.0), 270.0: (0.0, -1.0)}
        c, s = exact.get(q, (math.cos(math.radians(deg)), math.sin(math.radians(deg))))
        i = "xyz".index(axis)
        j, k = (i + 1) % 3, (i + 2) % 3
        step = np.eye(3)
        step[j, j], step[j, k], step[k, j], step[k, k] = c, -s, s, c
        R = step @ R
    return R


def rotate_markers(trc: TRCData, spec: str | list[tuple[str, float]]) -> TRCData:
    """A copy of ``trc`` with every position rotated by ``spec`` (see :func:`rotation_matrix`);
    missing markers stay NaN. ``metadata['Rotation']`` records the spec."""
    R = rotation_matrix(spec)
    pos = np.einsum("ij,tmj->tmi", R, trc.positions)
    md = dict(trc.metadata)
    md["Rotation"] = spec if isinstance(spec, str) else ",".join(f"{a}:{d:g}" for a, d in spec)
    out = TRCData(times=trc.times.copy(), marker_names=list(trc.marker_names), positions=pos,
                  frame_numbers=trc.frame_numbers.copy(), rate=trc.rate, units=trc.units, metadata=md,
                  path=trc.path)
    return out
