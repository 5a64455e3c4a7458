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


def test_scale_setup_file_in_a_refinement_setup(tmp_path):
    d = tmp_path / "subject01"
    shutil.copytree(SHARED / "opensim-models" / "gait2392_simbody", d, ignore=shutil.ignore_patterns("reference"))
    (d / "refine.xml").write_text(
        '<?xml version="1.0" encoding="UTF-8"?>\n<OpenSimDocument Version="40000">\n'
        '\t<MarkerRefinementTool name="subject01">\n'
        "\t\t<scale_setup_file>subject01_Setup_Scale.xml</scale_setup_file>\n"
        "\t\t<subject>.</subject>\n\t\t<n_fit_trials>1</n_fit_trials>\n"
        "\t\t<output_model_file>subject01_refined.osim</output_model_file>\n"
        "\t\t<report_file>subject01_refine_report.json</report_file>\n"
        "\t</MarkerRefinementTool>\n</OpenSimDocument>\n")
    p = subprocess.run([sys.executable, "-m", "osimlite.refine", str(d / "refine.xml"), "-q"], cwd=tmp_path,
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    rep = json.loads((d / "subject01_refine_report.json").read_text())
    assert rep["settings"]["scale"]["static_pose"]["worst_marker"] == "Top.Head"
    assert (d / "reference" / "opensim-4.6" / "subject01_simbody.osim").exists()
    # a missing scale setup is a clear error naming the line
    (d / "refine.xml").write_text((d / "refine.xml").read_text().replace("subject01_Setup_Scale.xml", "nope.xml"))
    p = subprocess.run([sys.executable, "-m", "osimlite.refine", str(d / "refine.xml"), "-q"], cwd=tmp_path,
                       capture_output=True, text=True)
    assert p.returncode == 2 and "refine.xml:4" in p.stderr and "nope.xml" in p.stderr and "Traceback" not in p.stderr
