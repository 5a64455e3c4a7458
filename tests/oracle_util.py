"""Run OpenSim (the oracle) in a subprocess: a failed load can crash the interpreter."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap


def run_opensim(script: str, cwd=None, timeout: float = 600) -> dict:
    """Run ``script`` in a fresh Python with ``opensim`` imported; it must print one JSON object last.

    Returns the decoded object. Raises AssertionError with OpenSim's output on failure.
    """
    code = "import json, sys\nimport opensim as osim\n" + textwrap.dedent(script)
    proc = subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)
    if proc.returncode != 0:
        raise AssertionError(f"OpenSim subprocess failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{") or ln.startswith("[")]
    if not lines:
        raise AssertionError(f"OpenSim subprocess printed no JSON:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1])
