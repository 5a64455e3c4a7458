"""What every osimlite command line does around its job: warnings and errors on stderr,
exit codes (0 done, 1 failed on bad input)."""
from __future__ import annotations

import sys
import warnings
from typing import Callable

from .errors import OsimliteError


def run_reporting(job: Callable[[], object], quiet: bool = False,
                  summary: Callable[[object], str] | None = None) -> int:
    """Run ``job()``; print its warnings (and an error naming the file) to stderr, then its
    summary to stdout unless ``quiet``. Returns the exit code."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            result = job()
        except (OsimliteError, OSError) as exc:
            for w in caught:
                print(f"warning: {w.message}", file=sys.stderr)
            print(f"error: {exc}", file=sys.stderr)
            return 1
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    if not quiet and summary is not None:
        print(summary(result))
    return 0
