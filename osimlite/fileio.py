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


def exists(path) -> bool:
    """``Path(path).exists()`` that is False, not an exception, for names the OS cannot even look up
    (too long, embedded NUL, no permission on a folder)."""
    try:
        return Path(path).exists()
    except (OSError, ValueError):
        return False


def is_dir(path) -> bool:
    """``Path(path).is_dir()``, False for names the OS cannot look up (see :func:`exists`)."""
    try:
        return Path(path).is_dir()
    except (OSError, ValueError):
        return False


def refuse_overwrite(outputs, inputs) -> None:
    """Raise :class:`WriteError` if an output path is one of the input paths (checked before any work
    is done; resolved paths and inode identity, so ``a/../x.osim`` and hard links are caught)."""
    ins = [Path(p) for p in inputs if p is not None]
    for out in outputs:
        if out is None:
            continue
        o = Path(out)
        for i in ins:
            if _same_file(o, i):
                raise WriteError(f"{o}: refusing to write the output over the input file {i}; choose another "
                                 "output path")


def _same_file(a: Path, b: Path) -> bool:
    try:
        try:
            sa, sb = os.stat(a), os.stat(b)   # both exist: the same inode (os.path.samefile, two stats not four)
        except (OSError, ValueError):
            return a.resolve() == b.resolve()
        return os.path.samestat(sa, sb)
    except (OSError, RuntimeError):      # unreadable folder, symlink loop
        return False


def decode_text(raw: bytes) -> str:
    """Text of a data file: UTF-8 (a BOM is dropped), else Latin-1 (never fails)."""
    return decode_text_info(raw)[0]


def decode_text_info(raw: bytes) -> tuple[str, str]:
    """(text, encoding) of a data file: ``"utf-8"``, ``"utf-8-sig"`` (a UTF-8 byte-order mark
    was dropped) or ``"latin-1"`` (not valid UTF-8; decoding as Latin-1 never fails)."""
    enc = "utf-8"
    if raw.startswith(b"\xef\xbb\xbf"):
        raw, enc = raw[3:], "utf-8-sig"
    try:
        return raw.decode("utf-8"), enc
    except UnicodeDecodeError:
        return raw.decode("latin-1"), "latin-1"


def _wide_encoding(raw: bytes) -> str | None:
    """"UTF-16"/"UTF-32" when ``raw`` looks like a wide-character text file (BOM or NUL bytes)."""
    if raw.startswith((b"\xff\xfe\x00\x00", b"\x00\x00\xfe\xff")):
        return "UTF-32"
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        return "UTF-16"
    head = raw[:4096]
    if head and head.count(b"\x00") * 4 >= len(head):
        return "UTF-16" if head.count(b"\x00") * 3 < len(head) * 2 else "UTF-32"
    return None


def read_text_lines_info(path) -> tuple[list[str], str]:
    """(lines, encoding) of a text data file (UTF-8 or Latin-1; CRLF or LF): see
    :func:`decode_text_info`. Raises ReadError naming the file when it cannot be read,
    is a directory, or is UTF-16/UTF-32 (neither OpenSim nor osimlite reads those)."""
    from .errors import ReadError
    p = Path(path)
    try:
        raw = p.read_bytes()
    except IsADirectoryError:
        raise ReadError("cannot read file: expected a file, got a directory", path=path) from None
    except FileNotFoundError:
        raise ReadError("cannot read file: file not found", path=path) from None
    except OSError as e:
        raise ReadError(f"cannot read file: {e.strerror or e}", path=path) from None
    wide = _wide_encoding(raw)
    if wide is not None:
        what = f"is {wide}-encoded text" if raw[:2] in (b"\xff\xfe", b"\xfe\xff") or raw[:4] == b"\x00\x00\xfe\xff" \
            else f"contains NUL bytes ({wide} text or a binary file)"
        raise ReadError(f"the file {what}; expected UTF-8 or ASCII text (OpenSim 4.6 cannot read it either): "
                        "re-save it as UTF-8", path=path, line=1)
    text, enc = decode_text_info(raw)
    lines = text.split("\n")
    return [ln[:-1] if ln.endswith("\r") else ln for ln in lines], enc


def read_text_lines(path) -> list[str]:
    """The lines of a text data file (UTF-8 or Latin-1; CRLF or LF), or a ReadError naming it."""
    return read_text_lines_info(path)[0]
