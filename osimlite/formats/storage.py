"""Read and write OpenSim .mot/.sto tables (Storage v1, TimeSeriesTable v3, SIMM, headerless).

Numbers are returned exactly as in the file: angles are **not** converted; the
``inDegrees`` flag is reported in ``df.attrs``. See ``docs/formats.md``.
"""
from __future__ import annotations

import os
import re
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..errors import ReadError
from ..fileio import atomic_write
from .fixed import format_rows

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["read_mot", "read_sto", "write_mot", "write_sto", "StorageWarning",
           "MOTION_DESCRIPTION", "STORAGE_FORMATS"]

#: The description block OpenSim's IK tool writes into its motion (.mot) file: the
#: lines between ``inDegrees=`` and ``endheader`` (incl. the blank first and last line).
MOTION_DESCRIPTION = [
    "",
    "Units are S.I. units (second, meters, Newtons, ...)",
    "If the header above contains a line with 'inDegrees', this indicates whether rotational "
    "values are in degrees (yes) or radians (no).",
    "",
]

#: Values of ``df.attrs["format"]``.
STORAGE_FORMATS = ("storage1", "timeseries", "simm", "headerless")

# Keys the legacy Storage reader recognises in "key value" form (besides key=value lines).
_STORAGE_KEYS = {"name", "nr", "nRows", "datarows", "nc", "nColumns", "datacolumns", "version",
                 "inDegrees", "units", "#", "range", "Range", "wrap", "Wrap", "WRAP", "event",
                 "enforce_loops", "enforce_constraints", "calc_derivatives", "otherdata"}
_ROWS_KEYS = ("nRows", "nr", "datarows")
_COLS_KEYS = ("nColumns", "nc", "datacolumns", "nColums")
_ENDHEADER = re.compile(r"^[ \t]*endheader[ \t]*$")
# DataType -> column-name suffixes, as OpenSim's Storage flattens them (convertTableToStorage).
_VEC_SUFFIXES = {"double": ("",), "Vec3": ("_x", "_y", "_z"), "UnitVec3": ("_x", "_y", "_z"),
                 "SpatialVec": ("_rx", "_ry", "_rz", "_tx", "_ty", "_tz"),
                 "Quaternion": ("_1", "_2", "_3", "_4")}
_VEC_SUFFIXES.update({f"Vec{n}": tuple(f"_{k}" for k in range(1, n + 1)) for n in (2, 4, 5, 6, 7, 8, 9)})


class StorageWarning(UserWarning):
    """A .mot/.sto file was read although its header is inconsistent (see docs/formats.md)."""


from ..fileio import read_text_lines  # noqa: E402  (one reader for every text data file)


def _is_float(tok: str) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False


def _split_key(line: str) -> tuple[str, str] | None:
    """``key=value`` (key without whitespace) or ``key value`` for a known Storage key."""
    s = line.strip()
    if "=" in s:
        k, v = s.split("=", 1)
        k = k.strip()
        if k and not any(c.isspace() for c in k):
            return k, v.strip()
    parts = s.split(None, 1)
    if parts and parts[0] in _STORAGE_KEYS:
        return parts[0], parts[1].strip() if len(parts) > 1 else ""
    return None


def _int_or_none(v: str | None, key: str, path: Path, line: int | None) -> int | None:
    if v is None:
        return None
    try:
        return int(v.strip())
    except ValueError:
        raise ReadError(f"{key}={v!r} is not an integer", path=path, line=line) from None


def _bool_flag(v: str, path: Path, line: int | None) -> bool | None:
    low = v.strip().lower()
    if low in ("yes", "y", "true"):
        return True
    if low in ("no", "n", "false"):
        return False
    warnings.warn(f"{path}:{line}: inDegrees={v!r} is neither yes nor no; inDegrees set to None",
                  StorageWarning, stacklevel=3)
    return None


def read_mot(path: str | os.PathLike, labels: Sequence[str] | None = None) -> pd.DataFrame:
    """Read a .mot or .sto file into a DataFrame with columns ``time`` + the file's labels.

    Values are as in the file (no degree/radian conversion). ``df.attrs`` holds ``name``,
    ``version``, ``inDegrees`` (bool or None when the file does not say), ``nRows``,
    ``nColumns`` (as declared, or None), ``description`` (list of header lines that are
    not keys), ``metadata`` (every raw key/value of the header, strings), ``format``
    (one of :data:`STORAGE_FORMATS`), ``DataType`` and ``path``. TimeSeriesTable
    columns of a Vec type (``DataType=Vec3``: cells ``x,y,z``) are split into
    ``<label>_x``, ``<label>_y``, ``<label>_z`` (``_rx.._tz`` for SpatialVec, ``_1.._n``
    otherwise), the names OpenSim's ``Storage`` gives them.

    ``labels`` names the columns of a headerless file (default ``time``, ``column_1``, ...).
    Raises :class:`ReadError` (file, line) on malformed input.
    """
    path = Path(path)
    lines = read_text_lines(path)

    first = next((i for i, ln in enumerate(lines) if ln.strip()), None)
    if first is None:
        raise ReadError("file is empty; expected a Storage header ending in 'endheader', or rows of numbers",
                        path=path, line=1)
    end = next((i for i, ln in enumerate(lines) if _ENDHEADER.match(ln)), None)
    if end is None:
        if all(_is_float(t) for t in lines[first].split()):
            return _headerless(path, lines, first, labels)
        raise ReadError("missing 'endheader': the file has a header (it does not start with a row "
                        "of numbers) but no line 'endheader' ends it", path=path)

    # ---------------------------------------------------------------- header
    metadata: dict[str, str] = {}
    key_lines: dict[str, int] = {}
    other: list[tuple[int, str]] = []
    for i in range(end):
        kv = _split_key(lines[i])
        if kv is None:
            other.append((i, lines[i]))
            continue
        k, v = kv
        metadata[k] = v
        key_lines[k] = i + 1
    version = _int_or_none(metadata.get("version"), "version", path, key_lines.get("version"))
    data_type = metadata.get("DataType")
    if version is not None and version >= 2 or data_type is not None:
        fmt = "timeseries"
    elif version is not None and version >= 1:
        fmt = "storage1"
    else:
        fmt = "simm"

    # name: the first non-empty line if it is not a key (Storage's rule); the other
    # non-key lines after it (blank ones included) are the description, in order.
    name: str | None = None
    if end > first and _split_key(lines[first]) is None:
        name = lines[first].strip()
    description = [ln for i, ln in other if i > first]
    if "name" in metadata:
        name = metadata["name"]

    in_degrees: bool | None = None
    if "inDegrees" in metadata:
        in_degrees = _bool_flag(metadata["inDegrees"], path, key_lines["inDegrees"])
    elif fmt == "simm":
        stated = [ln.strip() for _, ln in other]
        if "Angles are in degrees." in stated:
            in_degrees = True
        elif "Angles are in radians." in stated:
            in_degrees = False
        elif path.suffix.lower() == ".mot":
            in_degrees = True   # OpenSim: a .mot without version is a SIMM motion, in degrees

    rows_key = next((k for k in _ROWS_KEYS if k in metadata), None)
    cols_key = next((k for k in _COLS_KEYS if k in metadata), None)
    n_rows = _int_or_none(metadata.get(rows_key) if rows_key else None, rows_key or "", path,
                          key_lines.get(rows_key or ""))
    n_cols = _int_or_none(metadata.get(cols_key) if cols_key else None, cols_key or "", path,
                          key_lines.get(cols_key or ""))
    if cols_key == "nColums":
        warnings.warn(f"{path}:{key_lines['nColums']}: header key 'nColums' (sic) taken as nColumns",
                      StorageWarning, stacklevel=2)

    # ---------------------------------------------------------------- labels
    li = end + 1
    while li < len(lines) and not lines[li].strip():
        li += 1
    if li >= len(lines):
        raise ReadError("no column labels after 'endheader'", path=path, line=end + 1)
    label_line = lines[li]
    tab = "\t" in label_line.strip()
    names = [t.strip() for t in label_line.split("\t")] if tab else label_line.split()
    while names and not names[-1]:
        names.pop()
    if any(not n for n in names):
        raise ReadError("empty column label", path=path, line=li + 1)
    if not names or names[0].lower() != "time":
        raise ReadError(f"the first column label must be 'time', found {names[:1]}", path=path, line=li + 1)
    names[0] = "time"
    dups = sorted({n for n in names if names.count(n) > 1})
    if dups:
        warnings.warn(f"{path}:{li + 1}: duplicate column labels kept as in the file (OpenSim's Storage "
                      f"keeps them too): {', '.join(dups)}", StorageWarning, stacklevel=2)
    if n_cols is not None and n_cols != len(names):
        warnings.warn(f"{path}:{key_lines[cols_key]}: {cols_key}={n_cols} but the label line has "
                      f"{len(names)} labels; using the labels", StorageWarning, stacklevel=2)

    # ---------------------------------------------------------------- data
    suffixes = _VEC_SUFFIXES.get(data_type or "double")
    if suffixes is None:
        raise ReadError(f"DataType={data_type!r} is not supported (supported: {', '.join(_VEC_SUFFIXES)})",
                        path=path, line=key_lines.get("DataType"))
    width = len(suffixes)
    values, first_row = _read_rows(path, lines, li + 1, len(names), tab, width,
                                   stop_at_blank=(fmt == "timeseries"))
    if n_rows is not None and n_rows != values.shape[0]:
        warnings.warn(f"{path}:{key_lines[rows_key]}: {rows_key}={n_rows} but the file has "
                      f"{values.shape[0]} data rows; read them all", StorageWarning, stacklevel=2)
    if width > 1:
        columns = ["time"] + [n + sfx for n in names[1:] for sfx in suffixes]
    else:
        columns = names
    import pandas as pd  # imported on use: 0.2-0.3 s that an IK or validate run need not pay
    df = pd.DataFrame(values, columns=columns)
    df.attrs.update(name=name, version=version, inDegrees=in_degrees, nRows=n_rows, nColumns=n_cols,
                    description=description, metadata=metadata, format=fmt,
                    DataType=data_type or "double", path=str(path))
    return df


read_sto = read_mot


def _headerless(path: Path, lines: list[str], first: int, labels: Sequence[str] | None) -> pd.DataFrame:
    ncol = len(lines[first].split())
    if labels is None:
        names = ["time"] + [f"column_{k}" for k in range(1, ncol)]
    else:
        names = list(labels)
        if len(names) != ncol:
            raise ReadError(f"{len(names)} labels given for a headerless file with {ncol} columns",
                            path=path, line=first + 1)
    values, _ = _read_rows(path, lines, first, ncol, False, 1, stop_at_blank=False)
    import pandas as pd
    df = pd.DataFrame(values, columns=names)
    df.attrs.update(name=None, version=None, inDegrees=None, nRows=None, nColumns=None, description=[],
                    metadata={}, format="headerless", DataType="double", path=str(path))
    return df


def _read_rows(path: Path, lines: list[str], start: int, n_labels: int, tab: bool, width: int,
               stop_at_blank: bool) -> tuple[np.ndarray, int]:
    """Parse data rows from ``start``; returns (values, first data line index)."""
    i = start
    while i < len(lines) and not lines[i].strip():
        i += 1
    first = i
    rows: list[tuple[int, str]] = []
    for j in range(first, len(lines)):
        ln = lines[j]
        if not ln.strip():
            if stop_at_blank:
                rest = next((k for k in range(j, len(lines)) if lines[k].strip()), None)
                if rest is not None:
                    warnings.warn(f"{path}:{j + 1}: blank line inside the data; rows from line {rest + 1} "
                                  "on are ignored (OpenSim's TimeSeriesTable stops here too)",
                                  StorageWarning, stacklevel=3)
                break
            continue
        rows.append((j, ln))
    n_fields = 1 + (n_labels - 1) * width
    tokens: list[str] = []
    for j, ln in rows:
        if tab and "\t" in ln:
            row = [t.strip() for t in ln.split("\t")]
            while len(row) > n_labels and not row[-1]:
                row.pop()
        else:
            row = ln.split()
        if len(row) != n_labels:
            raise ReadError(f"expected {n_labels} fields (one per column label), got {len(row)} in this row",
                            path=path, line=j + 1)
        if width > 1:
            cells = row[1:]
            row = [row[0]]
            for c in cells:
                parts = c.strip().removeprefix("~").strip("[]").split(",")
                if len(parts) != width:
                    raise ReadError(f"expected {width} comma-separated components per cell, got {c!r}",
                                    path=path, line=j + 1)
                row.extend(parts)
        tokens.extend(row)
    try:
        flat = np.fromiter(map(float, tokens), dtype=np.float64, count=len(tokens))
    except ValueError:
        for k, tok in enumerate(tokens):
            if not _is_float(tok):
                j = rows[k // n_fields][0]
                m = re.match(r"\s*[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", tok)
                theirs = f"OpenSim 4.6 reads {float(m.group(0)):.10g}" if m else "OpenSim 4.6 reads NaN"
                raise ReadError(f"field {k % n_fields + 1} is not a number: {tok[:40]!r} ({theirs}); expected a number",
                                path=path, line=j + 1) from None
        raise  # pragma: no cover
    return flat.reshape(len(rows), n_fields), first


# ====================================================================== writing
def _table(table) -> tuple[list[str], np.ndarray]:
    """(labels, values) of a DataFrame (``time`` first column or index) or of a
    ``(labels, values)`` pair (``values`` (n_rows, len(labels)), ``time`` first)."""
    if isinstance(table, tuple):
        labels, values = [str(c) for c in table[0]], np.asarray(table[1], dtype=np.float64)
        if values.ndim != 2 or values.shape[1] != len(labels):
            raise ValueError(f"expected values of shape (rows, {len(labels)}), got {values.shape}")
        if not labels or labels[0] != "time":
            raise ValueError(f"the first column must be 'time', got {labels[:1]!r}")
    elif "time" in table.columns:
        labels = [str(c) for c in table.columns]
        if labels[0] != "time":
            raise ValueError(f"the first column must be 'time', got {labels[0]!r}")
        values = table.to_numpy(dtype=np.float64)
    elif table.index.name == "time":
        labels = ["time"] + [str(c) for c in table.columns]
        values = np.column_stack([table.index.to_numpy(dtype=np.float64), table.to_numpy(dtype=np.float64)])
    else:
        raise ValueError("the DataFrame needs a 'time' column (first) or an index named 'time'")
    for lab in labels:
        if not lab or any(c.isspace() for c in lab):
            raise ValueError(f"column label {lab!r} cannot be written: Storage files split labels "
                             "on whitespace")
    return labels, values


def write_mot(path: str | os.PathLike, df, in_degrees: bool = True,
              name: str = "Coordinates", description: str | Sequence[str] | None = None,
              protect: tuple = ()) -> None:
    """Write ``df`` as an OpenSim Storage v1 file, byte-for-byte like OpenSim 4.6.

    Layout: ``name``, ``version=1``, ``nRows=``, ``nColumns=`` (incl. time),
    ``inDegrees=yes|no``, the description lines, ``endheader``, the tab-joined labels,
    then rows of ``'%16.8f'`` numbers joined by tabs, ``\\n`` newlines.

    ``description``: None -> OpenSim's motion-file block :data:`MOTION_DESCRIPTION`;
    ``""`` or ``[]`` -> no lines (as in ``*_ik_marker_errors.sto``); a list of lines,
    or a string (a final newline is added if missing). Values are written as given:
    convert radians to degrees before calling; ``in_degrees`` only sets the flag.
    ``df`` must have ``time`` as its first column (or an index named ``time``); it may also be
    a ``(labels, values)`` pair (``time`` first), which needs no pandas.
    """
    labels, values = _table(df)
    if description is None:
        desc = "\n".join(MOTION_DESCRIPTION) + "\n"
    elif isinstance(description, str):
        desc = description if not description or description.endswith("\n") else description + "\n"
    else:
        desc = "".join(f"{ln}\n" for ln in description)
    name = str(name)
    if not name.strip() or "\n" in name or "\r" in name:
        raise ValueError(f"name {name!r} must be one non-empty line")
    head = (f"{name}\nversion=1\nnRows={values.shape[0]}\nnColumns={len(labels)}\n"
            f"inDegrees={'yes' if in_degrees else 'no'}\n{desc}endheader\n" + "\t".join(labels) + "\n")
    body = format_rows(values)   # '%16.8f' fields, tab-joined rows, in one vectorised pass (formats/fixed.py)
    source = None if isinstance(df, tuple) else df.attrs.get("path")
    with atomic_write(path, mode="wb", protect=(*protect, source)) as fh:
        fh.write(head.encode("utf-8") + body)


def write_sto(path: str | os.PathLike, df, name: str, in_degrees: bool = False,
              description: str | Sequence[str] | None = "", protect: tuple = ()) -> None:
    """:func:`write_mot` with .sto defaults: radians flag and no description lines, e.g.
    ``write_sto(p, errors, "Model Marker Errors from IK")`` gives OpenSim's marker-error file."""
    write_mot(path, df, in_degrees=in_degrees, name=name, description=description, protect=protect)
