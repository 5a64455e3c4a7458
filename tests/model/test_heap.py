"""model/heap.py: glibc's M_TOP_PAD is set once per process by the first Kinematics, and not at
all when switched off (OSIMLITE_HEAP_PAD=0) or when the user set MALLOC_TOP_PAD_ (each case in a
fresh interpreter, since the setting is per process)."""
from __future__ import annotations

import ctypes
import os
import subprocess
import sys

import pytest

SCRIPT = ("import osimlite.model.heap as h; from osimlite import demo, read_model; "
          "read_model(demo.DEMO_DIR / 'demo_true.osim').kinematics; print(h._applied, h.pad_heap())")


def _run(**env):
    e = {k: v for k, v in os.environ.items() if k not in ("MALLOC_TOP_PAD_", "OSIMLITE_HEAP_PAD")}
    e.update(env)
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=e, capture_output=True, text=True, check=True)
    return out.stdout.split()


def _glibc() -> bool:
    try:
        return sys.platform.startswith("linux") and hasattr(ctypes.CDLL(None), "gnu_get_libc_version")
    except OSError:
        return False


@pytest.mark.skipif(not _glibc(), reason="glibc only")
def test_pad_set_once_by_kinematics():
    assert _run() == ["True", "True"]


def test_pad_off_when_disabled_or_user_set():
    assert _run(OSIMLITE_HEAP_PAD="0") == ["False", "False"]
    assert _run(MALLOC_TOP_PAD_="1048576") == ["False", "False"]


FAULTS = """
import resource, sys
import numpy as np
from osimlite.model import heap
heap.pad_heap()   # first thing: before any large block was freed (glibc's mmap threshold still 128 KiB)
from osimlite import demo, read_model
m = read_model(demo.DEMO_DIR / 'demo_true.osim')
kin = m.kinematics
Q = np.tile(m.default_coordinates(), (3000, 1)) + np.random.default_rng(0).normal(0, 0.1, (3000, m.n_coordinates))
for _ in range(3):
    kin.evaluate(Q, twists=True)
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    kin.evaluate(Q, twists=True)
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / 20)
"""


@pytest.mark.skipif(not _glibc(), reason="glibc only")
def test_pad_stops_page_faults_whatever_the_process_history():
    """The point of the pad: repeated FK with twists of 3000 frames faults no page back in, even
    when the pad is set before any large free (setting M_TOP_PAD alone then froze the mmap
    threshold at 128 KiB and doubled the faults; measured 10071 vs 5197 per call without the
    threshold, on marker positions; with FK frames last those fault ~76 times per call without
    the pad, evaluate with twists ~2400)."""
    def faults(**env):
        e = {k: v for k, v in os.environ.items() if k not in ("MALLOC_TOP_PAD_", "OSIMLITE_HEAP_PAD")}
        e.update(env)
        out = subprocess.run([sys.executable, "-c", FAULTS], env=e, capture_output=True, text=True, check=True)
        return float(out.stdout.split()[-1])
    off, on = faults(OSIMLITE_HEAP_PAD="0"), faults()
    assert off > 100, f"expected page faults without the pad (the test's premise), got {off}"
    assert on <= 0.05 * off, f"expected the pad to remove the page faults, got {on} per call vs {off} without"
