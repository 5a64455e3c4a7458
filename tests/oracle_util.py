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


IK_SCRIPT = """
tool = osim.InverseKinematicsTool({setup!r})
model = osim.Model({model!r})
tool.setModel(model)
if {accuracy!r} is not None:
    tool.set_accuracy({accuracy!r})
tool.setResultsDir({out!r})
tool.setOutputMotionFileName({mot!r})
tool.run()
print(json.dumps({{"ok": True}}))
"""


def run_opensim_ik(setup, model, out_dir, mot, accuracy=None, cwd=None) -> None:
    """OpenSim's InverseKinematicsTool on ``setup`` with ``model`` (at ``accuracy``, or the
    setup's), writing the motion to ``mot`` and the .sto files to ``out_dir``."""
    run_opensim(IK_SCRIPT.format(setup=str(setup), model=str(model), accuracy=accuracy, out=str(out_dir),
                                 mot=str(mot)), cwd=cwd, timeout=900)
