"""``Kinematics.marker_normal_equations`` (the IK solver's inner loop) against its definition.

The cost c(q) = ½ Σ w‖x(q) − o‖² is checked directly; its gradient against central differences
of c (step 1e-6, 1e-6 relative); the Gauss-Newton Hessian against Σ w JᵀJ from the marker
Jacobian (itself checked against finite differences in test_kinematics.py), to 1e-12 relative;
the Newton Hessian H + C against central differences of the gradient (1e-6 relative) wherever
the docstring says it is exact: everywhere on models whose axis functions are linear, and on
the gait models everywhere except the knee's own diagonal entry (the second derivative of its
spline translations, left out by design). The frame counts include an even one, where the
frames-last axis is padded by a frame.
"""
from __future__ import annotations

import numpy as np
import pytest

import osimlite
from tests.conftest import FIXTURES, SHARED, requires_shared
from tests.model.test_kinematics import random_poses

LINEAR = ["legacy_20302.osim", "legacy_30501.osim", "station_frames.osim", "closed_chain.osim"]
S01_MODEL = SHARED / "price2019" / "S01" / "models" / "S01_no-amp_ALLBODY_auto_marker_place_10tilt_lockedasis.osim"


def trial(model, n, seed=0):
    """Poses, observations near them (some missing: NaN with weight 0) and weights."""
    rng = np.random.default_rng(seed)
    kin = model.kinematics
    Q = random_poses(model, n, seed=seed)
    m = len(model.markers)
    obs = kin.marker_positions(Q + rng.normal(0, 0.05, Q.shape)) + rng.normal(0, 0.01, (n, m, 3))
    w = rng.uniform(0.5, 2.0, (n, m))
    missing = rng.random((n, m)) < 0.1
    obs[missing] = np.nan
    w[missing] = 0.0
    return Q, obs, w


def models():
    out = [FIXTURES / "models" / f for f in LINEAR]
    if S01_MODEL.exists():
        out.append(S01_MODEL)
    return out


@pytest.mark.parametrize("path", models(), ids=lambda p: p.name)
@pytest.mark.parametrize("n", [3, 64])
def test_normal_equations_match_their_definition(path, n):
    model = osimlite.read_model(path)
    kin = model.kinematics
    Q, obs, w = trial(model, n)
    idx = np.arange(len(model.markers))
    cost, g, H, X, C = kin.marker_normal_equations(Q, idx, obs, w, True, curvature=True)
    X0 = kin.marker_positions(Q)
    np.testing.assert_array_equal(X, X0)
    e = np.where(w[..., None] > 0, X0 - np.nan_to_num(obs), 0.0)
    np.testing.assert_allclose(cost, 0.5 * np.einsum("tm,tmi,tmi->t", w, e, e), rtol=1e-13)

    J = kin.marker_jacobian(Q)                                       # (T, m, 3, nc)
    H_ref = np.einsum("tm,tmia,tmic->tac", w, J, J)
    np.testing.assert_allclose(H, H_ref, rtol=0, atol=1e-12 * np.abs(H_ref).max())
    np.testing.assert_allclose(g, np.einsum("tm,tmi,tmia->ta", w, e, J), rtol=0, atol=1e-12 * np.abs(g).max())

    h, nc = 1e-6, model.n_coordinates
    g_fd, H_fd = np.empty_like(g), np.empty_like(H)
    for k in range(nc):
        d = np.zeros(nc)
        d[k] = h
        up = kin.marker_normal_equations(Q + d, idx, obs, w, False)
        dn = kin.marker_normal_equations(Q - d, idx, obs, w, False)
        g_fd[:, k] = (up[0] - dn[0]) / (2 * h)
        H_fd[:, :, k] = (up[1] - dn[1]) / (2 * h)
    np.testing.assert_allclose(g, g_fd, rtol=0, atol=1e-6 * np.abs(g_fd).max())
    exact = np.ones((nc, nc), dtype=bool)
    for c in model.coordinate_names:
        if c.startswith("knee_angle"):
            k = model.coordinate_names.index(c)
            exact[k, k] = False
    err = np.abs(H + C - 0.5 * (H_fd + np.swapaxes(H_fd, 1, 2)))[:, exact]
    assert err.max() <= 1e-6 * np.abs(H_fd).max(), err.max() / np.abs(H_fd).max()

    # a coordinate selection gives the sub-blocks; the gradient-only call the same gradient
    sel = np.arange(0, nc, 2)
    cs, gs, Hs, _, Cs = kin.marker_normal_equations(Q, idx, obs, w, True, curvature=True, coords=sel)
    np.testing.assert_array_equal(cs, cost)
    np.testing.assert_allclose(gs, g[:, sel], rtol=0, atol=1e-14 * np.abs(g).max())
    np.testing.assert_allclose(Hs, H[:, sel][:, :, sel], rtol=0, atol=1e-14 * np.abs(H).max())
    np.testing.assert_allclose(Cs, C[:, sel][:, :, sel], rtol=0, atol=1e-14 * np.abs(C).max())
    _, g_only, none, _ = kin.marker_normal_equations(Q, idx, obs, w, False, coords=sel)
    assert none is None
    np.testing.assert_allclose(g_only, gs, rtol=0, atol=1e-14 * np.abs(g).max())


@requires_shared
def test_normal_equations_follow_a_moved_marker():
    """The per-body moment data are rebuilt when a marker moves on its body."""
    model = osimlite.read_model(S01_MODEL)
    kin = model.kinematics
    Q, obs, w = trial(model, 5, seed=4)
    idx = np.arange(len(model.markers))
    kin.marker_normal_equations(Q, idx, obs, w)
    name = model.marker_names[3]
    model.set_marker_location(name, np.asarray(model.markers[3].location) + [0.01, -0.02, 0.005])
    kin = model.kinematics
    _, g, H, _ = kin.marker_normal_equations(Q, idx, obs, w)
    J = kin.marker_jacobian(Q)
    e = np.where(w[..., None] > 0, kin.marker_positions(Q) - np.nan_to_num(obs), 0.0)
    np.testing.assert_allclose(g, np.einsum("tm,tmi,tmia->ta", w, e, J), rtol=0, atol=1e-12 * np.abs(g).max())
    np.testing.assert_allclose(H, np.einsum("tm,tmia,tmic->tac", w, J, J), rtol=0, atol=1e-12 * np.abs(H).max())
