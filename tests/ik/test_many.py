"""solve_ik_many: several trials of one model in one batched solve give, per trial, what
solve_ik gives for that trial alone (same markers, weights, tasks and time range), to the
solver's tolerance (xtol = 1e-7 rad / m: the batch composition can change which frames the
neighbour check revisits, hence round-off-level differences)."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import osimlite
from osimlite import demo
from osimlite.ik.tool import setup_tasks


def test_batched_trials_equal_single_solves():
    setup = osimlite.read_ik_setup(demo.DEMO_DIR / "demo_walk_IK_Setup.xml")
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    trc = osimlite.read_trc(demo.DEMO_DIR / "demo_walk.trc")
    weights, tasks = setup_tasks(setup)
    # three trials that differ in time range, marker set / weights and coordinate tasks; one
    # has a frame with no observed marker (a gap: the run after it starts afresh)
    some = {k: v for i, (k, v) in enumerate(weights.items()) if i % 3}
    gappy = osimlite.TRCData.from_arrays(trc.times, trc.marker_names, trc.positions.copy(), rate=trc.rate)
    gappy.positions[30] = np.nan
    trials = [osimlite.IKTrial(trc, weights, tasks, (0.0, 0.6), name="a"),
              dict(markers=trc, marker_weights=some, time_range=(0.3, 1.2), name="b",
                   coordinate_tasks=[osimlite.CoordinateTask("knee_angle_r", 5.0, "manual_value", -0.3)]),
              osimlite.IKTrial(gappy, weights, tasks, (0.1, 0.5), name="c")]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        many = osimlite.solve_ik_many(model, trials)
        single = [osimlite.solve_ik(model, t.markers, t.marker_weights, t.coordinate_tasks, t.time_range)
                  for t in (trials[0], osimlite.IKTrial(**trials[1]), trials[2])]
    assert [r.name for r in many] == ["a", "b", "c"]
    for m, s in zip(many, single):
        np.testing.assert_array_equal(m.times, s.times)
        assert m.marker_names == s.marker_names
        np.testing.assert_allclose(m.coordinates, s.coordinates, atol=1e-7)
        np.testing.assert_allclose(m.objective, s.objective, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(m.marker_errors, s.marker_errors, atol=1e-7)
    assert len(many[2].skipped_times) == 1


def test_one_model_only():
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    other = model.copy()
    other.coordinates[0].locked = True
    trc = osimlite.read_trc(demo.DEMO_DIR / "demo_walk.trc")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert osimlite.solve_ik_many(model, []) == []
        with pytest.raises(ValueError):
            from osimlite.ik.problem import build_problem
            from osimlite.ik.result import _stack_problems
            _stack_problems([build_problem(model, trc), build_problem(other, trc)])


@pytest.mark.parametrize("constraint_weight", [np.inf, 10.0])
def test_closed_chains_and_penalties_are_not_dropped_in_a_batch(tmp_path, constraint_weight):
    """Point/WeldConstraints (exact or as a penalty) hold in solve_ik_many as in solve_ik: the
    batch used to drop them silently. Same coordinates per trial to 1e-9 (each solved alone)."""
    from osimlite.ik.problem import build_problem
    from tests.ik.test_loops import _trial
    model, _ = _trial(tmp_path)
    trc = osimlite.read_trc(tmp_path / "loops.trc")
    ranges = [(0.0, 0.5), (0.4, 1.0)]
    many = osimlite.solve_ik_many(model, [osimlite.IKTrial(trc, None, (), r, name=str(r)) for r in ranges],
                                  constraint_weight=constraint_weight)
    for r, res in zip(ranges, many):
        alone = osimlite.solve_ik(model, trc, None, (), r, constraint_weight=constraint_weight)
        np.testing.assert_allclose(res.coordinates, alone.coordinates, rtol=0, atol=1e-9)
        if np.isinf(constraint_weight):  # the loops are closed in every frame
            pr = build_problem(model, trc, None, (), r)
            assert pr.loops is not None
            c, _ = pr.loops.residual(res.coordinates, jac=False)
            assert np.abs(c).max() <= 1e-10
