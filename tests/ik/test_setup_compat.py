"""InverseKinematicsTool setups as labs write them, against OpenSim 4.6.

Tolerances: coordinates within 2e-3 degrees (2e-6 m) of OpenSim run at accuracy 1e-8 (both
solve the same problem to their optimum; the margin covers OpenSim's stopping rule); frame
times to 1e-8 s (the .mot prints 8 decimals).
"""
from __future__ import annotations

import re
import warnings

import numpy as np

from osimlite.formats.storage import read_mot, write_mot
from osimlite.ik.setup import read_ik_setup
from osimlite.ik.tool import run_ik_setup
from tests.conftest import SHARED, oracle, requires_shared
from tests.oracle_util import run_opensim_ik



def _solve(setup):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run_ik_setup(setup, write=False).to_dataframe()


def test_empty_time_range_reads_as_the_default_range(demo_dir):
    setup = demo_dir / "demo_walk_IK_Setup.xml"
    setup.write_text(re.sub(r"<time_range>[^<]*</time_range>", "<time_range />", setup.read_text()))
    assert read_ik_setup(setup).time_range is None  # as a missing element (OpenSim: both mean -Inf..2)


@requires_shared
def test_empty_time_range_solves_every_frame_as_opensim():
    """leg39: ``<time_range />``; OpenSim solved all 14 frames (all before 2 s)."""
    case = SHARED / "opensim-pipelines" / "leg39_swing"
    got = _solve(case / "ik_setup.xml")
    ref = read_mot(case / "ref_tight" / "trial_ik.mot")
    np.testing.assert_allclose(got["time"], ref["time"], rtol=0, atol=1e-8)
    for c in ref.columns[1:]:
        np.testing.assert_allclose(got[c], ref[c], rtol=0, atol=2e-3, err_msg=c)


def _split_taskset(setup):
    """Move the setup's IKTaskSet to tasks.xml, leaving ``<IKTaskSet file="tasks.xml"/>``."""
    text = setup.read_text()
    m = re.search(r"<IKTaskSet.*?</IKTaskSet>", text, re.DOTALL)
    (setup.parent / "tasks.xml").write_text('<?xml version="1.0" encoding="UTF-8" ?>\n'
                                            f'<OpenSimDocument Version="40000">\n{m.group(0)}\n</OpenSimDocument>\n')
    setup.write_text(text[:m.start()] + '<IKTaskSet file="tasks.xml"/>' + text[m.end():])


@oracle
def test_taskset_file_and_from_file_task_match_opensim(demo_dir):
    """Tasks in a separate file, one of them a from_file coordinate task reading a .mot whose
    knee angle is 8 degrees off the markers' (so that the task changes the answer)."""
    setup = demo_dir / "demo_walk_IK_Setup.xml"
    base = _solve(setup)
    target = base.copy()
    target["knee_angle_r"] = target["knee_angle_r"] + 8.0
    write_mot(demo_dir / "coords.mot", target)
    text = setup.read_text().replace("<coordinate_file>Unassigned</coordinate_file>",
                                     "<coordinate_file>coords.mot</coordinate_file>")
    task = ("<IKCoordinateTask name=\"knee_angle_r\"><apply>true</apply><weight>5</weight>"
            "<value_type>from_file</value_type></IKCoordinateTask>")
    text = text.replace("</objects>", task + "</objects>", 1)
    setup.write_text(text)
    _split_taskset(setup)
    assert "IKCoordinateTask" not in setup.read_text()
    got = _solve(setup)
    assert np.abs(got["knee_angle_r"] - base["knee_angle_r"]).max() > 0.5  # the task pulls the knee
    run_opensim_ik(setup, demo_dir / "demo_manual.osim", demo_dir / "osim_out", demo_dir / "opensim_ik.mot",
                   accuracy=1e-8, cwd=demo_dir)
    ref = read_mot(demo_dir / "opensim_ik.mot")
    np.testing.assert_allclose(got["time"], ref["time"], rtol=0, atol=1e-8)
    for c in ref.columns[1:]:
        np.testing.assert_allclose(got[c], ref[c], rtol=0, atol=2e-3, err_msg=c)
