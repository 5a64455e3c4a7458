"""Scale, place and refine in one command (``refine --subject DIR --scale SETUP``) on the
opensim-models gait2392 subject01 pipeline: the Scale tool's outputs as it writes them, then the
subject mode on the placed model, one report with the scale factors and the static-pose error."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np

from osimlite.formats.osim import read_model
from tests.conftest import SHARED, requires_shared

pytestmark = requires_shared


def test_scale_then_refine(tmp_path):
    d = tmp_path / "subject01"
    shutil.copytree(SHARED / "opensim-models" / "gait2392_simbody", d, ignore=shutil.ignore_patterns("reference"))
    p = subprocess.run([sys.executable, "-m", "osimlite.refine", "--subject", str(d), "--scale",
                        str(d / "subject01_Setup_Scale.xml"), "--n-fit", "1", "-q"], cwd=tmp_path,
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    out = d / "reference" / "opensim-4.6"
    placed = read_model(out / "subject01_simbody.osim")          # the Scale setup's own outputs
    assert (out / "subject01_scaledOnly.osim").exists() and (out / "subject01_scaleSet_applied.xml").exists()
    refined = read_model(tmp_path / "subject01_simbody_refined.osim")
    rep = json.loads((tmp_path / "subject01_simbody_refine_report.json").read_text())
    sc = rep["settings"]["scale"]
    assert abs(sc["factors"]["pelvis"][0] - 1.0245770378331935) < 1e-12
    assert sc["static_pose"]["worst_marker"] == "Top.Head" and 30 < sc["static_pose"]["rms_mm"] < 40
    assert rep["scale_setup_file"].endswith("subject01_Setup_Scale.xml")
    # the refined model is the placed model with markers moved: same bodies and frames
    q = placed.default_coordinates()
    assert np.max(np.abs(refined.body_transforms(q) - placed.body_transforms(q))) == 0.0
    assert refined.marker_names == placed.marker_names
    assert rep["after"][0]["rms_mm"] < rep["before"][0]["rms_mm"]
    text = (tmp_path / "subject01_simbody_refine_report.txt").read_text()
    assert "fitted trials" in text
    log = (tmp_path / "subject01_simbody_refine.log").read_text()
    assert log.startswith("scale (") and "static pose (t = 1 s)" in log
