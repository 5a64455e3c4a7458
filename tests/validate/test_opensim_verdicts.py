"""What OpenSim 4.6 does with the bad-input corpus, re-measured (the severities of
OSL802, OSL811, OSL812, OSL813, OSL814, OSL303, OSL905 and OSL911 are chosen from it; see
docs/validate.md).

The corpus is copied to ``tmp_path`` first: IK runs write their outputs there, never into
the repository. OpenSim runs in subprocesses (``tests/oracle_util.py``).
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import oracle
from tests.oracle_util import run_opensim

BAD = Path(__file__).resolve().parents[2] / "formats" / "bad"

# file -> what OpenSim's reader does: "error", "reads", or ("value", row, marker, axis, number)
TABLE_READS = {
    "trc_bom.trc": "error", "trc_utf16.trc": "error", "trc_space_separated.trc": "error",
    "trc_header_spaces.trc": "error", "trc_trailing_tabs.trc": "error", "trc_one_row_spaces.trc": "error",
    "trc_crlf.trc": "reads", "trc_latin1_name.trc": "reads", "trc_numframes_mismatch.trc": "reads",
    "trc_units_Meters.trc": "reads",                         # the table reads it; IK then fails (below)
    "trc_malformed_number.trc": ("value", 2, 0, 0, 12.3),   # '12.3.4' -> 12.3 (osimlite: missing)
    "trc_decimal_comma.trc": ("value", 4, 0, 1, 970.0),     # '970,5' -> 970
}
MODEL_LOADS = {"osim_utf16.osim": False, "osim_joint_loop.osim": True, "osim_body_cycle.osim": False,
               "osim_long_attribute.osim": True, "osim_long_name.osim": True, "osim_bom.osim": True,
               "osim_duplicate_coordinate.osim": True, "osim_body_in_components.osim": True,
               "osim_gcv_smoothing.osim": True}
# setup -> (IK run succeeds, motion file written)
IK_RUNS = {"setup_all_apply_false.xml": (True, True), "setup_all_weights_zero.xml": (False, False),
           "setup_output_folder_missing.xml": (True, False)}
# found by the model sweep (benchmarks/sweep_models.py): OpenSim loads these, so the validator warns only
MODEL_LOADS.update({"osim_latin1_undeclared.osim": True, "osim_inertia_not_pd.osim": True})

_SCRIPT = """
import os
out = {"table": {}, "model": {}, "storage": {}, "ik": {}}
for f in TABLE:
    try:
        t = osim.TimeSeriesTableVec3(f)
        out["table"][f] = {"rows": t.getNumRows(),
                           "cells": [[[t.getRowAtIndex(i)[j][k] for k in range(3)] for j in range(t.getNumColumns())]
                                     for i in range(t.getNumRows())]}
    except Exception as e:
        out["table"][f] = {"error": str(e)[:300]}
for f in MODELS:
    try:
        m = osim.Model(f)
        s = m.initSystem()
        m.realizeDynamics(s)
        out["model"][f] = {"ok": True}
    except Exception as e:
        out["model"][f] = {"ok": False, "error": str(e)[:300]}
s = osim.Storage("mot_no_indegrees.mot")
out["storage"]["mot_no_indegrees.mot"] = {"inDegrees": s.isInDegrees()}
for f, mot in IK:
    if os.path.exists(mot):
        os.remove(mot)
    try:
        ok = bool(osim.InverseKinematicsTool(f).run())
    except Exception as e:
        ok = False
    out["ik"][f] = {"ok": ok, "motion": os.path.exists(mot)}
print(json.dumps(out))
"""


def _motion(setup: Path) -> str:
    from osimlite.ik.setup import read_ik_setup
    s = read_ik_setup(setup)
    return str(s.output_path(s.output_motion_file))


@oracle
def test_opensim_reads_the_corpus_as_recorded(tmp_path):
    work = tmp_path / "bad"
    shutil.copytree(BAD, work)
    # a setup whose trial says Units=Meters: OpenSim's IK must fail ("unspecified units")
    meters = work / "setup_units_meters.xml"
    meters.write_text((work / "setup_all_apply_false.xml").read_text().replace("<apply>false</apply>",
                                                                               "<apply>true</apply>")
                      .replace("good/trial.trc", "trc_units_Meters.trc"))
    ik = {**IK_RUNS, meters.name: (False, False)}
    code = (f"TABLE = {json.dumps(list(TABLE_READS))}\nMODELS = {json.dumps(list(MODEL_LOADS))}\n"
            f"IK = {json.dumps([(f, _motion(work / f)) for f in ik])}\n" + _SCRIPT)
    got = run_opensim(code, cwd=work)
    for f, exp in TABLE_READS.items():
        g = got["table"][f]
        if exp == "error":
            assert "error" in g, f"{f}: OpenSim read it: {g}"
        elif exp == "reads":
            assert "error" not in g, f"{f}: {g}"
        else:
            _, r, j, k, v = exp
            assert "error" not in g, f"{f}: {g}"
            assert g["cells"][r][j][k] == pytest.approx(v, abs=1e-12), f"{f}: OpenSim read {g['cells'][r][j][k]}"
    for f, ok in MODEL_LOADS.items():
        assert got["model"][f]["ok"] == ok, f"{f}: {got['model'][f]}"
    assert got["storage"]["mot_no_indegrees.mot"]["inDegrees"] is False
    for f, (ok, motion) in ik.items():
        assert (got["ik"][f]["ok"], got["ik"][f]["motion"]) == (ok, motion), f"{f}: {got['ik'][f]}"


@oracle
def test_opensim_hangs_on_a_trc_without_rows(tmp_path):
    """OSL811 is an error because OpenSim's TRC reader does not return on this file."""
    f = tmp_path / "t.trc"
    shutil.copy(BAD / "trc_header_only.trc", f)
    code = f"import opensim as osim\nosim.TimeSeriesTableVec3({str(f)!r})\nprint('returned')\n"
    with pytest.raises(subprocess.TimeoutExpired):
        subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=20)
