"""A first frame whose default pose lies in the wrong basin, and the globalised start.

Fixture ``fixtures/arm_far_default.osim`` (written for this test): a shoulder (three
rotations) and an elbow (one rotation, range ±150°, not clamped — as in most OpenSim models,
IK ignores the range), two humerus markers and three forearm markers. The default pose has the
shoulder rotated 80° outward and the elbow straight. For data with the shoulder rotated
inward and the elbow flexed, a local solver started from the default pose flips the arm:
humerus turned ~150° the other way with the elbow hyperextended by the same angle, which puts
the forearm markers nearly right and leaves only the off-axis humerus marker wrong — a local
minimum with J about 300× the noise-level optimum. The globalised start (default pose plus
bounds-respecting perturbations, best kept; ``SolverOptions.starts``) reaches the true basin,
and every later frame follows it.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

import osimlite
from osimlite.ik.problem import build_problem
from osimlite.ik.solver import BatchSolver, SolverOptions
from tests.conftest import oracle
from tests.oracle_util import run_opensim, run_opensim_ik

FIXTURE = Path(__file__).parent / "fixtures" / "arm_far_default.osim"
SETUP = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
  <InverseKinematicsTool name="arm">
    <results_directory>./</results_directory>
    <model_file>{model}</model_file>
    <constraint_weight>Inf</constraint_weight>
    <accuracy>1e-05</accuracy>
    <IKTaskSet><objects>{tasks}</objects><groups /></IKTaskSet>
    <marker_file>arm.trc</marker_file>
    <time_range>0 {t1}</time_range>
    <output_motion_file>arm_ik.mot</output_motion_file>
  </InverseKinematicsTool>
</OpenSimDocument>
"""


def make_trial(tmp_path=None, frames: int = 12):
    """A short reach with the shoulder rotated inward and the elbow flexed (2 mm noise)."""
    model = osimlite.read_model(FIXTURE)
    rng = np.random.default_rng(7)
    t = np.arange(frames) / 100.0
    s = np.linspace(0.0, 1.0, frames)[:, None]
    Q = np.array([0.0, -0.8, 1.0, 1.2]) + s * np.array([0.3, 0.1, -0.2, 0.4])
    X = model.marker_positions(Q) + rng.normal(0.0, 0.002, (frames, len(model.markers), 3))
    trc = osimlite.TRCData.from_arrays(t, model.marker_names, X, rate=100.0, units="mm")
    if tmp_path is not None:
        osimlite.write_trc(tmp_path / "arm.trc", trc)
    return model, trc, Q


def test_default_start_falls_into_the_flipped_basin_and_the_globalised_start_does_not():
    model, trc, Q_true = make_trial()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pr = build_problem(model, trc)
    frames = np.arange(pr.n_frames)
    J_true = BatchSolver(pr).objective(Q_true, frames)        # ≈ the optimum (noise level)
    local = BatchSolver(pr, SolverOptions(starts=0, recombine=False, probe=False))   # the default pose only
    Z_local = local.solve()
    J_local = local.objective(Z_local, frames)
    # the bad basin is real: from the default pose, frame 1 ends with the elbow hyperextended
    # and J hundreds of times the optimum's
    assert Z_local[0, 3] < -0.5, Z_local[0]
    assert J_local[0] > 50 * J_true[0]
    glob = BatchSolver(pr)                                    # default options: globalised start
    Z = glob.solve()
    J = glob.objective(Z, frames)
    assert glob.restarts >= 1
    assert np.all(J <= J_true + 1e-12), J - J_true           # the better optimum, on every frame
    np.testing.assert_allclose(Z, Q_true, atol=np.deg2rad(3.0))
    # the lower objective is a local minimum: the gradient vanishes there
    _, g, _ = glob.normal_equations(Z, frames)
    assert np.abs(g).max() < 1e-8


def test_solve_ik_uses_the_globalised_start():
    model, trc, Q_true = make_trial()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = osimlite.solve_ik(model, trc)
    assert res.coordinate("elbow_flexion").min() > 0.5
    np.testing.assert_allclose(res.coordinates, Q_true, atol=np.deg2rad(3.0))


def test_bounds_respecting_starts():
    model, trc, _ = make_trial()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pr = build_problem(model, trc)
    starts = BatchSolver(pr).start_poses()
    assert len(starts) == 1 + SolverOptions().starts
    np.testing.assert_array_equal(starts[0], model.default_coordinates())   # OpenSim's start first
    assert np.all(starts >= pr.lower) and np.all(starts <= pr.upper)
    assert len({tuple(np.round(z, 9)) for z in starts}) == len(starts)        # all distinct


@oracle
def test_fixture_kinematics_match_opensim():
    model = osimlite.read_model(FIXTURE)
    Q = np.random.default_rng(3).uniform(-1.5, 1.5, (5, 4))
    ref = run_opensim(f"""
        m = osim.Model({str(FIXTURE)!r}); s = m.initSystem()
        cs = m.getCoordinateSet(); ms = m.getMarkerSet(); out = []
        for q in {Q.tolist()!r}:
            for i, v in enumerate(q):
                cs.get(i).setValue(s, v, False)
            m.realizePosition(s)
            out.append([[ms.get(j).getLocationInGround(s).get(k) for k in range(3)] for j in range(ms.getSize())])
        print(json.dumps(out))
    """)
    np.testing.assert_allclose(model.marker_positions(Q), np.array(ref), atol=1e-12)


@oracle
def test_objective_not_above_opensim_on_the_far_default_trial(tmp_path):
    """OpenSim 4.6 (accuracy 1e-8, from the default pose) against osimlite on the same trial:
    our objective is ≤ OpenSim's on every frame, and far lower where OpenSim keeps the flipped arm."""
    model, trc, _ = make_trial(tmp_path)
    tasks = "".join(f'<IKMarkerTask name="{n}"><apply>true</apply><weight>1</weight></IKMarkerTask>'
                    for n in model.marker_names)
    setup = tmp_path / "arm_setup.xml"
    setup.write_text(SETUP.format(model=FIXTURE, tasks=tasks, t1=trc.times[-1]))
    mot = tmp_path / "arm_ik.mot"
    run_opensim_ik(setup, FIXTURE, tmp_path, mot, accuracy=1e-8, cwd=tmp_path)
    ref = osimlite.read_mot(mot)
    Q_os = ref[model.coordinate_names].to_numpy(float)
    Q_os = np.deg2rad(Q_os)   # all rotational
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pr = build_problem(model, trc)
        res = osimlite.solve_ik(model, trc)
    J_os = BatchSolver(pr).objective(Q_os, np.arange(len(Q_os)))
    assert np.all(res.objective <= J_os + 1e-9), (res.objective - J_os).max()
    # OpenSim 4.6 itself stays in the flipped basin from its default-pose start (measured: elbow
    # about -70°, J about 500× ours on every frame); the fixture reproduces that failure
    assert Q_os[0, 3] < -0.5 and J_os[0] > 50 * res.objective[0]
