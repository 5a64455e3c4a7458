"""Rules for trials (.trc), motions (.mot/.sto) and a trial checked against a model.

Standalone checks read the file with :func:`osimlite.formats.trc.read_trc` (collecting its
warnings); content checks (gaps, never-observed markers, empty frames) run on the markers
and frames that matter: the IK markers and time range when a setup is known, else every
marker and frame.
"""
from __future__ import annotations

import re
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ReadError
from ..formats.checks import endheader_line as _endheader_line
from ..formats.checks import extent, never_observed, time_issues, units_issues
from ..formats.checks import motion_row_line as _motion_row_line
from ..formats.trc import HEADER_KEYS, TRC_UNITS, TRCWarning
from .findings import Reporter
from .xmldoc import read_bytes, size_ok

GAP_THRESHOLD = 0.10
"""Warn (OSL805) when a marker is missing in more than this fraction of the frames used."""


@dataclass
class TrialResult:
    """What the session keeps about a checked trial or motion."""
    file: str
    path: Path
    kind: str                          # "trc" or "motion"
    trc: Any = None                    # TRCData (positions in metres)
    factor: float | None = None        # metres per file unit actually used to read the data
    units: str | None = None
    data_line: int | None = None       # 1-based line of the first data row
    table: Any = None                  # DataFrame of a motion
    names_line: int = 4
    paired: bool = False
    extra: dict = field(default_factory=dict)


# ====================================================================== header
def _header(text: str) -> tuple[list[str], int | None]:
    lines = text.split("\n")[:10_000]
    lines = [ln[:-1] if ln.endswith("\r") else ln for ln in lines]
    i = 5
    while i < len(lines) and not lines[i].strip():
        i += 1
    return lines, (i + 1 if i < len(lines) else None)


def _fields(line: str) -> list[str]:
    if "\t" in line:
        return [t.strip() for t in line.split("\t") if t.strip()]
    return line.split()


def _check_units_header(lines: list[str], res: TrialResult, rep: Reporter) -> str | None:
    """OSL752 on line 3; returns a replacement unit to read the data with when the declared one is invalid."""
    if len(lines) < 3:
        return None
    keys, values = _fields(lines[1]), _fields(lines[2])
    if tuple(keys) != HEADER_KEYS or len(values) != len(HEADER_KEYS):
        return None
    u = values[HEADER_KEYS.index("Units")]
    res.units = u
    if u in TRC_UNITS:
        return None
    low: dict[str, str] = {}
    for k in TRC_UNITS:
        low.setdefault(k.lower(), k)
    fix = low.get(u.lower()) or low.get(u.lower().rstrip("s")) or {"meter": "m", "metre": "m", "metres": "m",
                                                                    "millimetre": "mm", "millimetres": "mm"}.get(
        u.lower())
    hint = f" (the list is case-sensitive: write {fix!r})" if fix else ""
    rep.add("OSL752", f"Units {u!r} is not accepted by OpenSim; expected one of {', '.join(TRC_UNITS)}{hint}",
            res.file, 3, "Units")
    res.extra["unit_known"] = fix is not None
    return fix or "m"


def _scan_rows(lines: list[str], data_line: int | None) -> tuple[list[tuple[int, int, int]], list[int]]:
    """Every data row with the wrong number of fields, as (line, fields found, fields expected),
    and the lines of rows ending in more than one tab; ``lines`` the file's lines, ``data_line``
    the 1-based line of the first data row (rows run to the first blank line, as the reader's)."""
    if data_line is None or len(lines) < 4:
        return [], []
    names = _fields(lines[3])[2:]
    n = 2 + 3 * len(names)
    bad, tabs = [], []
    for k in range(data_line - 1, len(lines)):
        ln = lines[k].rstrip("\r")
        if not ln.strip():
            break
        row = ln.split("\t") if "\t" in ln else ln.split()
        if len(row) > n and not any(t.strip() for t in row[n:]):
            if len(row) > n + 1:
                tabs.append(k + 1)
            row = row[:n]
        if len(row) != n:
            bad.append((k + 1, len(row), n))
    return bad, tabs


_MAX_ROWS_LISTED = 20


def _report_bad_rows(bad, res: TrialResult, rep: Reporter) -> None:
    """OSL801 for each data row with the wrong number of fields (every one, up to 20, then a count)."""
    for line, got, n in bad[:_MAX_ROWS_LISTED]:
        rep.add("OSL801", f"expected 2+3*{(n - 2) // 3} = {n} fields (Frame#, Time and X Y Z of each marker), got "
                f"{got} in this row", res.file, line)
    if len(bad) > _MAX_ROWS_LISTED:
        rep.add("OSL801", f"{len(bad) - _MAX_ROWS_LISTED} more row(s) with the wrong number of fields (lines "
                f"{bad[_MAX_ROWS_LISTED][0]}..{bad[-1][0]})", res.file, bad[_MAX_ROWS_LISTED][0])


def _read_with_units(path: Path, raw: bytes, unit: str | None, drop: set | None = None):
    """read_trc on a copy of ``raw`` whose line-3 Units value is replaced by ``unit`` (if given) and
    without the 1-based lines ``drop`` (rows the checks go on without)."""
    from ..formats.trc import read_trc
    text = raw.decode("utf-8", errors="replace")
    lines = text.split("\n")
    if unit is not None:
        vals = lines[2].rstrip("\r").split("\t")
        k = [i for i, v in enumerate(vals) if v.strip()]
        idx = HEADER_KEYS.index("Units")
        if len(k) > idx:
            vals[k[idx]] = unit
        lines[2] = "\t".join(vals)
    if drop:
        lines = [ln for i, ln in enumerate(lines, 1) if i not in drop]
    folder = tempfile.mkdtemp(prefix="osimlite-validate-")
    tmp = Path(folder) / path.name          # the same name: the reader's warnings map back to the file
    try:
        tmp.write_text("\n".join(lines), encoding="utf-8")
        trc = read_trc(tmp)
    finally:
        for f in (tmp, Path(folder)):
            try:
                f.unlink() if f.is_file() else f.rmdir()
            except OSError:
                pass
    trc.path = path
    return trc


_WARN_RE = re.compile(r"^(?P<path>.*?)(?::(?P<line>\d+))?: (?P<msg>.*)$", re.S)


def _warning_finding(w, res: TrialResult, rep: Reporter) -> None:
    text = str(w.message)
    line = None
    m = _WARN_RE.match(text)
    if m and m.group("path").endswith(res.path.name):
        text = m.group("msg")
        line = int(m.group("line")) if m.group("line") else None
    rule, sev = _warning_rule(text, res.kind)
    if line is None and "more than one tab" in text and res.extra.get("tab_lines"):
        tl = res.extra["tab_lines"]
        line = tl[0]                           # the row-count errors name their line (issue 23)
        text += f" (first at line {tl[0]}" + (f", last at line {tl[-1]})" if len(tl) > 1 else ")")
    if rule == "OSL802" and sev == "error" and "data row(s) are space-separated" in text:
        text += " (OpenSim 4.6 rejects such rows: 'Unexpected number of columns'; expected tab-separated fields)"
    elif rule == "OSL802" and sev == "error" and "more than one tab" in text:
        text += " (OpenSim 4.6 rejects such rows: 'Unexpected number of columns'; expected at most one trailing tab)"
    rep.add(rule, text, res.file, line, severity=sev)


def _warning_rule(text: str, kind: str) -> tuple[str, str]:
    """(rule, severity) of a reader warning, by what happens downstream (see docs/validate.md)."""
    if "byte-order mark" in text:
        return "OSL813", "error"                 # OpenSim's TRCFileAdapter rejects line 1
    if "not valid UTF-8" in text:
        return "OSL813", "warning"               # runs, but non-ASCII names do not match
    if "is not a number" in text or "is infinite" in text or "is out of range" in text:
        return "OSL812", "error"                 # OpenSim reads another number than osimlite (or inf)
    if "space-separated" in text and kind == "trc":
        return "OSL802", "error"
    if "more than one tab" in text:
        return "OSL802", "error"
    if "Frame#" in text:
        return "OSL802", "info"                  # neither OpenSim nor osimlite uses Frame#
    if "'nColums' (sic)" in text:
        return "OSL802", "info"                  # OpenSim 3.x wrote this key itself; both read it
    return "OSL802", "warning"                   # NumFrames/nRows disagree, blank line inside the data, ...


def _read_error_rule(msg: str) -> str:
    """The rule of a reader's ReadError message."""
    if "duplicate marker names" in msg:
        return "OSL301"
    if msg.startswith("Units"):
        return "OSL752"
    if "there are no data rows" in msg:
        return "OSL811"
    if "is not a number" in msg:
        return "OSL812"
    if "-encoded text" in msg or "NUL bytes" in msg:
        return "OSL813"
    return "OSL801"


def check_trc(path: Path, file: str, rep: Reporter) -> TrialResult:
    """Format, units and time checks of a .trc file."""
    from ..formats.trc import read_trc
    res = TrialResult(file, path, "trc")
    if not size_ok(path, file, rep):
        return res
    raw = read_bytes(path, file, rep)
    if raw is None:
        return res
    text = raw[:1_000_000].decode("utf-8", errors="replace").lstrip("\ufeff")
    lines, res.data_line = _header(text)
    replace_unit = _check_units_header(lines, res, rep)
    all_lines = text.split("\n")
    bad_rows, tab_lines = _scan_rows(all_lines, res.data_line)
    res.extra["tab_lines"] = tab_lines
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            trc = _read_with_units(path, raw, replace_unit) if replace_unit else read_trc(path)
        except ReadError as exc:
            msg = exc.reason
            if not bad_rows or "fields, got" not in msg:
                rep.add(_read_error_rule(msg), f"{msg} (the trial cannot be read; data checks skipped)", file,
                        exc.line)
                return res
            # every row with the wrong number of fields, then the other checks without those rows
            _report_bad_rows(bad_rows, res, rep)
            drop = {ln for ln, _, _ in bad_rows}
            try:
                trc = _read_with_units(path, raw, replace_unit, drop)
            except ReadError as exc2:
                rep.add(_read_error_rule(exc2.reason), f"{exc2.reason} (data checks skipped)", file, exc2.line)
                return res
            first = res.data_line
            res.extra["row_lines"] = [k for k in range(first, first + trc.n_frames + len(drop)) if k not in drop]
        except Exception as exc:  # the reader should not raise anything else
            rep.add("OSL801", f"cannot read the trial: {type(exc).__name__}: {exc}", file)
            return res
    for w in caught:
        if issubclass(w.category, TRCWarning):
            if res.extra.get("row_lines") and "NumFrames is" in str(w.message):
                continue                    # the rows left out above, not the file's count
            _warning_finding(w, res, rep)
    res.trc = trc
    res.factor = TRC_UNITS.get(trc.units, 1.0)
    if replace_unit is None:
        res.units = trc.units
    with rep.guard(file, "trc_time"):
        _check_time(trc.times, res, rep)
    with rep.guard(file, "trc_units"):
        if replace_unit is None or res.extra.get("unit_known"):
            check_units_magnitude(res, rep)
    return res


def check_c3d(path: Path, file: str, rep: Reporter) -> TrialResult:
    """A .c3d trial, read as OpenSim's C3DFileAdapter reads it (``formats/c3d.py``), then the
    time checks; its markers are checked against models and setups like a .trc's."""
    from ..formats.c3d import read_c3d
    res = TrialResult(file, path, "trc", names_line=None)
    if not size_ok(path, file, rep):
        return res
    try:
        trc = read_c3d(path)
    except ReadError as exc:   # a missing optional reader (ezc3d) is a warning, not the file's fault
        missing = "ezc3d package, which is not installed" in exc.reason
        rep.add("OSL801", f"{exc.reason} (the trial cannot be read; data checks skipped)", file,
                severity="warning" if missing else None)
        return res
    res.trc, res.factor, res.units = trc, TRC_UNITS[trc.units], trc.units
    with rep.guard(file, "c3d_time"):
        _check_time(trc.times, res, rep)
    return res


def _check_time(times: np.ndarray, res: TrialResult, rep: Reporter) -> None:
    """OSL803 through the tools' own check (:func:`osimlite.formats.checks.time_issues`)."""
    if res.extra.get("row_lines"):
        rl = res.extra["row_lines"]
        row_line = lambda r: rl[r] if r < len(rl) else None  # noqa: E731
    elif res.data_line is not None and res.kind == "trc":
        row_line = lambda r: res.data_line + r  # noqa: E731
    elif res.kind == "motion":
        row_line = lambda r: _motion_row_line(res.path, r)  # noqa: E731
    else:
        row_line = None
    _add_issues(time_issues(times, row_line), res, rep)


def _add_issues(issues, res: TrialResult, rep: Reporter) -> None:
    for i in issues:
        rep.add(i.rule, i.message, res.file, i.line, i.element, severity=i.severity)


def check_units_magnitude(res: TrialResult, rep: Reporter) -> None:
    """OSL751: the declared Units against the size of the numbers in the file (the tools' own
    check, :func:`osimlite.formats.checks.units_issues`)."""
    trc = res.trc
    if trc.units in TRC_UNITS:
        _add_issues(units_issues(trc.positions, trc.units, TRC_UNITS[trc.units]), res, rep)


_extent = extent


# ====================================================================== content
def check_content(res: TrialResult, rep: Reporter, names: list[str] | None = None, rows: np.ndarray | None = None,
                  context: str = "", in_ik: bool = False, file: str | None = None) -> None:
    """OSL804 never observed, OSL805 gaps, OSL806 empty frames over ``names`` x ``rows``."""
    trc = res.trc
    if trc is None or trc.n_frames == 0:
        return
    idx = list(range(trc.n_markers)) if names is None else [trc.marker_names.index(n) for n in names]
    if not idx:
        return
    rows = np.arange(trc.n_frames) if rows is None else np.asarray(rows)
    if rows.size == 0:
        return
    miss = np.isnan(trc.positions[np.ix_(rows, idx)][..., 0])          # (R, M)
    times = trc.times[rows]
    n = rows.size
    where = f" {context}" if context else ""
    for k, j in enumerate(idx):
        name = trc.marker_names[j]
        col = miss[:, k]
        cnt = int(col.sum())
        if cnt == n:       # the tools' own check and message (formats/checks.py)
            _add_issues(never_observed(trc.positions[np.ix_(rows, [j])], [name], context, res.names_line), res, rep)
        elif cnt > GAP_THRESHOLD * n:
            run, start = _longest_run(col)
            rep.add("OSL805", f"marker {name!r} is missing in {100 * cnt / n:.1f} % of the frames{where} ({cnt} of "
                    f"{n}; longest gap {run} frames from t = {times[start]:.4g} s); expected at most "
                    f"{100 * GAP_THRESHOLD:.0f} %", res.file, res.names_line, name)
    empty = np.flatnonzero(miss.all(axis=1))
    if empty.size:
        r0 = int(rows[empty[0]])
        line = res.data_line + r0 if res.data_line is not None else None
        msg = (f"{empty.size} frame(s){where} have no data for any of the {len(idx)} markers (first at t = "
               f"{trc.times[r0]:.6g} s)")
        if in_ik:
            rep.add("OSL806", msg + "; OpenSim's IK aborts the whole run on such a frame", res.file, line,
                    severity="error")
        else:
            rep.add("OSL806", msg + "; IK over these frames would abort", res.file, line, severity="warning")


def _longest_run(col: np.ndarray) -> tuple[int, int]:
    """(length, start index) of the longest run of True in ``col``."""
    if not col.any():
        return 0, 0
    d = np.diff(np.concatenate(([0], col.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    k = int(np.argmax(ends - starts))
    return int(ends[k] - starts[k]), int(starts[k])


def nearest_row(times: np.ndarray, t: float) -> int:
    """OpenSim's row choice: the nearest time, exact ties to the later row."""
    i = int(np.searchsorted(times, t))
    if i <= 0:
        return 0
    if i >= len(times):
        return len(times) - 1
    return i if (times[i] - t) <= (t - times[i - 1]) else i - 1


def ik_rows(times: np.ndarray, t0: float, t1: float) -> np.ndarray | None:
    """Rows IK solves for time_range (t0, t1), or None when the range misses the data."""
    if times.size == 0:
        return None
    start, end = max(t0, float(times[0])), min(t1, float(times[-1]))
    if end < start:
        return None
    return np.arange(nearest_row(times, start), nearest_row(times, end) + 1)


# ====================================================================== motions
def check_motion(path: Path, file: str, rep: Reporter) -> TrialResult:
    """Read a .mot/.sto file, report read errors, header warnings and the time column."""
    from ..formats.storage import StorageWarning, read_mot
    res = TrialResult(file, path, "motion")
    if not size_ok(path, file, rep):
        return res
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            df = read_mot(path)
        except ReadError as exc:
            rep.add(_read_error_rule(exc.reason), f"{exc.reason} (the motion cannot be read)", file, exc.line)
            return res
        except Exception as exc:
            rep.add("OSL801", f"cannot read the motion: {type(exc).__name__}: {exc}", file)
            return res
    for w in caught:
        if issubclass(w.category, StorageWarning):
            _warning_finding(w, res, rep)
    res.table = df
    if df.attrs.get("inDegrees") is None and path.suffix.lower() == ".mot" and df.attrs.get("format") != "headerless":
        line = _endheader_line(path)
        rep.add("OSL814", "the header has no inDegrees line, so whether rotations are in degrees or radians is "
                "ambiguous: OpenSim 4.6's Storage takes them as radians (isInDegrees false), while osimlite reports "
                "inDegrees=None; expected inDegrees=yes or inDegrees=no before endheader", file, line, "inDegrees")
    if len(df) == 0:
        rep.add("OSL811", "the motion has a header and column labels but no data rows; expected at least one row",
                file, None)
    with rep.guard(file, "motion_values"):
        vals = df.to_numpy(dtype=float)
        inf_rows = np.flatnonzero(np.isinf(vals).any(axis=1)) if vals.size else []
        if len(inf_rows):
            r = int(inf_rows[0])
            col = df.columns[int(np.flatnonzero(np.isinf(vals[r]))[0])]
            rep.add("OSL812", f"column {col!r} is infinite in row {r + 1} ({len(inf_rows)} such row(s)); expected "
                    "finite numbers (IK cannot track an infinite coordinate)", file, _motion_row_line(path, r), col)
    if "time" in df.columns and len(df) > 1:
        with rep.guard(file, "motion_time"):
            _check_time(df.iloc[:, 0].to_numpy(dtype=float), res, rep)     # a label may repeat "time"
    return res


# ====================================================================== trial vs model
def check_pair(model_res, trial: TrialResult, rep: Reporter, setup=None) -> None:
    """A trial against a model (and, if given, the IK setup that pairs them)."""
    trc = trial.trc
    if trc is None:
        return
    model = model_res.model
    if model is not None:
        model_markers = list(model.marker_names)
    elif model_res.mx is not None:
        model_markers = [m.name for m in model_res.mx.markers]
    else:
        return
    trial.paired = True
    mset = set(model_markers)
    tnames = list(trc.marker_names)
    tset = set(tnames)
    applied = [t for t in setup.marker_tasks if t.apply] if setup is not None else []
    if applied:
        aset = {t.name for t in applied}
        in_use = [n for n in tnames if n in aset and n in mset]
        for t in applied:
            if t.name in mset and t.name not in tset:
                rep.add("OSL807", f"marker task {t.name!r} is applied but the trial {trial.file} has no column "
                        f"{t.name!r}; expected a TRC marker of that name (OpenSim silently ignores the task)",
                        setup.file, t.line, f"/InverseKinematicsTool/IKTaskSet/{t.name}")
    else:
        in_use = [n for n in tnames if n in mset]
        if setup is None:
            absent = [n for n in model_markers if n not in tset]
            if absent:
                rep.add("OSL810", f"{len(absent)} model marker(s) have no column in the trial: {', '.join(absent)}",
                        trial.file, trial.names_line)
    extra = [n for n in tnames if n not in mset]
    if extra:
        rep.add("OSL808", f"{len(extra)} trial marker(s) match no marker of model {model_res.file}: "
                f"{', '.join(extra)}", trial.file, trial.names_line)
    if not in_use:
        where = setup.file if setup is not None else trial.file
        line = setup.lines.get("marker_file") if setup is not None else trial.names_line
        rep.add("OSL809", f"none of the {len(tnames)} trial markers is a {'applied task marker of the ' if applied else ''}"
                f"model {model_res.file} marker; expected matching names (OpenSim aborts: 'Marker data does not "
                "correspond to any model markers')", where, line)
        return
    rows, context = None, ""
    if setup is not None:
        t0, t1 = setup.effective_time_range
        rows = ik_rows(trc.times, t0, t1)
        if rows is None:
            return
        context = f"of the IK time range {trc.times[rows[0]]:.6g}-{trc.times[rows[-1]]:.6g} s"
    check_content(trial, rep, in_use, rows, context, in_ik=setup is not None)
    if model is not None:
        with rep.guard(trial.file, "scale_vs_model"):
            _check_scale(model, trial, in_use, rows, rep, model_res.file)


def _check_scale(model, trial: TrialResult, names: list[str], rows, rep: Reporter, model_file: str) -> None:
    """OSL755: the trial's marker cloud against the model's at its default pose."""
    if len(names) < 3:
        return
    trc = trial.trc
    P = np.asarray(model.marker_positions(model.default_coordinates()))
    mi = [model.marker_index(n) for n in names]
    Pm = P[mi]
    model_ext = float(np.linalg.norm(Pm.max(axis=0) - Pm.min(axis=0)))
    ti = [trc.marker_names.index(n) for n in names]
    trial_ext = _extent(trc.positions[:, ti, :], rows)
    if trial_ext is None or not model_ext > 0 or not trial_ext > 0:
        return
    r = trial_ext / model_ext
    if r > 5 or r < 0.2:
        guess = " (data probably in mm)" if r > 100 else " (data probably in m)" if r < 0.01 else ""
        rep.add("OSL755", f"the trial's markers span {trial_ext:.4g} m (read with Units={trc.units!r}) but the same "
                f"markers on model {model_file} span {model_ext:.3g} m at its default pose (ratio {r:.3g}); expected "
                f"similar sizes{guess}", trial.file, 3, "Units")
