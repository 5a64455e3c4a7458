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


def fresh_wall(cmd: list[str], cwd: Path, repeat: int = 3, extra_env: dict | None = None) -> float:
    """Median wall time (s) of ``repeat`` fresh-process runs of ``cmd`` after one untimed run;
    raises on a failed run. Bytecode caching is on (as after ``pip install``, which compiles
    the .pyc files), so neither tool pays for compiling its Python sources: OpenSim's SWIG
    wrappers are several MB of Python, osimlite is ~0.1 s of compiling."""
    import statistics
    import subprocess
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env.update(extra_env or {})
    times = []
    for k in range(repeat + 1):
        t = time.perf_counter()
        out = subprocess.run(cmd, check=False, cwd=cwd, env=env, capture_output=True, text=True)
        if k:
            times.append(time.perf_counter() - t)
        if out.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed (exit {out.returncode}):\n{out.stderr[-2000:]}")
    return statistics.median(times)
