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
