"""Read and write .trc marker files (OpenSim ``TRCFileAdapter`` layout).

Positions are held in **metres** in memory whatever the file's ``Units``; times in
seconds. See ``docs/formats.md`` for what is accepted beyond OpenSim 4.6 and what is
rejected.
"""
from __future__ import annotations

import math
import os
import re
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from ..errors import ReadError
from ..fileio import atomic_write

__all__ = ["TRCData", "TRCWarning", "read_trc", "write_trc", "TRC_UNITS", "HEADER_KEYS"]

#: The 8 keys of line 2, in the order OpenSim requires.
HEADER_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units",
               "OrigDataRate", "OrigDataStartFrame", "OrigNumFrames")

#: Unit strings OpenSim 4.6 accepts (case-sensitive) -> factor to metres.
TRC_UNITS: dict[str, float] = {
    "mm": 0.001, "millimeters": 0.001, "MM": 0.001, "MILLIMETERS": 0.001,
    "cm": 0.01, "centimeters": 0.01, "CM": 0.01, "CENTIMETERS": 0.01,
    "m": 1.0, "meters": 1.0, "M": 1.0, "METERS": 1.0,
}


class TRCWarning(UserWarning):
    """A .trc file was read although it deviates from OpenSim's layout (see docs/formats.md)."""


@dataclass
class TRCData:
    """Marker trajectories.

    Attributes
    ----------
    times: (T,) seconds
    marker_names: M names, file order
    positions: (T, M, 3) metres; a missing marker is a whole-NaN Vec3
    frame_numbers: (T,) int, the file's ``Frame#`` column
    rate: DataRate (Hz, informational; times need not be uniform)
    units: the unit string of the file (or the one to write), e.g. ``"mm"``
    metadata: the 8 header keys (strings, as in the file) plus ``header`` (line 1)
    path: the file this was read from, if any
    """

    times: np.ndarray
    marker_names: list[str]
    positions: np.ndarray
    frame_numbers: np.ndarray
    rate: float
    units: str = "mm"
    metadata: dict[str, str] = field(default_factory=dict)
    path: Path | None = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_arrays(cls, times: Sequence[float] | np.ndarray, marker_names: Sequence[str],
                    positions: np.ndarray, *, rate: float | None = None, units: str = "mm",
                    frame_numbers: Sequence[int] | np.ndarray | None = None,
                    metadata: Mapping[str, str] | None = None) -> "TRCData":
        """Build from arrays. ``positions`` (T, M, 3) in **metres**; ``units`` is what
        :func:`write_trc` will write. ``rate`` defaults to (T-1)/(t_last-t_first)
        (NaN for fewer than two frames or zero duration); frame numbers default to 1..T.
        Any NaN component makes the whole Vec3 NaN. Raises ValueError on bad shapes,
        duplicate or unwritable names, or unknown units."""
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        names = [str(n) for n in marker_names]
        pos = np.array(positions, dtype=np.float64, copy=True)
        if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[0] != t.size or pos.shape[1] != len(names):
            raise ValueError(f"positions must have shape (T, M, 3) = ({t.size}, {len(names)}, 3), "
                             f"got {pos.shape}")
        _check_names(names)
        if units not in TRC_UNITS:
            raise ValueError(f"units {units!r} is not one of {', '.join(TRC_UNITS)}")
        pos[np.isnan(pos).any(axis=2)] = np.nan
        if frame_numbers is None:
            fn = np.arange(1, t.size + 1, dtype=np.int64)
        else:
            fn = np.asarray(frame_numbers, dtype=np.int64).reshape(-1)
            if fn.size != t.size:
                raise ValueError(f"frame_numbers has {fn.size} entries, times has {t.size}")
        if rate is None:
            span = float(t[-1] - t[0]) if t.size >= 2 else 0.0
            rate = (t.size - 1) / span if span > 0 else math.nan
        return cls(times=t, marker_names=names, positions=pos, frame_numbers=fn,
                   rate=float(rate), units=units, metadata=dict(metadata or {}), path=None)

    # ------------------------------------------------------------------ queries
    @property
    def n_frames(self) -> int:
        """Number of frames (rows), T."""
        return int(self.times.shape[0])

    @property
    def n_markers(self) -> int:
        """Number of markers, M."""
        return len(self.marker_names)

    def marker_index(self, name: str) -> int:
        """Column index of marker ``name``; KeyError if the file has no such marker."""
        try:
            return self.marker_names.index(name)
        except ValueError:
            raise KeyError(f"no marker {name!r} (markers: {', '.join(self.marker_names)})") from None

    def select(self, names: Iterable[str]) -> "TRCData":
        """A copy with only the markers ``names``, in that order (KeyError if one is absent)."""
        names = list(names)
        idx = [self.marker_index(n) for n in names]
        return replace(self, marker_names=names, positions=self.positions[:, idx, :].copy(),
                       times=self.times.copy(), frame_numbers=self.frame_numbers.copy(),
                       metadata=dict(self.metadata))

    def to_dataframe(self):
        """A pandas DataFrame with columns ``time`` (s) then ``<name>_x``, ``<name>_y``,
        ``<name>_z`` for each marker in file order, positions in **metres** (NaN = missing).
        The index is the frame number (named ``frame``); ``attrs`` holds ``rate``,
        ``units`` (``"m"``), ``file_units`` and ``path``."""
        import pandas as pd

        cols = {"time": self.times}
        for j, n in enumerate(self.marker_names):
            for k, ax in enumerate("xyz"):
                cols[f"{n}_{ax}"] = self.positions[:, j, k]
        df = pd.DataFrame(cols, index=pd.Index(self.frame_numbers, name="frame"))
        df.attrs.update(rate=self.rate, units="m", file_units=self.units,
                        path=None if self.path is None else str(self.path))
        return df


def _check_names(names: list[str]) -> None:
    seen: set[str] = set()
    for n in names:
        if n != n.strip() or not n or any(c in n for c in "\t\r\n"):
            raise ValueError(f"marker name {n!r} cannot be written to a .trc file "
                             "(empty, tab/newline, or leading/trailing whitespace)")
        if n in seen:
            raise ValueError(f"duplicate marker name {n!r}")
        seen.add(n)


# ====================================================================== reading
from ..fileio import read_text_lines_info  # noqa: E402  (one reader for every text data file)

# The numeric prefix OpenSim's TRC reader (std::stod) takes from a malformed cell.
_NUM_PREFIX = re.compile(r"^\s*[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
OUT_OF_RANGE = 1e9
"""A data cell with |value| >= this (in the file's units: 1000 km in mm) is reported as out of range."""
_MISSING_TOKENS = {"", "nan", "-nan", "+nan", "NaN", "NAN", "-NaN", "nan(ind)", "-nan(ind)", "1.#QNAN",
                   "-1.#IND"}


def _fields(line: str) -> list[str]:
    """Header tokens: tab-separated (empties dropped), or whitespace-separated if no tab."""
    if "\t" in line:
        return [t.strip() for t in line.split("\t") if t.strip()]
    return line.split()


def read_trc(path: str | os.PathLike) -> TRCData:
    """Read a .trc file; positions are converted to **metres** (see :data:`TRC_UNITS`).

    Raises :class:`ReadError` (file and line) on malformed input; emits
    :class:`TRCWarning` for tolerated deviations from OpenSim's layout.
    """
    path = Path(path)
    lines, encoding = read_text_lines_info(path)

    def err(msg: str, line: int) -> ReadError:
        return ReadError(msg, path=path, line=line)

    if not any(ln.strip() for ln in lines):
        raise err("the file is empty; expected a .trc header starting with 'PathFileType'", 1)
    if lines and lines[-1] == "":
        lines = lines[:-1]          # the final newline
    if len(lines) < 5:
        raise err(f"the file ends after {len(lines)} line(s): fewer than 5 header lines (PathFileType, keys, "
                  "values, names, X/Y/Z) and no data rows; expected a complete .trc file (truncated?)", max(1, len(lines)))
    if encoding == "utf-8-sig":
        warnings.warn(f"{path}:1: the file starts with a UTF-8 byte-order mark; osimlite ignores it but OpenSim 4.6 "
                      "rejects the file (TRCFileAdapter: line 1 must start with 'PathFileType'): save it without "
                      "a BOM", TRCWarning, stacklevel=2)
    elif encoding == "latin-1":
        k = next((i for i, ln in enumerate(lines) if any(ord(c) > 127 for c in ln)), 0)
        warnings.warn(f"{path}:{k + 1}: the file is not valid UTF-8 and was read as Latin-1; OpenSim 4.6 compares "
                      "marker names byte by byte, so non-ASCII names will not match a UTF-8 model: save it as "
                      "UTF-8", TRCWarning, stacklevel=2)

    # line 1: PathFileType ...
    first = lines[0].split()
    if not first or first[0] != "PathFileType":
        raise err(f"line 1 must start with 'PathFileType', found {lines[0][:40]!r}", 1)
    metadata: dict[str, str] = {}
    for k in (1, 2, 3):
        if "\t" not in lines[k] and len(lines[k].split()) > 1:
            warnings.warn(f"{path}:{k + 1}: header line {k + 1} is space-separated; osimlite reads it but OpenSim 4.6 "
                          "splits header lines on tabs only and rejects the file ('Incorrect number of keys')",
                          TRCWarning, stacklevel=2)
            break

    # line 2 & 3: the 8 keys and their values
    keys = _fields(lines[1])
    if tuple(keys) != HEADER_KEYS:
        raise err(f"line 2 must hold the 8 keys {' '.join(HEADER_KEYS)} (tab-separated), "
                  f"found {keys}", 2)
    values = _fields(lines[2])
    if len(values) != len(HEADER_KEYS):
        raise err(f"line 3 must hold 8 values for {' '.join(HEADER_KEYS)}, found {len(values)}: {values}", 3)
    metadata.update(zip(HEADER_KEYS, values))
    metadata["header"] = lines[0].strip()
    units = metadata["Units"]
    if units not in TRC_UNITS:
        raise err(f"Units {units!r} is not one of the values OpenSim accepts: "
                  f"{', '.join(TRC_UNITS)} (case-sensitive)", 3)
    try:
        n_markers = int(metadata["NumMarkers"])
        if n_markers < 0:
            raise ValueError
    except ValueError:
        raise err(f"NumMarkers must be a non-negative integer, found {metadata['NumMarkers']!r}", 3) from None
    try:
        rate = float(metadata["DataRate"])
    except ValueError:
        warnings.warn(f"{path}:3: DataRate {metadata['DataRate']!r} is not a number; rate set to NaN",
                      TRCWarning, stacklevel=2)
        rate = math.nan

    # line 4: Frame# Time names...
    names_line = _fields(lines[3])
    if len(names_line) < 2 or names_line[0] != "Frame#" or names_line[1] != "Time":
        raise err(f"line 4 must start with 'Frame#' and 'Time', found {names_line[:2]}", 4)
    names = names_line[2:]
    if len(names) != n_markers:
        raise err(f"line 4 names {len(names)} markers but NumMarkers is {n_markers}", 4)
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise err(f"duplicate marker names: {', '.join(dup)}", 4)

    # line 5: X1 Y1 Z1 ...
    xyz = lines[4].split()
    expected_xyz = [f"{a}{i}" for i in range(1, n_markers + 1) for a in "XYZ"]
    if [t.upper() for t in xyz] != expected_xyz:
        bad = next((k for k, (a, b) in enumerate(zip([t.upper() for t in xyz], expected_xyz)) if a != b),
                   min(len(xyz), len(expected_xyz)))
        raise err(f"line 5 must be X1 Y1 Z1 ... X{n_markers} Y{n_markers} Z{n_markers} "
                  f"({3 * n_markers} labels); found {len(xyz)} labels, first mismatch at label {bad + 1}", 5)

    # data rows: skip blank lines, read until EOF or the first blank line
    i = 5
    while i < len(lines) and not lines[i].strip():
        i += 1
    start = i
    while i < len(lines) and lines[i].strip():
        i += 1
    stop = i
    rest = next((k for k in range(stop, len(lines)) if lines[k].strip()), None)
    if rest is not None:
        warnings.warn(f"{path}:{stop + 1}: blank line inside the data; rows from line {rest + 1} on are "
                      "ignored (OpenSim stops here too)", TRCWarning, stacklevel=2)

    n_fields = 2 + 3 * n_markers
    data_lines = lines[start:stop]
    if not data_lines:
        raise err(f"the header is complete but there are no data rows; expected rows of 2+3*{n_markers} = "
                  f"{n_fields} tab-separated fields after line 5 (OpenSim 4.6 hangs on such a file)",
                  max(1, min(start + 1, len(lines))))
    fast = _tab_rows(data_lines, n_fields)
    space_rows = extra_tabs = 0
    first_space = None
    if fast is not None:
        block, extra_tabs = fast
        table, bad_cells, tokens = _parse_block(block, len(data_lines), n_fields)
    else:
        table = None
        tokens: list[str] = []
    for k, ln in enumerate(data_lines if table is None else ()):
        if "\t" in ln:
            row = ln.split("\t")
            if len(row) > n_fields and not any(t.strip() for t in row[n_fields:]):
                if len(row) > n_fields + 1:
                    extra_tabs += 1
                row = row[:n_fields]
        else:
            row = ln.split()
            space_rows += 1
            first_space = start + k + 1 if first_space is None else first_space
        if len(row) != n_fields:
            raise err(f"expected 2+3*{n_markers} = {n_fields} fields, got {len(row)} in this row (Frame#, Time "
                      f"and X Y Z of each of the {n_markers} markers)", start + k + 1)
        tokens.extend(row)
    if space_rows:
        warnings.warn(f"{path}:{first_space}: {space_rows} data row(s) are space-separated (first at line "
                      f"{first_space}); osimlite reads them but OpenSim needs tabs", TRCWarning, stacklevel=2)
    if extra_tabs:
        warnings.warn(f"{path}: {extra_tabs} data row(s) end in more than one tab; the extra empty "
                      "fields are ignored (OpenSim rejects such rows)", TRCWarning, stacklevel=2)
    n_rows = len(data_lines)
    declared = metadata["NumFrames"]
    if declared.strip() != str(n_rows):
        warnings.warn(f"{path}:3: NumFrames is {declared!r} but the file has {n_rows} data rows; "
                      f"read {n_rows} (OpenSim ignores NumFrames)", TRCWarning, stacklevel=2)

    if table is None:
        table, bad_cells = _parse_tokens(tokens, n_rows, n_fields)
    bad_cells = [i for i in bad_cells if i % n_fields >= 2]     # Frame# and Time are checked below
    if bad_cells:
        _warn_cells(path, bad_cells, tokens, table, names, n_fields, start)
    # time must be numeric
    times = table[:, 1] if n_rows else np.zeros(0)
    bad_t = np.flatnonzero(~np.isfinite(times)) if n_rows else []
    if len(bad_t):
        r = int(bad_t[0])
        tok = tokens[r * n_fields + 1].strip()
        raise err(f"Time {tok!r} is not a finite number", start + r + 1)
    frames = table[:, 0] if n_rows else np.zeros(0)
    ok = np.isfinite(frames) & (frames == np.round(frames))
    if not ok.all():
        r = int(np.flatnonzero(~ok)[0])
        warnings.warn(f"{path}:{start + r + 1}: Frame# {tokens[r * n_fields].strip()!r} is not an integer; "
                      "using the 1-based row number (OpenSim ignores Frame#)", TRCWarning, stacklevel=2)
        frames = np.where(ok, frames, np.arange(1, n_rows + 1))
    pos = table[:, 2:].reshape(n_rows, n_markers, 3) * TRC_UNITS[units]
    pos[np.isnan(pos).any(axis=2)] = np.nan
    return TRCData(times=np.ascontiguousarray(times), marker_names=names, positions=pos,
                   frame_numbers=frames.astype(np.int64), rate=rate, units=units,
                   metadata=metadata, path=path)


def _tab_rows(data_lines: list[str], n_fields: int) -> tuple[bytes, int] | None:
    """The data rows as one ASCII block of ``n_fields`` fields per row, every field ended by a tab
    (fields past ``n_fields`` dropped when they are empty, as the row-by-row reader does), and the
    number of rows that ended in more than one extra tab; None when a row is not tab-separated,
    has the wrong number of fields or is not ASCII (the row-by-row reader then reports it)."""
    want = n_fields - 1
    rows = []
    extra = 0
    for ln in data_lines:
        c = ln.count("\t")
        if c == want:
            rows.append(ln)
            continue
        if c < want:
            return None
        core = ln.rstrip("\t")
        k = core.count("\t")
        if k > want or (c > n_fields and core != ln[:len(core)]):
            return None
        if c > n_fields:
            extra += 1
        rows.append(core + "\t" * (want - k))
    text = "\t".join(rows) + "\t"
    if not text.isascii():
        return None
    return text.encode("ascii"), extra


_POW10 = 10.0 ** np.arange(23)
_POW10_INT = 10 ** np.arange(19, dtype=np.int64)
# the high bytes of a 64-bit word that hold the last k bytes of a field (little-endian)
_KEEP = np.array([0] + [((1 << 64) - 1) ^ ((1 << (8 * (8 - k))) - 1) for k in range(1, 9)], dtype=np.uint64)
_DOT_DIGITS = np.uint64(0x0706050403020100)
_HIGH, _LOW7 = np.uint64(0x8080808080808080), np.uint64(0x7F7F7F7F7F7F7F7F)
_ZEROS, _NINES_HI, _DOTS = np.uint64(0x3030303030303030), np.uint64(0xB9B9B9B9B9B9B9B9), np.uint64(0x2E2E2E2E2E2E2E2E)
_HIGH_BYTE0 = np.uint64(0x80)
_NAN_WORDS = [np.uint64(int.from_bytes(b"\0" * 5 + t, "little")) for t in (b"NaN", b"nan")]
_SWAR = [(np.uint64(0x0F0F0F0F0F0F0F0F), np.uint64(2561), np.uint64(8)),
         (np.uint64(0x00FF00FF00FF00FF), np.uint64(6553601), np.uint64(16)),
         (np.uint64(0x0000FFFF0000FFFF), np.uint64(42949672960001), np.uint64(32))]


class _Tokens:
    """The fields of a tab-ended block as strings, made on demand (for messages)."""

    def __init__(self, block: bytes, starts: np.ndarray, ends: np.ndarray):
        self.block, self.starts, self.ends = block, starts, ends

    def __getitem__(self, i: int) -> str:
        return self.block[int(self.starts[i]):int(self.ends[i])].decode("ascii")

    def __len__(self) -> int:
        return len(self.starts)


def _eight_digits(x: np.ndarray) -> np.ndarray:
    """The 8-digit numbers spelled by the bytes of little-endian words whose bytes are ASCII
    digits or 0 (leading zeros): the usual three multiply-and-shift steps (SWAR), uint64."""
    for mask, mul, shift in _SWAR:
        x = ((x & mask) * mul) >> shift
    return x


def _parse_block(block: bytes, n_rows: int, n_fields: int) -> tuple[np.ndarray, list[int], _Tokens]:
    """Fields of a tab-ended ASCII block -> (n_rows, n_fields) floats, the malformed fields (as
    :func:`_parse_tokens`) and the fields as strings on demand.

    Plain decimals of up to 16 bytes (``[+-]digits[.digits]``, mantissa M < 2⁵³) are converted in
    NumPy, every field at once: the field's last 8 or 16 bytes are loaded as 64-bit words (one
    gather per word), bytes before the field masked off, the point and the sign replaced by '0',
    and the digits combined by multiply-and-shift steps within each word. With the point read as
    a digit 0, A = H·10^(f+1) + L (f digits after the point, L < 10^f), so M = (A − L)/10 + L,
    and the value M / 10^f is one correctly rounded division of two exactly representable
    doubles: exactly Python's ``float(token)``. Empty fields, ``NaN`` and ``nan`` are NaN; any
    other field (exponents, other spellings, spaces, longer numbers) goes through ``float`` one
    by one, as the row-by-row reader does."""
    import sys
    b = np.frombuffer(block, dtype=np.uint8)
    ends = np.flatnonzero(b == 9)
    n = len(ends)
    starts = np.empty(n, dtype=np.int64)
    starts[:1] = 0
    starts[1:] = ends[:-1] + 1
    lens = ends - starts
    # one 64-bit word per field when nearly every field fits in 8 bytes (the others one by one)
    K = 1 if np.count_nonzero(lens > 8) <= n // 64 else 2
    fast = (lens > 0) & (lens <= 8 * K)
    if not (sys.byteorder == "little" and fast.any()):
        flat = np.full(n, np.nan)
    else:   # (temporaries are deleted as soon as they are used: a fresh process faults in every new page)
        pad = 8 * K
        bx = np.concatenate([np.zeros(pad, dtype=np.uint8), b])
        words = np.ndarray((len(bx) - 7,), dtype=np.uint64, buffer=bx, strides=(1,))   # a word at every byte
        U = np.empty((n, K), dtype=np.uint64)
        for k in range(K):          # word k holds bytes [end - 8(K - k), end - 8(K - k - 1)) of the field
            inside = np.minimum(np.maximum(lens - 8 * (K - 1 - k), 0), 8)
            U[:, k] = _KEEP.take(inside)
            U[:, k] &= words.take(ends + (pad - 8 * (K - k)))
        del inside, words, bx
        G = U.view(np.uint8).reshape(n, 8 * K)
        col = np.minimum(np.maximum(8 * K - lens, 0), 8 * K - 1)         # the field's first byte
        col += np.arange(0, 8 * K * n, 8 * K)             # ... as an index into G's bytes
        lead = G.reshape(-1).take(col)
        neg = lead == 45
        signed = neg | (lead == 43)
        isnan = (lens == 3) & ((U[:, -1] == _NAN_WORDS[0]) | (U[:, -1] == _NAN_WORDS[1]))
        G.reshape(-1)[col[signed]] = 48                  # the sign as a leading '0'
        if K == 1:
            # the byte classes within each word (SWAR, exact for ASCII bytes: no carry or borrow
            # crosses a byte): the high bit of each byte that is not 0, is a digit, is '.'
            u = U[:, 0]
            nonzero = (((u & _LOW7) + _LOW7) | u) & _HIGH
            w_d = ((u | _HIGH) - _ZEROS) & (_NINES_HI - u) & _HIGH
            x = u ^ _DOTS
            dots = ~(((x & _LOW7) + _LOW7) | x) & _HIGH
            w_odd = nonzero & ~w_d & ~dots
            first = (col & 7).astype(np.uint64) * np.uint64(8)          # the sign's byte in the word
            w_d &= ~np.where(signed, _HIGH_BYTE0 << first, np.uint64(0))   # the sign is no digit of the number
            del nonzero, x, first, u
            w_dot = np.right_shift(dots, np.uint64(7), out=dots)
            ok = fast & (w_odd == 0) & (w_d != 0) & ((w_dot & (w_dot - np.uint64(1))) == 0)
            del w_d, w_odd
            has_dot = w_dot != 0
            # the point's byte i from its word 2^(8i): f = 7 - i digits after it, the top byte of
            # 2^(8i) * 0x0706050403020100 (0 without a point)
            f = ((w_dot * _DOT_DIGITS) >> np.uint64(56)).astype(np.intp)
        else:
            d = G - np.uint8(48)
            isd = d < 10
            isdot = G == 46
            odd = (G != 0) & ~isd & ~isdot
            isd.reshape(-1)[col[signed]] = False             # not a digit of the number
            w_d, w_dot, w_odd = (a.view(np.uint64).reshape(n, K) for a in (isd, isdot, odd))
            ok = fast & (w_odd == 0).all(axis=1) & (w_d != 0).any(axis=1) \
                & ((w_dot & (w_dot - np.uint64(1))) == 0).all(axis=1) & ((w_dot[:, 0] == 0) | (w_dot[:, 1] == 0))
            has_dot = (w_dot != 0).any(axis=1)
            f = np.where(has_dot, 8 * K - 1 - np.argmax(isdot, axis=1), 0)
        del col
        U ^= w_dot.reshape(n, K) * np.uint64(0x1E)                              # '.' -> '0'
        del w_dot
        A = _eight_digits(U[:, 0]).astype(np.int64)
        if K == 2:
            A = A * 100_000_000 + _eight_digits(U[:, 1]).astype(np.int64)
        del U, G
        L = A % _POW10_INT[f]
        M = np.where(has_dot, (A - L) // 10 + L, A)
        del A, L
        ok &= M < 2 ** 53
        val = M.astype(np.float64)
        del M
        val /= _POW10[f]
        np.negative(val, out=val, where=neg)
        val[~ok] = np.nan
        flat = val
        fast = ok | isnan
    bad: list[int] = []
    for i in np.flatnonzero(~fast & (lens > 0)).tolist():
        tok = block[starts[i]:ends[i]].decode("ascii")
        v = _to_float(tok)
        flat[i] = v
        if math.isnan(v) and tok.strip() not in _MISSING_TOKENS:
            bad.append(i)
    with np.errstate(invalid="ignore"):
        bad += np.flatnonzero(~(np.abs(flat) < OUT_OF_RANGE) & ~np.isnan(flat)).tolist()
    return flat.reshape(n_rows, n_fields), sorted(bad), _Tokens(block, starts, ends)


def _to_float(tok: str) -> float:
    try:
        return float(tok)
    except ValueError:
        return math.nan


def _parse_tokens(tokens: list[str], n_rows: int, n_fields: int) -> tuple[np.ndarray, list[int]]:
    """Tokens -> (n_rows, n_fields) floats, and the indices of malformed tokens (not a number,
    not empty, not a NaN spelling); empty or non-numeric tokens -> NaN."""
    if not tokens:
        return np.zeros((n_rows, n_fields)), []
    bad: list[int] = []
    try:
        flat = np.fromiter(map(float, tokens), dtype=np.float64, count=len(tokens))
    except ValueError:
        try:
            flat = np.array([t if t.strip() else "nan" for t in tokens], dtype=np.float64)
        except ValueError:
            flat = np.array([_to_float(t) for t in tokens], dtype=np.float64)
            bad = [i for i in np.flatnonzero(np.isnan(flat)).tolist() if tokens[i].strip() not in _MISSING_TOKENS]
    with np.errstate(invalid="ignore"):
        bad += np.flatnonzero(~(np.abs(flat) < OUT_OF_RANGE) & ~np.isnan(flat)).tolist()
    return flat.reshape(n_rows, n_fields), sorted(bad)


def _warn_cells(path: Path, bad: list[int], tokens: list[str], table: np.ndarray, names: list[str],
                n_fields: int, start: int) -> None:
    """One TRCWarning for the malformed or infinite cells ``bad`` (token indices), naming the first."""
    i = bad[0]
    r, c = divmod(i, n_fields)
    tok = tokens[i].strip()
    col = "Frame#" if c == 0 else "Time" if c == 1 else f"{names[(c - 2) // 3]} {'XYZ'[(c - 2) % 3]}"
    more = f" ({len(bad)} such cells)" if len(bad) > 1 else ""
    if np.isinf(table.flat[i]):
        what = f"{col} = {tok[:40]!r} is infinite{more}; expected a finite number or an empty cell (IK cannot use it)"
    elif np.isfinite(table.flat[i]):
        what = (f"{col} = {tok[:40]!r} is out of range{more}: |value| >= {OUT_OF_RANGE:g} in the file's units is no "
                "marker position; expected a plausible number or an empty cell")
    else:
        m = _NUM_PREFIX.match(tok)
        theirs = f"OpenSim 4.6 reads {float(m.group(0)):.10g}" if m else "OpenSim 4.6 reads it as missing too"
        what = (f"{col} = {tok[:40]!r} is not a number{more}; osimlite reads the marker as missing, {theirs}: "
                "expected a number or an empty cell")
    warnings.warn(f"{path}:{start + r + 1}: {what}", TRCWarning, stacklevel=3)


# ====================================================================== writing
def _g(x: float) -> str:
    return "%.16g" % x


def _format_numbers(values: np.ndarray, target: np.ndarray, factor: float) -> list[str]:
    """Print ``values`` with 16 significant digits (OpenSim's precision), or 15 when that
    reads back (x ``factor``) to exactly ``target``: a number read from a file is then
    written as it was (``64.192``, not ``64.19199999999999``)."""
    flat = values.ravel().tolist()
    if not flat:
        return []
    out = ("\t".join(["%.15g"] * len(flat)) % tuple(flat)).split("\t")
    back = np.fromiter(map(float, out), dtype=np.float64, count=len(out)) * factor
    t = target.ravel()
    with np.errstate(invalid="ignore"):
        ok = (back == t) | (np.isnan(back) & np.isnan(t))
    for i in np.flatnonzero(~ok).tolist():
        out[i] = "%.16g" % flat[i]
    return out


def write_trc(path: str | os.PathLike, trc: TRCData, *, units: str | None = None,
              protect: tuple = ()) -> None:
    """Write ``trc`` in OpenSim's .trc layout, atomically.

    Positions (metres in memory) are converted to ``units`` (default ``trc.units``, or
    ``"mm"`` if that is empty). Numbers are printed with 16 significant digits (15 when
    those read back to exactly the same value, so numbers read from a file are written
    unchanged), missing values as ``nan``; tabs, trailing tab on the X/Y/Z line and on every row, ``\\n``
    newlines, exactly as ``TRCFileAdapter.write``. Line 1 names the output file. Header
    values not derived from the data (CameraRate, OrigDataRate, OrigDataStartFrame,
    OrigNumFrames) come from ``trc.metadata`` when present, else from the data.
    """
    units = units or trc.units or "mm"
    if units not in TRC_UNITS:
        raise ValueError(f"units {units!r} is not one of {', '.join(TRC_UNITS)}")
    names = list(trc.marker_names)
    _check_names(names)
    t = np.asarray(trc.times, dtype=np.float64)
    pos = np.asarray(trc.positions, dtype=np.float64)
    T, M = t.shape[0], len(names)
    if pos.shape != (T, M, 3):
        raise ValueError(f"positions must have shape ({T}, {M}, 3), got {pos.shape}")
    fn = np.asarray(trc.frame_numbers).reshape(-1)
    if fn.size != T:
        raise ValueError(f"frame_numbers has {fn.size} entries, times has {T}")
    raw = pos / TRC_UNITS[units]
    raw[np.isnan(pos).any(axis=2)] = np.nan

    md = trc.metadata or {}
    rate = _g(trc.rate) if trc.rate is not None else md.get("DataRate", "nan")
    header_values = {
        "DataRate": rate,
        "CameraRate": md.get("CameraRate", rate),
        "NumFrames": str(T),
        "NumMarkers": str(M),
        "Units": units,
        "OrigDataRate": md.get("OrigDataRate", rate),
        "OrigDataStartFrame": md.get("OrigDataStartFrame", str(int(fn[0]) if T else 1)),
        "OrigNumFrames": md.get("OrigNumFrames", str(T)),
    }
    for k, v in header_values.items():
        if not v or any(c in v for c in " \t\r\n"):
            raise ValueError(f"header value {k}={v!r} cannot be written (empty or contains whitespace)")
    out = [
        f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}\n",
        "\t".join(HEADER_KEYS) + "\n",
        "\t".join(header_values[k] for k in HEADER_KEYS) + "\n",
        "Frame#\tTime\t" + "".join(f"{n}\t\t\t" for n in names) + "\n",
        "\t\t" + "".join(f"X{i}\tY{i}\tZ{i}\t" for i in range(1, M + 1)) + "\n",
        "\n",
    ]
    cells = _format_numbers(raw, pos, TRC_UNITS[units])
    tcells = _format_numbers(t, t, 1.0)
    n = 3 * M
    out.extend(f"{int(f)}\t{tcells[i]}\t" + "".join(c + "\t" for c in cells[i * n:(i + 1) * n]) + "\n"
               for i, f in enumerate(fn.tolist()))
    with atomic_write(path, protect=(*protect, trc.path)) as fh:
        fh.write("".join(out))


def markers_from_table(df, path=None) -> TRCData:
    """Marker trajectories from a .sto/.mot table (OpenSim accepts them as IK ``marker_file``):
    Vec3 columns read as ``<name>_x/_y/_z`` (or doubles named ``<name>_tx/_ty/_tz`` or
    ``<name>_1/_2/_3``) become markers, in metres unless the header says ``Units`` (mm, cm)."""
    cols = [c for c in df.columns if c != "time"]
    names, triples = [], []
    for suffixes in (("_x", "_y", "_z"), ("_tx", "_ty", "_tz"), ("_1", "_2", "_3")):
        for c in cols:
            if c.endswith(suffixes[0]):
                base = c[: -len(suffixes[0])]
                trio = [base + sfx for sfx in suffixes]
                if all(t in df.columns for t in trio) and base not in names:
                    names.append(base)
                    triples.append(trio)
    if not names:
        raise ReadError("no marker columns found: expected Vec3 columns or <name>_tx/_ty/_tz triples", path=path)
    units = str(df.attrs.get("metadata", {}).get("Units", df.attrs.get("Units", "m")) or "m")
    if units not in TRC_UNITS:
        raise ReadError(f"unknown Units {units!r}; expected one of {', '.join(TRC_UNITS)}", path=path)
    pos = np.stack([df[list(t)].to_numpy(float) for t in triples], axis=1) * TRC_UNITS[units]
    times = df.iloc[:, 0].to_numpy(float)          # read_mot's first column is time (a label may repeat it)
    trc = TRCData.from_arrays(times, names, pos, units=units if units in ("mm", "m") else "m")
    trc.path = Path(path) if path is not None else None
    return trc
