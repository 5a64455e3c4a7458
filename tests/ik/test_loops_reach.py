"""A loop the markers drag out of reach, and one that never closes, against OpenSim 4.6.

``fixtures/models/reach_loop.osim``: a two-link arm holds a cart on a clamped slider by a
PointConstraint; the loop closes only while the cart is within 0.954 m. The cart's markers move on
to 1.3 m. Trial steps of the solver then ask for configurations with no closed loop; before issue
24 that stopped the run ("constraints cannot be satisfied (residual 0.0908 after 60 Newton steps)")
where OpenSim solves every frame. Now such a point is infeasible (J = +inf, the step is rejected).

Criteria: every frame solved, the loop closed to 1e-10 m, the objective never above OpenSim's (at
accuracy 1e-8) by more than 1e-9·(1 + J), coordinates within 0.05° / 0.05 mm of OpenSim's
(measured: ≤ 2e-5 m). A loop that cannot close anywhere fails in OpenSim at the first frame
("Unable to achieve required assembly error tolerance", required accuracy/10) and in osimlite with
an IKError naming the frame and that tolerance.
"""
from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

import osimlite
from osimlite.formats.storage import read_mot
from osimlite.formats.trc import TRCData, write_trc
from osimlite.ik.problem import IKError, build_problem
from osimlite.ik.tool import run_ik_setup
from osimlite.model.model import ROTATIONAL
from tests.conftest import FIXTURES, oracle
from tests.ik.test_loops import SETUP
from tests.oracle_util import run_opensim, run_opensim_ik

MODEL = FIXTURES / "models" / "reach_loop.osim"


def _trial(folder, reach_height: float | None = None):
    """21 frames: the cart from 0.3 m to 1.3 m (the arm's markers follow it to 0.9 m, then stay),
    2 mm noise; model (optionally with the cart's point moved to ``reach_height``), trc and setup
    written to ``folder``."""
    text = MODEL.read_text()
    model = osimlite.read_model(MODEL)
    n = 21
    t = np.linspace(0, 1, n)
    x = np.linspace(0.3, 1.3, n)
    pr = build_problem(model, TRCData.from_arrays(t, model.marker_names, np.zeros((n, len(model.markers), 3)),
                                                  units="m", rate=20))
    Z = np.tile(model.default_coordinates()[pr.free], (n, 1))
    Z[:, list(pr.free).index(model.coordinate_names.index("cart_x"))] = np.minimum(x, 0.9)
    X = model.marker_positions(pr.expand(Z)[0])
    X[:, :2, 0] += (x - np.minimum(x, 0.9))[:, None]       # the cart's markers go on beyond reach
    X += np.random.default_rng(1).normal(0, 0.002, X.shape)
    if reach_height is not None:
        text = text.replace("<location_body_1>0 0.3 0</location_body_1>",
                            f"<location_body_1>0 {reach_height} 0</location_body_1>")
    (folder / "reach_loop.osim").write_text(text)
    write_trc(folder / "reach.trc", TRCData.from_arrays(t, model.marker_names, X, units="m", rate=20))
    (folder / "setup.xml").write_text(re.sub("closed_chain.osim", "reach_loop.osim", SETUP)
                                      .replace("loops.trc", "reach.trc").replace("loops_ik.mot", "reach_ik.mot"))
    return model


def _solve(folder):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run_ik_setup(folder / "setup.xml", write=False)


def test_a_loop_dragged_out_of_reach_is_solved_on_every_frame(tmp_path):
    model = _trial(tmp_path)
    res = _solve(tmp_path)
    assert len(res.times) == 21 and not res.warnings
    pr = build_problem(model, tmp_path / "reach.trc", time_range=(0, 1))
    c, _ = pr.loops.residual(res.coordinates, False)
    assert np.abs(c).max() <= 1e-10
    cart = res.coordinate("cart_x")
    assert np.all(np.diff(cart) > 0) and cart.max() < np.sqrt(1 - 0.09)   # pulled to the edge of reach


def test_a_loop_that_never_closes_is_an_error_naming_frame_and_tolerance(tmp_path):
    _trial(tmp_path, reach_height=1.5)        # 1.5 m above the cart: out of the arm's reach (1 m)
    with pytest.raises(IKError, match=r"row 0 .*t = 0 s.*accuracy/10 = 1e-06 \(21 frame"):
        _solve(tmp_path)


@oracle
def test_a_loop_dragged_out_of_reach_matches_opensim(tmp_path):
    model = _trial(tmp_path)
    res = _solve(tmp_path)
    mot = tmp_path / "opensim.mot"
    run_opensim_ik(tmp_path / "setup.xml", tmp_path / "reach_loop.osim", tmp_path / "os", mot, accuracy=1e-8,
                   cwd=tmp_path)
    ref = read_mot(mot)
    rot = model.motion_types() == ROTATIONAL
    Q = ref[model.coordinate_names].to_numpy(float).copy()
    Q[:, rot] = np.deg2rad(Q[:, rot])
    pr = build_problem(model, tmp_path / "reach.trc", time_range=(0, 1))
    from osimlite.ik.solver import BatchSolver
    solver = BatchSolver(pr)
    frames = np.arange(len(Q))
    J_os = solver.objective(pr.expand(Q[:, pr.free])[0][:, pr.free], frames)
    J_us = solver.objective(res.coordinates[:, pr.free], frames)
    assert np.all(J_us <= J_os + 1e-9 * (1 + J_os)), (J_us - J_os).max()
    d = np.abs(res.coordinates - Q)
    for i, name in enumerate(model.coordinate_names):
        assert d[:, i].max() <= (np.deg2rad(0.05) if rot[i] else 5e-5), name


@oracle
def test_opensim_fails_too_when_the_loop_never_closes(tmp_path):
    _trial(tmp_path, reach_height=1.5)
    with pytest.raises(AssertionError, match="assembly error tolerance|InverseKinematicsTool Failed"):
        run_opensim(f"""
tool = osim.InverseKinematicsTool({str(tmp_path / 'setup.xml')!r})
model = osim.Model({str(tmp_path / 'reach_loop.osim')!r})
tool.setModel(model)
tool.run()
print(json.dumps({{"ok": True}}))
""", cwd=tmp_path)
