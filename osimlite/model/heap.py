"""Heap padding for NumPy's large temporaries (glibc only).

The vectorised kinematics and normal equations create and free many arrays of 0.1–2 MB per call
(e.g. the (T, m, 22) marker moments: 1.8 MB at 232 frames). With glibc's default settings the
freed memory at the top of the heap is returned to the system after each call and faulted back in
(zeroed pages) by the next one: measured on S01_PSF_T06, forward kinematics of 267 frames 3.0 →
1.95 ms and a 232-frame normal-equation call 11.5 → 6.5 ms CPU once the heap keeps a pad. So the
first :class:`~osimlite.model.kinematics.Kinematics` sets glibc's ``M_TOP_PAD`` (the slack kept
at the top of the heap when it grows or is trimmed) to :data:`TOP_PAD` through ``mallopt`` — a C
library call through :mod:`ctypes`, no compiled code of osimlite's — and ``M_MMAP_THRESHOLD`` to
32 MiB, the ceiling glibc's own dynamic threshold grows to (setting ``M_TOP_PAD`` freezes that
dynamic threshold wherever it stands, 128 KiB early in a process). The cost is up to
:data:`TOP_PAD` of resident memory kept for reuse. Nothing is done on other platforms or C
libraries, when ``MALLOC_TOP_PAD_`` is already set in the environment (the user's choice wins),
or with ``OSIMLITE_HEAP_PAD=0``.
"""
from __future__ import annotations

import ctypes
import os
import sys

TOP_PAD = 256 << 20    # bytes (256 MiB: solve_ik_many on 15 trials still gained from 128 to 256 MiB)
MMAP_THRESHOLD = 32 << 20  # bytes: glibc's own ceiling for its dynamic mmap threshold (64-bit)
_M_TOP_PAD = -2        # glibc <malloc.h>
_M_MMAP_THRESHOLD = -3
_applied: bool | None = None


def pad_heap() -> bool:
    """Set glibc's M_TOP_PAD once per process (see the module docstring); True if it was set."""
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if (not sys.platform.startswith("linux") or "MALLOC_TOP_PAD_" in os.environ
            or os.environ.get("OSIMLITE_HEAP_PAD", "1") == "0"):
        return False
    try:
        libc = ctypes.CDLL(None)
        if not hasattr(libc, "gnu_get_libc_version"):   # glibc's mallopt only
            return False
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    # Setting M_TOP_PAD freezes glibc's mmap threshold where it stands; if no large block has
    # been freed yet it is still 128 KiB, every large temporary is then mmap'ed and faulted in
    # afresh (measured: 2x the page faults of no pad at all). So the threshold is set to the
    # value glibc's dynamic rule would grow it to, making the pad independent of the history.
    _applied = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TOP_PAD, TOP_PAD))
    return _applied
