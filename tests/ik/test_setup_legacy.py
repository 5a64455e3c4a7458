"""Old spellings of an InverseKinematicsTool setup that OpenSim 4.6 still reads, read the same way.

OpenSim 4.6 maps ``<IKTool>`` (OpenSim 2.x) to InverseKinematicsTool (``Object::renameType`` in
RegisterTypes_osimTools.cpp), converts the 2.x ``<IKTrialSet>`` layout of versions ≤ 20201 and of
a root ``<IKTool>`` without ``<OpenSimDocument>`` (``InverseKinematicsTool::updateFromXMLNode``),
and reads the first element of a repeated property. Checked against OpenSim's getters (exact:
the same strings and numbers) and by solving.
"""
from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from osimlite.errors import ReadError
from osimlite.ik.setup import read_ik_setup
from osimlite.ik.tool import run_ik_setup
from tests.conftest import oracle
from tests.oracle_util import run_opensim

_TRIAL = re.compile(r"(\s*<marker_file>.*?</report_marker_locations>)", re.S)


def _variants(demo_dir) -> dict:
    """The demo setup rewritten as OpenSim 2.x wrote setups (and one property repeated)."""
    t = (demo_dir / "demo_walk_IK_Setup.xml").read_text()
    flat = (t.replace('Version="40000"', 'Version="20302"').replace("<InverseKinematicsTool", "<IKTool")
            .replace("</InverseKinematicsTool>", "</IKTool>"))
    m = _TRIAL.search(flat)
    trialset = (flat[:m.start()] + "\n\t\t<optimizer_algorithm>ipopt</optimizer_algorithm>\n\t\t<IKTrialSet><objects>"
                '<IKTrial name="t1">' + m.group(1) + "</IKTrial></objects></IKTrialSet>" + flat[m.end():])
    trialset = re.sub(r"\s*<(constraint_weight|accuracy)>[^<]*</\1>", "", trialset)
    out = {
        "ik_20302": flat,                                                     # 2.x tag, flat properties
        "ik_20201": trialset.replace('Version="20302"', 'Version="20201"'),   # 2.x trial set, converted
        "ik_root": re.sub(r"<OpenSimDocument[^>]*>|</OpenSimDocument>", "", trialset),  # no document: 10500
        "ik_20201_own": trialset.replace('Version="20302"', 'Version="20201"').replace(
            "<optimizer_algorithm>", "<accuracy>1e-06</accuracy><constraint_weight>5</constraint_weight>"
            "<optimizer_algorithm>"),                                         # the tool's own win
        "ik_twice": t.replace("<accuracy>1e-05</accuracy>", "<accuracy>1e-06</accuracy><accuracy>1e-03</accuracy>"),
    }
    paths = {}
    for k, v in out.items():
        p = demo_dir / f"{k}.xml"
        p.write_text(v.replace("demo_walk_ik.mot", f"{k}.mot"))
        paths[k] = p
    return paths


EXPECTED = {   # (version, accuracy, constraint_weight) as OpenSim 4.6 reads them (measured)
    "ik_20302": (20302, 1e-5, np.inf), "ik_20201": (20201, 1e-4, 20.0), "ik_root": (10500, 1e-5, 20.0),
    "ik_20201_own": (20201, 1e-6, 5.0), "ik_twice": (40000, 1e-6, np.inf),
}


def test_old_spellings_read_as_opensim_reads_them(demo_dir):
    for k, p in _variants(demo_dir).items():
        s = read_ik_setup(p)
        assert (s.version, s.accuracy, s.constraint_weight) == EXPECTED[k], k
        assert s.marker_file == "demo_walk.trc" and s.output_motion_file == f"{k}.mot", k
        assert s.time_range == (0.0, 1.2) and len(s.marker_tasks) == 35 and s.name == "demo_walk", k


def test_2x_tool_solves_as_the_4x_setup(demo_dir):
    paths = _variants(demo_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = run_ik_setup(demo_dir / "demo_walk_IK_Setup.xml", write=False)
        got = run_ik_setup(paths["ik_20302"], write=False)
    np.testing.assert_array_equal(got.coordinates, ref.coordinates)


def test_2x_tool_without_a_trial_is_refused_with_opensims_reason(demo_dir):
    p = _variants(demo_dir)["ik_20201"]
    p.write_text(re.sub(r"<IKTrialSet>.*</IKTrialSet>", "", p.read_text(), flags=re.S))
    with pytest.raises(ReadError, match="IKTrialSet"):
        read_ik_setup(p)


ORACLE = """
out = {{}}
for k, p in {paths!r}.items():
    t = osim.InverseKinematicsTool(p)
    out[k] = [t.get_accuracy(), t.get_constraint_weight(), t.get_marker_file(), t.getOutputMotionFileName(),
              t.getStartTime(), t.getEndTime(), t.get_IKTaskSet().getSize(), t.getName()]
print(json.dumps(out))
"""


@oracle
def test_old_spellings_match_opensims_reading(demo_dir):
    paths = _variants(demo_dir)
    got = run_opensim(ORACLE.format(paths={k: str(p) for k, p in paths.items()}), cwd=demo_dir)
    for k, p in paths.items():
        s = read_ik_setup(p)
        assert got[k] == [s.accuracy, s.constraint_weight, s.marker_file, s.output_motion_file, *s.time_range,
                          len(s.marker_tasks), s.name], k
