"""The refinement's batched solves (issue 22, item 4): trials of one model stacked into one IK
problem, the stacked objective term, and the chord-Newton re-solve with a kept Newton inverse.

Tolerances: a stacked term's objective equals the sum of its trials' own terms to 1e-12
relative (same IK solutions), its gradient to 2e-5 of its largest component (each adjoint is
solved to 1e-5 of its right-hand side, the stack's to 1e-5 of the largest trial's); stacked and per-trial IK solutions agree to 1e-6 rad/m (the solver's
xtol is 1e-7); the Newton re-solve's solution is a full LM solve's to 1e-6 and the gradient it
keeps is ∇J at that solution exactly. The cost test counts IK normal-equation evaluations
(independent of the machine's load): at most 10 per objective evaluation on the demo walk
(14.7 before the Newton re-solve and preconditioner).
"""
from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest

import osimlite
from osimlite import demo
from osimlite.ik.problem import IKWarning, build_problem
from osimlite.ik.solver import BatchSolver
from osimlite.refine.batch import TrialStack, stackable
from osimlite.refine.markers import refine_markers
from osimlite.refine.objective import Penalty, TrialTerm
from osimlite.refine.problem import Trial
from osimlite.refine.resolve import NewtonResolve

SETUP = demo.DEMO_DIR / "demo_walk_IK_Setup.xml"
MOVED = {"R.Thigh.Upper.Ant": (0.004, -0.003, 0.002), "L.Shank.Lower.Post": (-0.003, 0.002, 0.004),
         "R.Heel": (0.002, 0.003, -0.002)}


def _parts(n=3):
    """The demo walk cut into ``n`` trials (time windows of different lengths) and their problems."""
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    full = Trial.from_setup(SETUP)
    t0, t1 = full.time_range
    edges = np.linspace(t0, t1, n + 1) + np.r_[0.0, np.arange(1, n) * 0.013, 0.0]
    trials = [Trial.from_setup(SETUP, time_range=(a, b)) for a, b in itertools.pairwise(edges)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IKWarning)
        problems = [build_problem(model, t.markers, t.marker_weights, t.coordinate_tasks, t.time_range)
                    for t in trials]
    return model, trials, problems


def _move(model, sign=1.0):
    for name, d in MOVED.items():
        model.set_marker_location(name, model.marker(name).location + sign * np.asarray(d))


@pytest.mark.parametrize("objective", ["toolbox", "least_squares"])
def test_stacked_term_is_the_sum_of_its_trials(objective):
    model, trials, problems = _parts()
    assert stackable(problems)
    penalties = [Penalty("pelvis_tilt", 10.0), Penalty("hip_flexion_r", 3.0, frames=[0, -1], target=20.0)]
    singles = [TrialTerm(p, objective, penalties) for p in problems]
    stacked = TrialTerm.stacked(problems, objective, penalties, names=[t.name for t in trials])
    assert stacked.n_trials == 3 and [b - a for a, b in stacked.segments] == [p.n_frames for p in problems]
    for t in singles + [stacked]:
        t.solver.options.xtol = 1e-13   # converged IK: the gradients then differ by the adjoint tolerance only
    for t in singles:
        t.solve(cold=True)
    stacked.Z = np.vstack([t.Z for t in singles])
    vals = [t.evaluate() for t in singles]
    v = stacked.evaluate()
    assert v.total == pytest.approx(sum(x.total for x in vals), rel=1e-12)
    assert v.penalty_cost == pytest.approx(sum(x.penalty_cost for x in vals), rel=1e-12)
    assert v.avg_rms_mm == pytest.approx(np.mean([x.avg_rms_mm for x in vals]), rel=1e-12)
    params = [(model.marker_index(n), a) for n in MOVED for a in range(3)]
    F, g = stacked.gradient(params)
    parts = [t.gradient(params) for t in singles]
    assert F == pytest.approx(sum(f for f, _ in parts), rel=1e-12)
    gs = sum(gg for _, gg in parts)
    np.testing.assert_allclose(g, gs, rtol=0, atol=2e-5 * np.abs(gs).max())


def test_trial_stack_solves_each_trial_as_alone():
    model, _, problems = _parts()
    stack = TrialStack(problems)
    assert len(stack.groups) == 1
    Zs = stack.solve()
    alone = [BatchSolver(p).solve() for p in problems]
    for z, a in zip(Zs, alone):
        np.testing.assert_allclose(z, a, atol=1e-6)
    _move(model)          # markers moved by a few mm: the chord re-solve of the stack
    assert stack.warm_resolve() == [True, True, True]
    for k, p in enumerate(problems):
        s = BatchSolver(p)
        np.testing.assert_allclose(stack.Z(k), s.solve(alone[k]), atol=1e-6)
    stack.remove(1)       # a trial leaves (it joined the fit): the others keep their solutions
    assert len(stack) == 2 and stack.Z(1).shape[0] == problems[2].n_frames


def test_newton_resolve_reaches_the_ik_solution_and_keeps_its_gradient():
    model, _, problems = _parts(1)
    s = BatchSolver(problems[0])
    Z0 = s.solve()
    _move(model)
    nr = NewtonResolve(s)
    Z = nr(Z0)
    np.testing.assert_allclose(Z, BatchSolver(problems[0]).solve(Z0), atol=1e-6)
    Zg, g = nr.g_at
    assert Zg is Z
    np.testing.assert_array_equal(g, s.normal_equations(Z, np.arange(len(Z)), hessian=False)[1])
    assert not nr.stale and nr.Pinv.shape == (len(Z), Z.shape[1], Z.shape[1])


def test_gradient_search_cost_per_evaluation():
    """The demo's default gradient refinement: the same result with at most 10 IK normal-equation
    evaluations per objective evaluation (chord re-solve, adjoint and gradient together)."""
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    calls = [0]
    real = BatchSolver.normal_equations

    def counted(self, *a, **k):
        calls[0] += 1
        return real(self, *a, **k)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        BatchSolver.normal_equations = counted
        try:
            res = refine_markers(model, SETUP, locked=())
        finally:
            BatchSolver.normal_equations = real
    assert res.after[0].rms_mm < 1.845 and res.before[0].rms_mm == pytest.approx(5.194, abs=1e-3)
    assert calls[0] <= 10 * res.evaluations, f"{calls[0]} evaluations for {res.evaluations} objective evaluations"
