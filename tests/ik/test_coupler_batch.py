"""The batched coupler evaluation of ``IKProblem.expand`` (one spline table per dependency
level) against the couplers evaluated one by one with each function's own ``value_n`` /
``gradient_n``: Q and dQ/dZ bit-identical, with chained couplers (a dependent that is the input of
another), a MultiplierFunction-wrapped spline, a non-spline coupler and a scale factor, at random
coordinates that include points outside the splines' knots and on them."""
from __future__ import annotations

import warnings

import numpy as np

import osimlite
from osimlite.demo import DEMO_DIR
from osimlite.ik.problem import _Coupler, build_problem
from osimlite.model.functions import LinearFunction, MultiplierFunction, SimmSpline


def _one_by_one(pr, Z):
    T, nc = len(Z), pr.model.n_coordinates
    Q = np.empty((T, nc))
    Q[:, pr.free] = Z
    Q[:, pr.fixed] = pr.fixed_values
    D = np.zeros((T, nc, len(pr.free)))
    D[:, pr.free, np.arange(len(pr.free))] = 1.0
    for cp in pr.couplers:
        Xin = Q[:, cp.indep_idx]
        Q[:, cp.dep_idx] = cp.scale * np.asarray(cp.function.value_n(Xin), float)
        G = cp.scale * np.asarray(cp.function.gradient_n(Xin), float).reshape(T, -1)
        D[:, cp.dep_idx, :] = np.einsum("tk,tkz->tz", G, D[:, cp.indep_idx, :])
    return Q, D


def test_batched_couplers_bit_identical_to_one_by_one():
    model = osimlite.read_model(DEMO_DIR / "demo_true.osim")
    trc = osimlite.read_trc(next(DEMO_DIR.glob("*.trc")))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pr = build_problem(model, trc)
    ix = model.coordinate_index
    a, b, c, d, e = (ix(n) for n in ("hip_adduction_l", "hip_rotation_l", "hip_rotation_r",
                                     "hip_adduction_r", "knee_angle_l"))
    s1 = SimmSpline(np.array([-0.5, -0.1, 0.0, 0.3, 0.6]), np.array([0.1, -0.2, 0.05, 0.4, 0.2]))
    s2 = SimmSpline(np.array([-1.0, 0.0, 1.0]), np.array([0.3, -0.1, 0.2]))
    s3 = SimmSpline(np.array([-0.2, 0.4]), np.array([0.0, 0.5]))
    pr.couplers = [
        _Coupler(b, np.array([a]), s1, 1.0),                          # level 0
        _Coupler(e, np.array([a]), MultiplierFunction(s3, -1.7), 0.9),  # level 0, wrapped, scaled
        _Coupler(d, np.array([a]), LinearFunction((0.5, 0.02)), 1.0),   # level 0, not a spline
        _Coupler(c, np.array([b]), s2, 1.3),                          # level 1: input is a dependent
    ]
    keep = ~np.isin(pr.free, [b, c, d, e])
    pr.free, pr.lower, pr.upper = pr.free[keep], pr.lower[keep], pr.upper[keep]
    rng = np.random.default_rng(3)
    Z = rng.uniform(-1.2, 1.2, (200, len(pr.free)))
    col = int(np.flatnonzero(pr.free == a)[0])
    Z[:20, col] = s1.x[rng.integers(0, len(s1.x), 20)]                 # on knots
    Z[20:25, col] = s3.x[1]
    Q, D = pr.expand(Z.copy(), derivative=True)
    Q0, D0 = _one_by_one(pr, Z)
    assert len(pr._plan) == 2 and pr._plan[0][0] is not None and len(pr._plan[0][4]) == 1
    np.testing.assert_array_equal(Q, Q0)
    np.testing.assert_array_equal(D, D0)
    Q1, _ = pr.expand(Z.copy())
    np.testing.assert_array_equal(Q1, Q0)
