"""IK with a finite constraint weight: the model's constraints as the penalty w·‖qerr‖²/2, as
OpenSim's InverseKinematicsSolver (the 5-argument constructor) does with that weight, against
OpenSim 4.6 at accuracy 1e-8; and OpenSim 4.6's InverseKinematicsTool, which ignores the setup's
``constraint_weight`` (always exact constraints).

The model is the closed-chain fixture (PointConstraint, WeldConstraint), in two variants:
``full`` adds a CoordinateCouplerConstraint, a locked coordinate (no task) and a prescribed
coordinate and unclamps the elbow, so that OpenSim's optimizer is plain L-BFGS, which converges;
``clamped`` is the fixture as it is (the clamped elbow makes OpenSim use L-BFGS-B, which stops
early: its scaled gradient at the returned pose is 1e-4…1e-2, not 1e-8).

Criteria, for w in {0, 1, 10, 100}: Simbody's constraint errors qerr (read from OpenSim's state at
OpenSim's solution) equal ours at the same pose to 1e-9 (relative, Σ qerr²); our objective
J = marker term + w·‖qerr‖²/2 (both computed by osimlite from each tool's coordinates) never above
OpenSim's by more than 1e-9·(1 + J); on ``full`` the coordinates agree to 0.05° (0.05 mm), except
at w = 0 the tray's, whose two markers leave a rotation free.
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import osimlite
from osimlite.formats.storage import read_mot
from osimlite.ik.problem import IKError, build_problem
from osimlite.ik.solver import BatchSolver
from osimlite.ik.tool import run_ik_setup
from osimlite.model.model import ROTATIONAL
from tests.conftest import oracle
from tests.ik.test_loops import SETUP, _trial
from tests.oracle_util import run_opensim

WEIGHTS = (0.0, 1.0, 10.0, 100.0)

COUPLER = """				<CoordinateCouplerConstraint name="wrist_coupler">
					<isEnforced>true</isEnforced>
					<coupled_coordinates_function>
						<LinearFunction name="function">
							<coefficients>0.4 -0.05</coefficients>
						</LinearFunction>
					</coupled_coordinates_function>
					<independent_coordinate_names>wr_flex</independent_coordinate_names>
					<dependent_coordinate_name>wr_dev</dependent_coordinate_name>
					<scale_factor>1</scale_factor>
				</CoordinateCouplerConstraint>
"""


def _variant(text: str, prescribe: bool = True) -> str:
    """The closed chain plus a coupler (wr_dev = 0.4·wr_flex − 0.05), sh_y locked at its default
    0.1, tr_tz prescribed (0.05·t + 0.08 m; if ``prescribe``) and the elbow unclamped."""
    text = text.replace("\t\t\t\t<PointConstraint name=\"disabled_one\">", COUPLER + "\t\t\t\t<PointConstraint "
                        "name=\"disabled_one\">", 1)
    text = text.replace("<clamped>true</clamped>", "<clamped>false</clamped>")
    text = text.replace("<Coordinate name=\"sh_y\">\n\t\t\t\t\t\t\t<default_value>0.1</default_value>",
                        "<Coordinate name=\"sh_y\">\n\t\t\t\t\t\t\t<default_value>0.1</default_value>"
                        "<locked>true</locked>", 1)
    if prescribe:
        text = text.replace("<Coordinate name=\"tr_tz\">\n\t\t\t\t\t\t\t<range>-3 3</range>",
                            "<Coordinate name=\"tr_tz\">\n\t\t\t\t\t\t\t<range>-3 3</range><prescribed>true"
                            "</prescribed><prescribed_function><LinearFunction><coefficients>0.05 0.08"
                            "</coefficients></LinearFunction></prescribed_function>", 1)
    assert text.count("wrist_coupler") == 1 and "<locked>true" in text
    return text


def _offset_socket(text: str) -> str:
    """The closed chain with the PointConstraint's hand side on an offset frame of the hand."""
    text = text.replace("<socket_body_2>/bodyset/hand</socket_body_2>",
                        "<socket_body_2>/jointset/wrist/hand_off</socket_body_2>", 1)
    return text.replace("\t\t\t\t\t\t<PhysicalOffsetFrame name=\"wrist_in_fore\">",
                        "\t\t\t\t\t\t<PhysicalOffsetFrame name=\"hand_off\"><socket_parent>/bodyset/hand"
                        "</socket_parent><translation>0.02 0.03 -0.01</translation><orientation>0.3 0 0.5"
                        "</orientation></PhysicalOffsetFrame>\n"
                        "\t\t\t\t\t\t<PhysicalOffsetFrame name=\"wrist_in_fore\">", 1)


SOLVER_SCRIPT = """
out = {}
for name, w in %(runs)r:
        m = osim.Model(name + ".osim")
        s = m.initSystem()
        mref = osim.MarkersReference("loops.trc", osim.SetMarkerWeights())
        ik = osim.InverseKinematicsSolver(m, mref, osim.OrientationsReference(),
                                          osim.SimTKArrayCoordinateReference(), w)
        ik.setAccuracy(1e-8)
        times = mref.getMarkerTable().getIndependentColumn()
        s.setTime(times[0])
        ik.assemble(s)
        cs = m.getCoordinateSet()
        q, qerr = [], []
        for t in times:
            s.setTime(t)
            ik.track(s)
            m.realizePosition(s)
            q.append([cs.get(i).getValue(s) for i in range(cs.getSize())])
            qerr.append([s.getQErr()[i] for i in range(s.getNQErr())])
        out[name + "/" + repr(w)] = {"q": q, "qerr": qerr}
# the InverseKinematicsTool with the setup's constraint_weight 10 and Inf
mots = {}
for tag in ("10", "Inf"):
    tool = osim.InverseKinematicsTool("setup_" + tag + ".xml")
    model = osim.Model("closed_chain.osim")
    tool.setModel(model)
    tool.set_accuracy(1e-8)
    tool.setResultsDir("os_" + tag)
    tool.setOutputMotionFileName("tool_" + tag + ".mot")
    tool.run()
    mots[tag] = open("tool_" + tag + ".mot").read()
out["tool_identical"] = mots["10"] == mots["Inf"]
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """The trial, the model variants and (if OpenSim is installed) OpenSim's solutions."""
    d = tmp_path_factory.mktemp("penalty")
    _trial(d)
    base = (d / "closed_chain.osim").read_text()
    (d / "full.osim").write_text(_variant(base))
    (d / "limit.osim").write_text(_variant(base, prescribe=False))
    (d / "offset.osim").write_text(_offset_socket(base))
    for tag in ("10", "Inf"):
        (d / f"setup_{tag}.xml").write_text(SETUP.replace("<constraint_weight>Inf</constraint_weight>",
                                                          f"<constraint_weight>{tag}</constraint_weight>"))
    return d


@pytest.fixture(scope="module")
def opensim_runs(case):
    from tests.conftest import HAVE_OPENSIM
    if not HAVE_OPENSIM:
        pytest.skip("opensim (the oracle) is not installed")
    (case / "clamped.osim").write_text((case / "closed_chain.osim").read_text())
    runs = [(name, w) for name in ("full", "clamped") for w in WEIGHTS] + [("offset", 10.0)]
    return run_opensim(SOLVER_SCRIPT % {"runs": runs}, cwd=case)


def _problem(case, name, w):
    model = osimlite.read_model(case / f"{name}.osim")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return model, build_problem(model, case / "loops.trc", constraint_weight=w)


@oracle
@pytest.mark.parametrize("name", ["full", "clamped"])
def test_penalty_ik_matches_opensim_solver(case, opensim_runs, name):
    for w in WEIGHTS:
        model, pr = _problem(case, name, w)
        run = opensim_runs[f"{name}/{w!r}"]
        Q_os = np.array(run["q"])
        qerr_os = np.array(run["qerr"])
        solver = BatchSolver(pr)
        Z = solver.solve()
        frames = np.arange(pr.n_frames)
        Q, _ = pr.expand(Z)
        assert pr.free.size == model.n_coordinates     # nothing eliminated (no locked coordinate has a task)
        if w > 0:
            r_os, _ = pr.penalty.residual(Q_os, frames, False)
            assert r_os.shape == qerr_os.shape           # one error per Simbody constraint equation
            ss, ss_os = (r_os ** 2).sum(axis=1), (qerr_os ** 2).sum(axis=1)
            assert np.abs(ss - ss_os).max() <= 1e-9 * ss_os.max(), "qerr differs from Simbody's"
        else:
            assert pr.penalty is None                    # weight 0: constraints (and the lock) ignored
        J_os = solver.objective(Q_os[:, pr.free], frames)
        J_us = solver.objective(Z, frames)
        excess = J_us - J_os
        assert excess.max() <= 1e-9 * (1 + J_os.max()), f"w={w}: objective above OpenSim's by {excess.max():.3g}"
        if name == "clamped":
            continue
        rot = model.motion_types() == ROTATIONAL
        # frames where osimlite found a lower basin than OpenSim's (the probe of a later frame:
        # measured at w = 1, the last frames ~13 % lower) are not compared coordinate by coordinate
        same = excess >= -1e-7 * (1 + J_os)
        assert same[:5].all(), "the first frames must be OpenSim's optimum"
        for i, cname in enumerate(model.coordinate_names):
            if w == 0 and cname.startswith("tr_"):
                continue
            d = np.abs(Q[same, i] - Q_os[same, i]).max()
            lim = np.deg2rad(0.05) if rot[i] else 5e-5
            assert d <= lim, f"w={w}: {cname} differs by {np.degrees(d) if rot[i] else d:.3g}"
        sh_y = Q_os[:, model.coordinate_names.index("sh_y")]
        if w == 0:
            assert np.abs(sh_y - 0.1).max() > 0.1        # the lock is ignored too
        else:
            assert 1e-7 < np.abs(sh_y - 0.1).max() < 0.1 / w  # the lock is a penalty: held only nearly


@oracle
def test_opensim_ik_tool_ignores_the_setups_constraint_weight(case, opensim_runs):
    """OpenSim 4.6's tool gives the same motion, byte for byte, with constraint_weight 10 and Inf;
    osimlite's tool follows it (exact constraints) and warns that the value is ignored."""
    assert opensim_runs["tool_identical"]
    with pytest.warns(UserWarning, match="constraint_weight 10 is ignored, as by OpenSim 4.6.*hand_on_rail"):
        res = run_ik_setup(case / "setup_10.xml", write=False)
    ref = read_mot(case / "tool_Inf.mot")
    model = osimlite.read_model(case / "closed_chain.osim")
    Q = ref[model.coordinate_names].to_numpy(float).copy()
    rot = model.motion_types() == ROTATIONAL
    Q[:, rot] = np.deg2rad(Q[:, rot])
    assert np.abs(res.coordinates - Q)[:, rot].max() < np.deg2rad(0.05)
    pr = build_problem(model, case / "loops.trc", time_range=(0, 1))
    c, _ = pr.loops.residual(res.coordinates, False)
    assert np.abs(c).max() < 1e-10


def test_setup_weight_is_applied_on_request(case):
    """constraint_weight="setup" (CLI --constraint-weight setup) penalises with the setup's weight."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")      # no "ignored" warning when the weight is used
        res = run_ik_setup(case / "setup_10.xml", write=False, constraint_weight="setup")
    _, pr = _problem(case, "closed_chain", 10.0)
    r, _ = pr.penalty.residual(res.coordinates, np.arange(pr.n_frames), False)
    assert 1e-5 < np.abs(r).max() < 1e-2               # the constraints are only nearly kept
    _, g, _ = BatchSolver(pr).normal_equations(res.coordinates[:, pr.free], np.arange(pr.n_frames))
    assert np.abs(g).max() < 1e-7                      # an optimum of marker term + 10·‖qerr‖²/2


def test_penalty_tends_to_the_exact_constraints(case):
    """As w grows the penalised optimum goes to the exactly constrained one (error ~ 1/w). Without
    the probes of later frames: at w = 1e6 a probe (perturbed starts) finds a lower basin for the
    last frames (J 0.00265 -> 0.00239), which the exact solver, started from the default pose only
    on a closed chain, does not reach — the limit is compared within one basin."""
    from osimlite.ik.solver import SolverOptions
    model = osimlite.read_model(case / "limit.osim")
    opt = SolverOptions(probe=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exact = osimlite.solve_ik(model, case / "loops.trc", options=opt)
        maxerr, dist = [], []
        for w in (1e2, 1e4, 1e6):
            res = osimlite.solve_ik(model, case / "loops.trc", constraint_weight=w, options=opt)
            pr = build_problem(model, case / "loops.trc", constraint_weight=w)
            r, _ = pr.penalty.residual(res.coordinates, np.arange(pr.n_frames), False)
            maxerr.append(np.abs(r).max())
            dist.append(np.abs(res.coordinates - exact.coordinates).max())
    assert maxerr[0] > 30 * maxerr[1] > 900 * maxerr[2]
    assert dist[2] < 1e-4 and dist[0] > 10 * dist[2]
    assert abs(exact.coordinates[:, model.coordinate_names.index("sh_y")] - 0.1).max() == 0.0


def test_a_negative_weight_is_refused(case):
    model = osimlite.read_model(case / "closed_chain.osim")
    with pytest.raises(IKError, match="constraint_weight must be >= 0"):
        build_problem(model, case / "loops.trc", constraint_weight=-1.0)


def test_cli_constraint_weight(case, capsys):
    from osimlite.ik.__main__ import main
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main([str(case / "setup_10.xml"), "--constraint-weight", "setup", "-q",
                     "--output", str(case / "cli.mot"), "--results-dir", str(case / "cli")]) == 0
    assert (case / "cli.mot").is_file()
    with pytest.raises(SystemExit) as e:
        main([str(case / "setup_10.xml"), "--constraint-weight", "-3"])
    assert e.value.code == 2
    assert "--constraint-weight must be a number >= 0" in capsys.readouterr().err


@oracle
def test_point_constraint_location_ignores_an_offset_socket_frame(case, opensim_runs):
    """OpenSim builds the PointConstraint's Ball from the socket's mobilized body with
    location_body_2 as it is: an offset socket frame's transform is not applied (measured: ours
    equals Simbody's qerr only so)."""
    model = osimlite.read_model(case / "offset.osim")
    assert model.constraints[0].frame2 == "/jointset/wrist/hand_off"
    pr = build_problem(model, case / "loops.trc", constraint_weight=10.0)
    run = opensim_runs["offset/10.0"]
    Q_os, qerr_os = np.array(run["q"]), np.array(run["qerr"])
    r, _ = pr.penalty.residual(Q_os, np.arange(pr.n_frames), False)
    ss, ss_os = (r ** 2).sum(axis=1), (qerr_os ** 2).sum(axis=1)
    assert np.abs(ss - ss_os).max() <= 1e-9 * ss_os.max()
