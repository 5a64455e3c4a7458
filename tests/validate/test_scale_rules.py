"""The validator on ScaleTool setups: the Scale tool's own checks, as findings."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

from tests.conftest import SHARED, requires_shared

CASE = SHARED / "opensim-scale" / "gait2392_subject01"
pytestmark = requires_shared


def _validate(*args):
    p = subprocess.run([sys.executable, "-m", "osimlite.validate", *map(str, args), "--format", "json"],
                       capture_output=True, text=True)
    return p.returncode, json.loads(p.stdout)


def _findings(out):
    return out["findings"] if isinstance(out, dict) else out


def test_clean_scale_setup(tmp_path):
    rc, out = _validate(CASE / "scale_setup.xml")
    f = _findings(out)
    # OpenSim's tutorial setup scales patella bodies gait2392 lacks: a warning a lab would act on
    assert rc == 0 and sorted(x["rule"] for x in f) == ["OSL957", "OSL957"]


def test_broken_scale_setup_every_fault(tmp_path):
    d = tmp_path / "case"
    shutil.copytree(CASE, d, ignore=shutil.ignore_patterns("reference"))
    s = d / "scale_setup.xml"
    t = s.read_text().replace("<mass>      72.60000000 </mass>", "<mass>-3</mass>")
    t = t.replace('<IKCoordinateTask name="mtp_angle_l">', '<IKCoordinateTask name="mtp_angel_l">')
    t = t.replace("<markers> R.Heel R.Toe.Tip </markers>", "<markers> R.Heel R.Toe.Tipp </markers>")
    s.write_text(t)
    rc, out = _validate(s)
    rules = sorted(x["rule"] for x in _findings(out))
    assert rc == 1
    assert {"OSL953", "OSL959", "OSL954"} <= set(rules), rules
    tip = [x for x in _findings(out) if x["rule"] == "OSL954"][0]
    assert "R.Toe.Tipp" in tip["message"] and "did you mean 'R.Toe.Tip'" in tip["message"] and tip["line"]
