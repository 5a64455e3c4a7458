"""Shared bits of the benchmark scripts: where the data are, a best-of timer, OpenSim if present."""
from __future__ import annotations

import importlib.util
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # benchmark the checkout this file is in, not another installed copy
    sys.path.insert(0, str(REPO))
SHARED = Path(os.environ.get("OSIMLITE_SHARED_DATA", REPO.parent / "shared" / "data")).resolve()
S01 = SHARED / "price2019" / "S01"
HAVE_OPENSIM = importlib.util.find_spec("opensim") is not None


def best_of(fn, repeat: int = 5) -> float:
    """Smallest wall time of ``repeat`` calls (s)."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best
