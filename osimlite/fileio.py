"""Small file helpers shared by every writer: atomic writes and input protection."""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator

from .errors import WriteError


@contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", newline: str | None = "\n",
                 encoding: str | None = "utf-8", protect: tuple = ()) -> Iterator[IO]:
    """Open a temporary file next to ``path``; on success rename it over ``path``.

    Nothing is written to ``path`` if the block raises. ``protect`` lists input files
    that must never be overwritten: writing to one of them raises :class:`WriteError`.
    """
    path = Path(path)
    for p in protect:
        if p is not None and _same_file(path, Path(p)):
            raise WriteError(f"{path}: refusing to overwrite the input file {p}")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.exists():
        raise WriteError(f"{path}: directory {parent} does not exist")
    binary = "b" in mode
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
    try:
        with os.fdopen(fd, mode, **({} if binary else {"newline": newline, "encoding": encoding})) as fh:
            yield fh
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def decode_text(raw: bytes) -> str:
    """Text of a data file: UTF-8 (a BOM is dropped), else Latin-1 (never fails)."""
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def read_text_lines(path) -> list[str]:
    """The lines of a text data file (UTF-8 or Latin-1; CRLF or LF), or a ReadError naming it."""
    from .errors import ReadError
    try:
        raw = Path(path).read_bytes()
    except OSError as e:
        raise ReadError(f"cannot read file: {e.strerror or e}", path=path) from None
    lines = decode_text(raw).split("\n")
    return [ln[:-1] if ln.endswith("\r") else ln for ln in lines]
