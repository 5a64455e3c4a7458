"""benchmarks/sweep_models.py, the model-collection sweep a lab runs on its own models."""
from __future__ import annotations

import json
import subprocess
import sys

from tests.conftest import FIXTURES, REPO

SCRIPT = REPO / "benchmarks" / "sweep_models.py"


def _sweep(tmp_path, *paths, extra=()):
    out = tmp_path / "rows.json"
    md = tmp_path / "table.md"
    proc = subprocess.run([sys.executable, str(SCRIPT), *map(str, paths), "--poses", "2", "--json", str(out),
                           "--markdown", str(md), *extra], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = {r["file"]: r for r in json.loads(out.read_text())}
    assert md.read_text() == proc.stdout
    return rows


def test_sweep_sorts_models_into_categories(tmp_path):
    good = FIXTURES / "models" / "legacy_30501.osim"
    bad = tmp_path / "mystery.osim"        # a joint type neither OpenSim nor osimlite knows
    bad.write_text((FIXTURES / "models" / "all_joints.osim").read_text().replace("PinJoint", "MysteryJoint"))
    rows = _sweep(tmp_path, good, bad)
    g, b = rows["legacy_30501.osim"], rows["mystery.osim"]
    assert g["osimlite"] == "yes" and g["roundtrip"] == "same bytes" and g["validator"] in ("ok", "warn")
    if g["opensim"] != "n/a":             # OpenSim installed: FK compared at the default + 2 random poses
        assert g["opensim"] == "yes" and g["fk_error"] <= 1e-9 and g["category"] == "ok"
        assert b["category"] == "opensim-fails"
    else:
        assert g["category"] == "ok" and g["fk_error"] is None
        assert b["category"] == "refused"
    assert b["osimlite"] == "refused" and b["validator"] == "error"
