"""A first frame whose basin depends on the start (issue 24, items 1 and 3), on a model of ours.

Fixture ``fixtures/upper_body_two_arms.osim``: a trunk on a FreeJoint and two copies of
``arm_far_default.osim``'s arm (shoulder rotated 80° outward by default, elbow ±150° not clamped),
so the objective is nearly a sum of two arm terms whose wrong basins (humerus flipped, elbow
hyperextended, J ~100× the optimum) are independent. Measured on 200 random poses (trunk ±0.3 rad,
shoulders and elbows over their working ranges, 2 mm noise), single frames: from the default pose
alone (OpenSim's start) 107/200 end in a wrong basin; with the start of issue 10 (default + 3
Hadamard perturbations, best J kept) 25/200 (39/200 for another seed); with 7 perturbations 9/200;
with 7 perturbations recombined subtree by subtree (item 1, the default) 0/200 (seeds 1, 2, 3).

Item 3: with item 1 switched off (default pose only) a 60-frame trial starting in such a pose
keeps the wrong basin on every frame unless the probe (the run's last coarse frame solved afresh
from the start poses) finds the lower basin: it then re-solves the run and reports it (IKResult.basins,
a warning naming times and coordinates, ``<name>_ik_basins.json``).
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

import osimlite
from osimlite.ik.problem import IKWarning, build_problem
from osimlite.ik.solver import BatchSolver, SolverOptions
from osimlite.ik.tool import write_ik_outputs

FIXTURE = Path(__file__).parent / "fixtures" / "upper_body_two_arms.osim"
OFF = dict(starts=0, recombine=False)            # item 1 switched off: OpenSim's start


def _poses(model, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    Q = np.tile(model.default_coordinates(), (n, 1))
    Q[:, :3] = rng.uniform(-0.3, 0.3, (n, 3))
    Q[:, 3:6] += rng.uniform(-0.5, 0.5, (n, 3))
    for o in (6, 10):     # flexion, adduction, rotation, elbow of each arm
        Q[:, o] = rng.uniform(-0.5, 1.5, n)
        Q[:, o + 1] = rng.uniform(-1.2, 0.3, n)
        Q[:, o + 2] = rng.uniform(-1.5, 1.5, n)
        Q[:, o + 3] = rng.uniform(0.2, 2.3, n)
    return Q


def _markers(model, Q, seed=5):
    X = model.marker_positions(Q) + np.random.default_rng(seed).normal(0, 0.002, (len(Q), len(model.markers), 3))
    return osimlite.TRCData.from_arrays(np.arange(len(Q)) / 100, model.marker_names, X, rate=100.0, units="m")


def _wrong(solver, Z, frames, J_best):
    return solver.objective(Z, frames) > J_best * (1 + 1e-3) + 1e-9


def test_first_frames_from_random_poses_reach_the_optimum():
    """100 single frames (each its own trial): no wrong basin with the default start (item 1);
    from the default pose alone many, and with issue 10's start (3 perturbations, no recombination)
    several."""
    model = osimlite.read_model(FIXTURE)
    Q = _poses(model, 100, seed=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pr = build_problem(model, _markers(model, Q))
    frames = np.arange(len(Q))
    segs = [(i, i + 1) for i in frames]
    ref = BatchSolver(pr, segments=segs)
    J_best = ref.objective(ref.solve(Q[:, pr.free]), frames)       # started at the truth
    wrong = {}
    for name, kw in (("default pose", OFF), ("issue 10", dict(starts=3, recombine=False)), ("item 1", {})):
        s = BatchSolver(pr, SolverOptions(**kw), segments=segs)
        Z = s.solve()
        J = s.objective(Z, frames)
        J_best = np.minimum(J_best, J)
        wrong[name] = (s, Z)
    counts = {k: int(_wrong(s, Z, frames, J_best).sum()) for k, (s, Z) in wrong.items()}
    assert counts["item 1"] == 0, counts
    assert counts["default pose"] > 30 and counts["issue 10"] >= 5, counts


def _trial():
    """60 frames from a pose whose basin the default start misses (the first pose of seed 1)."""
    model = osimlite.read_model(FIXTURE)
    q0 = _poses(model, 200, seed=1)[0]
    s = np.linspace(0, 1, 60)[:, None]
    Q = q0 + s * np.r_[np.zeros(6), 0.3, 0.1, -0.2, 0.3, 0.2, -0.1, 0.2, -0.3]
    return model, _markers(model, Q), Q


def test_a_wrong_first_basin_is_kept_from_the_default_pose_and_avoided_by_item_1():
    model, trc, Q = _trial()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pr = build_problem(model, trc)
    frames = np.arange(pr.n_frames)
    J_true = BatchSolver(pr).objective(Q[:, pr.free], frames)
    local = BatchSolver(pr, SolverOptions(**OFF, probe=False))      # OpenSim's way: every frame inherits
    J_local = local.objective(local.solve(), frames)
    assert np.all(J_local > 10 * J_true)
    item1 = BatchSolver(pr)
    Z = item1.solve()
    J = item1.objective(Z, frames)
    assert np.all(J <= J_true * (1 + 1e-6)) and not item1.basins
    np.testing.assert_allclose(Z, Q[:, pr.free], atol=np.deg2rad(3.0))


def test_item_3_reports_and_repairs_the_wrong_basin_when_item_1_is_off(tmp_path):
    model, trc, Q = _trial()
    with pytest.warns(IKWarning, match=r"frames 0–0\.59 s of trial t were in a wrong basin.*shoulder_"):
        res = osimlite.solve_ik(model, trc, name="t", options=SolverOptions(**OFF))
    assert len(res.basins) == 1
    b = res.basins[0]
    assert (b["t_first"], b["t_last"]) == (0.0, 0.59) and b["J_after"] < b["J_before"] / 10
    moved = {c["coordinate"] for c in b["coordinates"]}
    assert moved & {"shoulder_rotation_l", "shoulder_rotation_r", "elbow_flexion_l", "elbow_flexion_r"}
    assert res.basin_flags.all()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pr = build_problem(model, trc)
    J_true = BatchSolver(pr).objective(Q[:, pr.free], np.arange(pr.n_frames))
    assert np.all(res.objective <= J_true * (1 + 1e-6))           # and repaired on every frame
    written = write_ik_outputs(res, None, tmp_path, "t")
    report = json.loads((tmp_path / "t_ik_basins.json").read_text())
    assert tmp_path / "t_ik_basins.json" in written and report["wrong_basins"][0]["t_last"] == 0.59
    # with item 1 on, nothing to report and no file
    with warnings.catch_warnings():
        warnings.simplefilter("error", IKWarning)
        good = osimlite.solve_ik(model, trc, name="t")
    assert not good.basins and not good.basin_flags.any()
    assert np.abs(good.objective - res.objective).max() <= 1e-9 * (1 + good.objective.max())


def test_a_coordinate_held_on_its_bound_against_the_markers_is_reported(tmp_path):
    """The left elbow clamped to 0..150° while the data hold it 23° hyperextended: the solution
    rests on the bound and the markers pull beyond it — reported (warning, IKResult.bound_pulls,
    the JSON file); the free right elbow is not."""
    text = FIXTURE.read_text()
    i = text.index("<Coordinate name=\"elbow_flexion_l\">")
    j = text.index("</Coordinate>", i)
    part = text[i:j].replace("<range>-2.618 2.618</range>\n<clamped>false</clamped>",
                             "<range>0 2.618</range>\n<clamped>true</clamped>")
    (tmp_path / "m.osim").write_text(text[:i] + part + text[j:])
    model = osimlite.read_model(tmp_path / "m.osim")
    Q = np.tile(model.default_coordinates(), (20, 1))
    Q[:, model.coordinate_names.index("elbow_flexion_l")] = -0.4
    Q[:, model.coordinate_names.index("elbow_flexion_r")] = 1.0
    with pytest.warns(IKWarning, match=r"elbow_flexion_l rests on its bound 0 deg at 20 frame\(s\)"):
        res = osimlite.solve_ik(model, _markers(model, Q))
    assert [p["coordinate"] for p in res.bound_pulls] == ["elbow_flexion_l"]
    assert res.bound_pulls[0]["max_fraction"] > 0.05      # measured 7 %
    write_ik_outputs(res, None, tmp_path, "m")
    assert json.loads((tmp_path / "m_ik_basins.json").read_text())["bound_pulls"][0]["frames"] == 20
