"""Error types raised by osimlite.

Every error that comes from bad input names the file and, where known, the line
and the element path, and says what was expected.
"""
from __future__ import annotations

from os import PathLike


class OsimliteError(Exception):
    """Base class of every error osimlite raises on purpose."""


class ReadError(OsimliteError, ValueError):
    """A file could not be read: malformed, unsupported, or inconsistent.

    Attributes
    ----------
    path: the file (or None for in-memory input)
    line: 1-based line number, when known
    element: element path inside an XML document (e.g. ``/jointset/knee_r``), when known
    """

    def __init__(self, message: str, path: str | PathLike | None = None,
                 line: int | None = None, element: str | None = None):
        self.reason = message
        self.path = None if path is None else str(path)
        self.line = line
        self.element = element
        where = []          # one style everywhere: file:line: element: what was expected, got what
        if self.path is not None:
            where.append(self.path + (f":{line}" if line is not None else ""))
        elif line is not None:
            where.append(f"line {line}")
        if element:
            where.append(element)
        prefix = ": ".join(where)
        super().__init__(f"{prefix}: {message}" if prefix else message)


def combine_errors(errors: "list[ReadError]") -> "ReadError":
    """One ReadError for every error found in one input, so that a run reports all of them:
    the first in full (``file:line: element: message``), then ``; and line L: element: message``
    for each other, and the count."""
    if len(errors) == 1:
        return errors[0]
    first = errors[0]
    rest = "; ".join(("and " + (f"line {e.line}: " if e.line is not None else "") + (f"{e.element}: " if e.element
                                                                                     else "") + e.reason)
                     for e in errors[1:])
    out = ReadError(f"{first.reason}; {rest} ({len(errors)} errors)", path=first.path, line=first.line,
                    element=first.element)
    out.errors = list(errors)
    return out


class WriteError(OsimliteError, OSError):
    """A file could not be written (or writing it would overwrite an input)."""


class ModelError(OsimliteError, ValueError):
    """An operation on a model named something the model does not have, or is inconsistent."""


class NumericalError(OsimliteError, ArithmeticError):
    """A computation on valid input failed numerically (a search diverged to NaN/inf, an IK
    produced non-finite coordinates). Not an input error: the command line exits with 1
    (the job ran and failed), not 2, and the message says it was a numerical failure."""

    #: the command-line exit status (``osimlite.cli``: 1 = the job ran and its result is a failure)
    exit_status = 1
