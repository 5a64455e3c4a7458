"""Rows of ``'%16.8f'`` numbers (OpenSim's Storage files) in one vectorised pass, byte for byte.

C's ``%.8f`` prints the exact binary value rounded to 8 decimals, half-way cases to even. Here
p = fl(x·10⁸) and r = rint(p): when |p − r| < ½ the exact product x·10⁸ = p + e (|e| ≤ ulp(p)/2,
p − r a multiple of ulp(p)) rounds to r as well; only when p lies exactly half-way does the sign
of e decide (Dekker's TwoProduct on those few elements; 10⁸ has 19 significant bits, so the
product of its split is exact). The integer |r| = 10⁸·hi + lo is then spelled from two tables:
the integer part with its sign, right-aligned in 7 characters and followed by '.', for
hi < 10⁴ (one 8-byte word per value), and four digits per 4-byte word for lo. Rows holding a
value this does not cover (|x| ≥ 10⁴ after rounding, NaN, ±inf) are formatted with ``%``.

Measured (``benchmarks/README.md``, "IK tool run"): 267 × 228 values 3.4 ms against 14.5 ms
for one ``%`` pass over the same rows.
"""
from __future__ import annotations

import numpy as np

__all__ = ["format_rows"]

_HI = 10000                  # integer parts below this come from the table
_FIELD = np.dtype({"names": ["head", "frac1", "frac2", "sep"], "formats": ["<u8", "<u4", "<u4", "u1"],
                   "offsets": [0, 8, 12, 16], "itemsize": 17})   # 16 characters and '\t' or '\n'
_tables: tuple[np.ndarray, np.ndarray] | None = None


def _make_tables() -> tuple[np.ndarray, np.ndarray]:
    """(head, frac): head[s·10⁴ + k] the 8 bytes ``'%7d.'``-like of k with a '-' when s = 1,
    frac[k] the 4 bytes ``'%04d'`` of k, as little-endian words."""
    global _tables
    if _tables is None:
        k = np.arange(_HI)
        digits = np.stack([(k // 10 ** e) % 10 for e in (3, 2, 1, 0)], axis=1).astype(np.uint8) + ord("0")
        frac = np.ascontiguousarray(digits).view("<u4").ravel()
        n_digits = 1 + (k >= 10).astype(int) + (k >= 100) + (k >= 1000)
        head = np.full((2, _HI, 8), ord(" "), np.uint8)
        head[:, :, 3:7] = digits
        head[:, :, 7] = ord(".")
        head[:, np.arange(8)[None, :] < (7 - n_digits)[:, None]] = ord(" ")
        head[1, k, 6 - n_digits] = ord("-")
        _tables = np.ascontiguousarray(head).view("<u8").ravel(), frac
    return _tables


def _round_ties(x: np.ndarray, p: np.ndarray, r: np.ndarray, at) -> None:
    """Correct r = rint(p) where p = fl(x·10⁸) is exactly half-way between two integers:
    the exact product p + e rounds away from r when e points away from it (e = 0: a true tie,
    which rint already sent to the even neighbour, as C does)."""
    xt, pt = x[at], p[at]
    c = xt * 134217729.0               # Dekker's split of x into 26 + 27 bits
    hi = c - (c - xt)
    e = (hi * 1e8 - pt) + (xt - hi) * 1e8
    d = pt - r[at]
    r[at] += ((d > 0) & (e > 0)).astype(float) - ((d < 0) & (e < 0))


def format_rows(values) -> bytes:
    """``values`` (n_rows, n_cols) as the text ``("\\t".join(["%16.8f"] * n_cols) + "\\n") %
    row`` of every row, concatenated, as ASCII bytes (byte-identical to that ``%`` pass)."""
    x = np.ascontiguousarray(values, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"expected a (rows, columns) array, got shape {x.shape}")
    n_rows, n_cols = x.shape
    if n_rows == 0 or n_cols == 0:
        return b"\n" * n_rows
    head, frac = _make_tables()
    with np.errstate(invalid="ignore"):
        p = x * 1e8
        r = np.rint(p)
        d = np.subtract(p, r)
        np.abs(d, out=d)
        ties = np.nonzero(d == 0.5)
        del d
        if ties[0].size:
            _round_ties(x, p, r, ties)
        del p
        a = np.abs(r, out=r)
        ok = a < _HI * 1e8            # False for NaN and inf
    fine = bool(ok.all())
    if not fine:
        a[~ok] = 0
    lo = a.astype(np.int64)
    del a, r
    hi = lo // 100000000
    lo -= hi * 100000000
    hi += np.signbit(x) * _HI          # '-' also for -0.0 and for negatives that round to zero, as C
    out = np.empty((n_rows, n_cols), _FIELD)
    out["head"] = head.take(hi)
    lo4 = lo // 10000
    out["frac1"] = frac.take(lo4)
    lo -= lo4 * 10000
    out["frac2"] = frac.take(lo)
    out["sep"] = ord("\t")
    out["sep"][:, -1] = ord("\n")
    if fine:
        return out.tobytes()
    fmt = "\t".join(["%16.8f"] * n_cols) + "\n"
    good = ok.all(axis=1)
    return b"".join(out[i].tobytes() if good[i] else (fmt % tuple(x[i].tolist())).encode("ascii")
                    for i in range(n_rows))
