"""What every osimlite command line does around its job: warnings and errors on stderr, and
one exit-code convention for all of them (``docs/architecture.md``, "Exit status"):

* **0** — done (``validate``: no error-level finding);
* **1** — the job ran and its result is a failure (``validate``: error-level findings; ``report``:
  some IK runs failed; ``refine --demo``: markers not recovered; a numerical failure on valid
  input, :class:`~osimlite.errors.NumericalError`);
* **2** — unusable input or usage: a file that is missing, a directory, unreadable, corrupt or
  inconsistent, an output that would overwrite an input, bad arguments (argparse's own code);
* **130** — interrupted (Ctrl-C); outputs are written atomically, so none is left half-written.

Bad input never prints a traceback: one ``error: <file>:<line>: <what was expected>`` line. An
unexpected exception (a bug) prints one ``error: internal error ...`` line, also with exit 2;
``OSIMLITE_DEBUG=1`` re-raises it with its traceback.
"""
from __future__ import annotations

import os
import sys
import warnings
from typing import Callable

from .errors import OsimliteError

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_UNUSABLE = 2
EXIT_INTERRUPTED = 130


def progress_bar(enabled: bool, desc: str, total: int | None = None, unit: str = "it", delay: float = 2.0,
                 leave: bool = True):
    """A tqdm bar on stderr for work that may take a while, or None: only when ``enabled`` (the
    tools' ``-q`` turns it off) and stderr is a terminal; it appears once the work has run
    ``delay`` seconds (so quick runs print nothing). See :func:`terminal_shape`."""
    if not enabled or not getattr(sys.stderr, "isatty", lambda: False)():
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, delay=delay, leave=leave, **terminal_shape())


def terminal_shape() -> dict:
    """tqdm's ``ncols``/``nrows`` for stderr; a terminal that reports 0 x 0 (a bare pty) gets
    80 x 24: with ``nrows`` 0 tqdm hides every bar."""
    import shutil
    size = shutil.get_terminal_size((80, 24))
    return {"ncols": size.columns or 80, "nrows": size.lines or 24}


def error_line(exc: BaseException) -> str:
    """The one line printed for ``exc`` (without the ``error:`` prefix)."""
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted; no output file was left half-written (outputs are written atomically)"
    if isinstance(exc, (OsimliteError, OSError)):
        text = str(exc)
        if isinstance(exc, OSError) and not isinstance(exc, OsimliteError) and exc.filename is not None:
            text = f"{exc.filename}: {exc.strerror or exc}"
        return " ".join(text.split("\n")) if text else type(exc).__name__
    return (f"internal error: {type(exc).__name__}: {exc} (a bug in osimlite; please report it with the input "
            "files; OSIMLITE_DEBUG=1 shows the traceback)")


def exit_code(exc: BaseException) -> int:
    if isinstance(exc, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    if isinstance(exc, OsimliteError) and getattr(exc, "exit_status", None) == EXIT_FAILED:
        return EXIT_FAILED   # e.g. NumericalError: the job ran on valid input and failed numerically
    return EXIT_UNUSABLE


def report_error(exc: BaseException, prog: str | None = None) -> int:
    """Print ``exc`` as one line on stderr and return its exit code (re-raise a bug if OSIMLITE_DEBUG)."""
    if os.environ.get("OSIMLITE_DEBUG") and not isinstance(exc, (OsimliteError, OSError, KeyboardInterrupt)):
        raise exc
    print(f"{prog + ': ' if prog else ''}error: {error_line(exc)}", file=sys.stderr)
    return exit_code(exc)


def run_reporting(job: Callable[[], object], quiet: bool = False,
                  summary: Callable[[object], str] | None = None) -> int:
    """Run ``job()``; print its warnings (and one error line naming the file) to stderr, then its
    summary to stdout unless ``quiet``. Returns the exit code (see the module docstring)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            result = job()
        except BaseException as exc:  # noqa: BLE001 - every failure becomes one line and an exit code
            if isinstance(exc, SystemExit):
                raise
            for w in caught:
                print(f"warning: {w.message}", file=sys.stderr)
            return report_error(exc)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    if not quiet and summary is not None:
        try:
            print(summary(result), flush=True)
        except BrokenPipeError:        # `osimlite ik ... | head`: the reader left; no traceback
            try:
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, sys.stdout.fileno())
            except (OSError, ValueError):
                pass
    return EXIT_OK
