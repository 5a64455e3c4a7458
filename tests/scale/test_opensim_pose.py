"""MarkerPlacer's static pose as OpenSim computes it (``osimlite/scale/opensim_pose.py``): Simbody's
Assembler and L-BFGS / L-BFGS-B at accuracy 1e-4 from the default pose, against OpenSim 4.6's own output.

Tolerances: on the shared gait2392 subject01 case (OpenSim's ScaleTool output), the static pose
within 0.05° (measured 0.0008°) and 0.05 mm (measured 0.002 mm) of OpenSim's ``static_pose.mot``, the
placed markers within 0.5 mm (measured 0.010 mm) of OpenSim's ``scaled_placed.osim``, the IK objective
no higher than at OpenSim's pose (+1e-6 relative: the early-stopped iterate is sensitive to round-off
at that level); on frames of Price S01 (OpenSim's InverseKinematicsSolver at accuracy 1e-4 from the
default pose, oracle; L-BFGS, and L-BFGS-B ending on a bound) 1e-6° (measured ≤ 1e-8°); the shared case with every coordinate clamped
(L-BFGS-B; OpenSim's solver at its default accuracy, oracle) 1e-4° (measured 3e-6°).
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from osimlite.formats.markers import read_markers
from osimlite.formats.osim import read_model
from osimlite.formats.storage import read_mot
from osimlite.formats.trc import TRCData, write_trc
from osimlite.ik.problem import CoordinateTask, build_problem
from osimlite.scale.opensim_pose import assemble_like_opensim, emulation_applies, opensim_static_pose
from osimlite.scale.simbody_optimizers import _mcsrch, lbfgs, lbfgsb
from osimlite.scale.placer import place_markers
from osimlite.scale.setup import read_scale_setup
from tests.conftest import SHARED, oracle, requires_shared
from tests.oracle_util import run_opensim

CASE = SHARED / "opensim-scale" / "gait2392_subject01"
REF = CASE / "reference" / "opensim-4.6"


# ---------------------------------------------------------------- the optimizer itself
def _quadratic(A, b):
    def fun(x):
        return 0.5 * x @ A @ x - b @ x, A @ x - b
    return fun


def test_line_search_returns_a_strong_wolfe_step():
    A = np.diag([1.0, 10.0, 100.0])
    fun = _quadratic(A, np.ones(3))
    x0 = np.zeros(3)
    f0, g0 = fun(x0)
    s = -g0
    x, f, g, stp, nfev = _mcsrch(fun, x0, f0, g0, s, 1.0, 1e-14)
    assert f <= f0 + 1e-4 * stp * (g0 @ s)            # sufficient decrease (ftol 1e-4)
    assert abs(g @ s) <= 0.9 * abs(g0 @ s)              # curvature (gtol 0.9)
    assert np.allclose(x, x0 + stp * s)


def test_lbfgs_stops_at_the_scaled_gradient_test():
    rng = np.random.default_rng(2)
    M = rng.standard_normal((6, 6))
    A = M @ M.T + 6 * np.eye(6)
    b = rng.standard_normal(6)
    fun = _quadratic(A, b)
    for eps in (1e-3, 1e-8):
        x, f, it, status = lbfgs(fun, np.zeros(6), eps)
        g = A @ x - b
        assert status == "converged" and it > 0
        assert np.max(np.abs(g) * np.maximum(1, np.abs(x))) / max(0.1, abs(f)) <= eps
    # looser accuracy: fewer iterations, and a start that passes is returned unchanged
    assert lbfgs(fun, np.zeros(6), 1e-3)[2] < lbfgs(fun, np.zeros(6), 1e-8)[2]
    xs = np.linalg.solve(A, b)
    x, f, it, status = lbfgs(fun, xs, 1e-8)
    assert it == 0 and status == "converged at start" and np.array_equal(x, xs)


def test_lbfgsb_stops_on_a_bound_and_on_the_projected_gradient():
    A = np.diag([1.0, 4.0, 9.0])
    b = np.array([2.0, -1.0, 0.5])
    fun = _quadratic(A, b)                  # optimum (2, -0.25, 0.0556)
    lo, hi = np.array([-np.inf, 0.0, -1.0]), np.array([1.0, np.inf, 1.0])
    x, f, it, status = lbfgsb(fun, np.full(3, 0.5), lo, hi, 1e-10)
    assert status.startswith("converged") and it > 0
    assert x[0] == 1.0 and x[1] == 0.0      # on the bounds, exactly
    assert abs(x[2] - 0.5 / 9) < 1e-6
    # a start outside the box is projected first, and a bounded optimum is found from it
    x2, *_ = lbfgsb(fun, np.array([5.0, -3.0, 0.0]), lo, hi, 1e-10)
    assert x2[0] == 1.0 and x2[1] == 0.0


# ---------------------------------------------------------------- OpenSim's MarkerPlacer, gait2392 subject01
def _pose(mot, model) -> np.ndarray:
    df = read_mot(mot)
    col = {c.split("/")[-2]: c for c in df.columns if c.endswith("/value")}
    return np.array([df[col[c]].iloc[0] for c in model.coordinate_names])


@pytest.fixture(scope="module")
def placed():
    """MarkerPlacer on OpenSim's own scaled model: osimlite's default (OpenSim's iteration) and exact."""
    setup = read_scale_setup(CASE / "scale_setup.xml")
    model = read_model(REF / "scaled_only.osim")
    trc = read_markers(CASE / "subject01_static.trc")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return (model, setup.marker_placer, place_markers(model, trc, setup.marker_placer),
                place_markers(model, trc, setup.marker_placer, exact=True))


@requires_shared
def test_static_pose_equals_opensims_marker_placer(placed):
    model, mp, pl, ex = placed
    q_ref = _pose(REF / "static_pose.mot", model)
    rot = model.motion_types() == 1
    assert pl.method == "opensim" and pl.emulation.status == "converged" and pl.emulation.iterations > 50
    dq = np.abs(pl.pose - q_ref)
    assert np.degrees(dq[rot]).max() <= 0.05 and dq[~rot].max() <= 5e-5
    # the exact optimum is what OpenSim does *not* reach: 0.6° away (so the comparison discriminates)
    assert ex.method == "exact" and np.degrees(np.abs(ex.pose - q_ref)[rot]).max() > 0.3
    # objectives: OpenSim's early stop is above the optimum; ours is that, not higher than OpenSim's
    assert ex.objective < pl.objective <= pl.exact_objective * 1.001
    assert math.isclose(pl.exact_objective, ex.objective, rel_tol=1e-12)
    # OpenSim's log: total squared error = 0.04307191984214409 (the J of its pose, re-evaluated here)
    assert abs(pl.total_squared_error / 0.04307191984214409 - 1) <= 2e-4
    assert "reproduced" in pl.pose_line() and repr(pl.exact_objective) in pl.pose_line()
    trc = read_markers(CASE / "subject01_static.trc")
    from osimlite.scale.placer import averaged_rows
    row = averaged_rows(trc, *mp.time_range)
    tasks = [CoordinateTask(t.name, t.weight, t.value_type, t.value) for t in mp.coordinate_tasks if t.apply]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pr = build_problem(model, TRCData.from_arrays([0.0], trc.marker_names, row[None], units="m"),
                           mp.marker_weights(), tasks)
    from osimlite.scale.opensim_pose import _Goal
    goal = _Goal(pr, 0)
    j_opensim, _ = goal(q_ref[goal.free])
    assert pl.objective <= j_opensim * (1 + 1e-6)


@requires_shared
def test_placed_markers_equal_opensims(placed):
    _, _, pl, ex = placed
    theirs = {m.name: m.location for m in read_model(REF / "scaled_placed.osim").markers}
    ours = max(float(np.max(np.abs(m.location - theirs[m.name]))) for m in pl.model.markers)
    exact = max(float(np.max(np.abs(m.location - theirs[m.name]))) for m in ex.model.markers)
    assert ours <= 5e-4      # measured 1.0e-5 m
    assert exact > 5e-3      # the exact pose places them up to 9 mm away


# ---------------------------------------------------------------- clamped coordinates; where OpenSim uses IPOPT
def _clamped_copy(src, dst, names=None):
    """``src`` with every coordinate (or ``names``) clamped to its range, written to ``dst``."""
    import re

    def repl(mo):
        blk = mo.group(0)
        if names is None or re.search(r'<Coordinate name="([^"]+)"', blk).group(1) in names:
            blk = blk.replace("<clamped>false</clamped>", "<clamped>true</clamped>")
        return blk
    dst.write_text(re.sub(r'<Coordinate name="[^"]+">.*?</Coordinate>', repl, src.read_text(), flags=re.S))
    return dst


@requires_shared
def test_clamped_coordinates_take_lbfgsb_and_constraints_are_refused(placed, tmp_path):
    model, mp, _, _ = placed
    trc = read_markers(CASE / "subject01_static.trc")
    obs = trc.positions[0]
    clamped = read_model(_clamped_copy(REF / "scaled_only.osim", tmp_path / "c.osim", {"knee_angle_r"}))
    locked = model.copy()
    locked.coordinates[locked.coordinate_index("knee_angle_l")].locked = True
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = opensim_static_pose(clamped, trc.marker_names, obs, mp.marker_weights())
        assert res.optimizer == "L-BFGS-B" and res.status.startswith("converged")
        assert opensim_static_pose(model, trc.marker_names, obs, mp.marker_weights()).optimizer == "L-BFGS"
        pr = build_problem(locked, TRCData.from_arrays([0.0], trc.marker_names, obs[None], units="m"))
        assert "IPOPT" in emulation_applies(pr) and "knee_angle_l" in emulation_applies(pr)
        assert assemble_like_opensim(pr) is None
        # with a coordinate task the locked coordinate is a removed variable (lockQ): L-BFGS again
        assert emulation_applies(pr, [CoordinateTask("knee_angle_l", 1.0)]) is None
        pl = place_markers(locked, trc, mp)
    assert pl.method == "exact" and "IPOPT" in pl.note and "does not reproduce" in pl.pose_line()
    assert pl.emulation is None and np.array_equal(pl.pose, pl.exact_pose)


@oracle
@requires_shared
def test_clamped_model_equals_opensims_solver(placed, tmp_path):
    """The shared case with every coordinate clamped (as opensim-core's testScale gait2354 is):
    OpenSim's InverseKinematicsSolver (L-BFGS-B) at the AssemblySolver's default accuracy."""
    _, mp, _, _ = placed
    mf = _clamped_copy(REF / "scaled_only.osim", tmp_path / "clamped.osim")
    model = read_model(mf)
    from osimlite.scale.placer import averaged_rows
    trc = read_markers(CASE / "subject01_static.trc")
    row = averaged_rows(trc, *mp.time_range)
    write_trc(tmp_path / "avg.trc", TRCData.from_arrays([1.0, 1.1], trc.marker_names, np.stack([row, row]), units="m"))
    back = read_markers(tmp_path / "avg.trc")
    tasks = [CoordinateTask(t.name, t.weight, t.value_type, t.value) for t in mp.coordinate_tasks if t.apply]
    weights = mp.marker_weights()
    q_os = np.array(run_opensim(f"""
        model = osim.Model({str(mf)!r})
        s = model.initSystem()
        mw = osim.SetMarkerWeights()
        for n, w in {list(weights.items())!r}:
            mw.cloneAndAppend(osim.MarkerWeight(n, w))
        crefs = osim.SimTKArrayCoordinateReference()
        for n, w, vt, v in {[(t.name, t.weight, t.value_type, t.value) for t in tasks]!r}:
            val = model.getCoordinateSet().get(n).getValue(s) if vt == "default_value" else v
            c = osim.CoordinateReference(n, osim.Constant(val))
            c.setWeight(w)
            crefs.push_back(c)
        ik = osim.InverseKinematicsSolver(model, osim.MarkersReference({str(tmp_path / 'avg.trc')!r}, mw), crefs,
                                          float("inf"))
        s.setTime(1.0)
        ik.assemble(s)
        cs = model.getCoordinateSet()
        print(json.dumps([cs.get(i).getValue(s) for i in range(cs.getSize())]))
    """))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = opensim_static_pose(model, back.marker_names, back.positions[0], weights, tasks)
    rot = model.motion_types() == 1
    dq = np.abs(res.q - q_os)
    assert res.optimizer == "L-BFGS-B"
    assert np.degrees(dq[rot]).max() <= 1e-4 and dq[~rot].max() <= 1e-6    # measured 3.3e-6 deg, 2e-9 m


def test_command_line_flag():
    from osimlite.scale.__main__ import build_parser
    assert build_parser().parse_args(["s.xml", "--exact-pose"]).exact_pose
    assert not build_parser().parse_args(["s.xml"]).exact_pose


# ---------------------------------------------------------------- OpenSim's InverseKinematicsSolver at 1e-4
@oracle
@requires_shared
def test_price_frames_equal_opensims_solver_at_accuracy_1e4(tmp_path):
    """Frames of Price S01 (manual model, its IK setup's marker weights) solved by OpenSim's
    InverseKinematicsSolver.assemble at the AssemblySolver's default accuracy from the default pose:
    L-BFGS on the model as it is, L-BFGS-B with four coordinates clamped to narrow ranges (the
    frame's pose ends on a bound)."""
    import re
    from osimlite.ik.result import solve_ik
    from osimlite.ik.setup import read_ik_setup
    S = SHARED / "price2019" / "S01"
    setup = read_ik_setup(S / "ik_setup" / "S01_PSF_T06_IK_Settings.xml")
    manual = S / "models" / "S01_RRA_Model_newmass.osim"
    narrow = {"mtp_angle_r": (-0.05, 0.05), "mtp_angle_l": (-0.05, 0.05), "subtalar_angle_r": (-0.1, 0.1),
              "hip_rotation_l": (-0.05, 0.3)}

    def clamp(mo):
        blk = mo.group(0)
        name = re.search(r'<Coordinate name="([^"]+)"', blk).group(1)
        if name in narrow:
            blk = blk.replace("<clamped>false</clamped>", "<clamped>true</clamped>")
            blk = re.sub(r"<range>[^<]*</range>", "<range>%r %r</range>" % narrow[name], blk)
        return blk
    clamped = tmp_path / "narrow.osim"
    clamped.write_text(re.sub(r'<Coordinate name="[^"]+">.*?</Coordinate>', clamp, manual.read_text(), flags=re.S))
    trc = read_markers(S / "trc" / "S01_PSF_T06.trc")
    weights = {t.name: t.weight for t in setup.marker_tasks if t.apply}
    cases = []
    for model_file, fr in ((manual, 103), (manual, 300), (clamped, 400)):
        one = TRCData.from_arrays([1.0, 1.1], trc.marker_names, np.stack([trc.positions[fr]] * 2), units="m")
        f = tmp_path / f"{model_file.stem}_{fr}.trc"
        write_trc(f, one)
        cases.append((str(model_file), str(f)))
    q_os = run_opensim(f"""
        out = []
        for mf, f in {cases!r}:
            model = osim.Model(mf)
            s = model.initSystem()
            mw = osim.SetMarkerWeights()
            for n, w in {list(weights.items())!r}:
                mw.cloneAndAppend(osim.MarkerWeight(n, w))
            ik = osim.InverseKinematicsSolver(model, osim.MarkersReference(f, mw),
                                              osim.SimTKArrayCoordinateReference(), float("inf"))
            s.setTime(1.0)
            ik.assemble(s)
            cs = model.getCoordinateSet()
            out.append([cs.get(i).getValue(s) for i in range(cs.getSize())])
        print(json.dumps(out))
    """)
    for (mf, f), q in zip(cases, q_os):
        model = read_model(mf)
        rot = model.motion_types() == 1
        back = read_markers(f)     # the values OpenSim read
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = opensim_static_pose(model, back.marker_names, back.positions[0], weights)
            ex = solve_ik(model, TRCData.from_arrays([1.0], back.marker_names, back.positions[:1], units="m"), weights)
        dq = np.abs(res.q - np.array(q))
        assert np.degrees(dq[rot]).max() <= 1e-6 and dq[~rot].max() <= 1e-8, f   # measured <= 1e-8 deg
        # and the exact optimum is degrees away (mtp angles): the test discriminates
        assert np.degrees(np.abs(ex.coordinates[0] - np.array(q))[rot]).max() > 1.0
        if mf == str(clamped):
            lo, hi = np.array([c.range for c in model.coordinates]).T
            assert res.optimizer == "L-BFGS-B" and np.any((res.q == lo) | (res.q == hi))
        else:
            assert res.optimizer == "L-BFGS"
