"""Round-trip helpers shared by every file-format test (.trc, .mot/.sto, .osim, ...)."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np


def first_difference(a: bytes, b: bytes) -> str:
    """A readable description of where two byte strings first differ ('' if equal)."""
    if a == b:
        return ""
    la, lb = a.split(b"\n"), b.split(b"\n")
    for i, (x, y) in enumerate(zip(la, lb)):
        if x != y:
            return f"line {i + 1} differs:\n  expected {x[:200]!r}\n  got      {y[:200]!r}"
    return f"line counts differ: expected {len(la)} lines, got {len(lb)} (first extra: " \
           f"{(la[len(lb):] or lb[len(la):])[0][:200]!r})"


def assert_same_bytes(expected: Path | bytes, actual: Path | bytes) -> None:
    """Assert two files (or byte strings) are identical, naming the first differing line."""
    a = expected.read_bytes() if isinstance(expected, Path) else expected
    b = actual.read_bytes() if isinstance(actual, Path) else actual
    assert a == b, first_difference(a, b)


def assert_arrays_equal(expected, actual, rtol: float = 0.0, atol: float = 0.0, what: str = "") -> None:
    """Same shape, same NaN pattern, values equal within rtol/atol (exactly, by default)."""
    e = np.asarray(expected, dtype=float)
    g = np.asarray(actual, dtype=float)
    assert e.shape == g.shape, f"{what}: shape {g.shape} != expected {e.shape}"
    assert np.array_equal(np.isnan(e), np.isnan(g)), f"{what}: NaN pattern differs"
    np.testing.assert_allclose(g, e, rtol=rtol, atol=atol, equal_nan=True, err_msg=what)


def assert_roundtrip(read: Callable[[Path], Any], write: Callable[[Path, Any], None], src: Path | Any,
                     tmp_path: Path, compare: Callable[[Any, Any], None], *, suffix: str | None = None,
                     idempotent: bool = True, same_bytes_as_src: bool = False) -> tuple[Any, Any, Path]:
    """Read ``src`` (a path, or an object already in memory), write it, read it back and
    ``compare(original, reread)`` (which must raise on a difference).

    ``idempotent``: writing the re-read object again must give the same bytes as the first
    write. ``same_bytes_as_src``: the first write must reproduce ``src`` byte-for-byte.
    Returns (original, reread, path written).
    """
    if isinstance(src, (str, Path)):
        src = Path(src)
        original = read(src)
        suffix = suffix or src.suffix
        stem = src.stem
    else:
        original = src
        stem = "object"
        assert suffix, "suffix= is needed when src is an object"
        assert not same_bytes_as_src
    out1 = tmp_path / f"{stem}.rt1{suffix}"
    write(out1, original)
    reread = read(out1)
    compare(original, reread)
    if same_bytes_as_src:
        assert_same_bytes(src, out1)
    if idempotent:
        out2 = tmp_path / f"{stem}.rt2{suffix}"
        write(out2, reread)
        # line 1 of some formats names the file: compare with the name swapped back
        b1 = out1.read_bytes()
        b2 = out2.read_bytes().replace(out2.name.encode(), out1.name.encode())
        assert_same_bytes(b1, b2)
    return original, reread, out1
