"""One BLAS thread while the IK solver runs.

The solver's array operations are many small ones (a few hundred frames × tens of coordinates);
OpenBLAS's worker threads gain nothing on them and, on a busy machine, spin-wait for a core: on
the 2-core machine of ``benchmarks/README.md`` with load 8, a cold S01_PSF_T06 solve took
120–160 ms of CPU with OpenBLAS's default 2 threads and 40 ms with one. :func:`single_blas_thread`
sets OpenBLAS (NumPy's bundled ``scipy_openblas``, or a system OpenBLAS) to one thread for the
duration of a solve and restores the previous count afterwards; with no OpenBLAS found, or with
``OSIMLITE_BLAS_THREADS=0`` in the environment, it does nothing (``OSIMLITE_BLAS_THREADS=N``
uses N threads). A process-wide C-library setting, as ``osimlite/model/heap.py``'s.
"""
from __future__ import annotations

import ctypes
import glob
import os
from contextlib import contextmanager

_PAIRS = (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
          ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
          ("openblas_get_num_threads", "openblas_set_num_threads"))
_api = None   # (get, set) or False when none was found


def _find():
    global _api
    if _api is not None:
        return _api
    _api = False
    import numpy
    here = os.path.dirname(numpy.__file__)
    libs = sorted(glob.glob(os.path.join(here, os.pardir, "numpy.libs", "*openblas*")))
    for path in libs + [None]:   # None: the symbols already in the process
        try:
            lib = ctypes.CDLL(path) if path else ctypes.CDLL(None)
        except OSError:
            continue
        for g, s in _PAIRS:
            get, set_ = getattr(lib, g, None), getattr(lib, s, None)
            if get is not None and set_ is not None:
                get.restype = ctypes.c_int
                set_.argtypes = [ctypes.c_int]
                _api = (get, set_)
                return _api
    return _api


@contextmanager
def single_blas_thread():
    """Run the block with OpenBLAS on one thread (see the module docstring)."""
    want = os.environ.get("OSIMLITE_BLAS_THREADS", "1").strip()
    try:
        n = int(want)
    except ValueError:
        n = 1
    api = _find() if n > 0 else False
    if not api:
        yield
        return
    get, set_ = api
    before = get()
    if before == n:
        yield
        return
    set_(n)
    try:
        yield
    finally:
        set_(before)
