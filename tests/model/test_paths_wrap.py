"""Wrapping (cylinder, sphere, ellipsoid; several wrap objects on one path) against OpenSim 4.6, on
the edge-case corpus ``formats/paths/wrap_edge_cases.osim`` and on arm26."""
from __future__ import annotations

import numpy as np
import pytest

import osimlite
from osimlite.errors import ModelError
from tests.conftest import CORPUS, SHARED, oracle, requires_shared

EDGE = CORPUS / "paths" / "wrap_edge_cases.osim"
ARM26 = SHARED / "opensim-models" / "arm26" / "arm26.osim"
NEVER = {"cyl_short", "ranged_out", "inactive"}   # their wrap never applies (too short, out of range, inactive)
ALWAYS = {"torus"}   # its ring lies in the path's plane: wraps at every θ (switching: torus_edge_cases.osim)


@pytest.fixture(scope="module")
def edge():
    return osimlite.read_model(EDGE)


def grid(n=81):
    return np.c_[np.linspace(-1, 1, n), np.linspace(-0.1, 0.1, n)]


def wrap_counts(m, Q):
    """Per path evaluated with wrapping, the number of wrap points of its current path at each pose."""
    ps = m._path_evaluator()
    R, p = ps.kin.evaluate(Q)
    X, A, _ = ps._points(Q, R, p, derivs=False)
    Rg, pg = ps._ground_ext(R, p)
    return {ps.paths[j].name: np.array([sum(it.wrap >= 0 for it in ps._current_path(j, t, X, A, Rg, pg))
                                        for t in range(len(Q))])
            for j in ps.wrapped}


def touching_theta(m, name="cyl_all"):
    """θ where path ``name`` starts to wrap (bisection on its wrap state), and a bracket of 2e-12 rad."""
    lo, hi = 0.0, 0.5                  # wraps at 0.0, not at 0.5 (see the grid)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if wrap_counts(m, np.array([[mid, 0.0]]))[name][0]:
            lo = mid
        else:
            hi = mid
    return lo, hi


def test_the_corpus_switches_every_wrap_on_and_off(edge):
    counts = wrap_counts(edge, grid())
    for name, n in counts.items():
        if name in NEVER:
            assert not n.any(), name
        elif name in ALWAYS:
            assert n.all(), name
        else:
            assert n.any() and (n == 0).any(), f"{name} should wrap at some poses and not at others"
    assert counts["multi"].max() == 4          # both wrap objects at once
    # opposite quadrants wrap on opposite sides: where the path misses the unconstrained cylinder,
    # exactly one of +y / -y still wraps it (round the far side)
    free = counts["cyl_all"] == 0
    assert np.all((counts["cyl_py"][free] > 0) ^ (counts["cyl_my"][free] > 0))


def test_an_unsupported_wrap_object_loads_and_raises_only_for_its_path(edge, tmp_path):
    """A wrap type osimlite does not evaluate (OpenSim 3.x's obstacle-set WrapCylinderObst, gone
    from 4.6) is read, and only its path raises (``errors='nan'``: NaN)."""
    text = EDGE.read_text().replace("<WrapTorus ", "<WrapCylinderObst ").replace("</WrapTorus>", "</WrapCylinderObst>")
    f = tmp_path / "obst.osim"
    f.write_text(text)
    m = osimlite.read_model(f)
    with pytest.raises(ModelError, match=r"torus.*WrapCylinderObst"):
        m.path_lengths(m.default_coordinates())
    L = m.path_lengths(grid(5), errors="nan")
    j = m.path_names.index("torus")
    assert np.isnan(L[:, j]).all() and np.isfinite(np.delete(L, j, axis=1)).all()


def test_moment_arms_of_exact_wraps_are_minus_the_length_derivative(edge):
    """Where OpenSim's wrap is an exact geodesic (a path in a plane normal to the cylinder's axis;
    a sphere) the moment arms — forces at the tangent points, as OpenSim — are −∂L/∂q (central
    differences, away from the switches). Over a helix or an ellipsoid OpenSim's tangent points are
    approximate and its moment arm (which osimlite reproduces) is not its length's derivative:
    measured here up to 5e-6 (cyl_my), 4e-5 (cyl_tilted), 2e-3 (ell_pz), 1e-2 (multi_ell)."""
    Q = np.array([[0.1, 0.05], [-0.2, -0.03], [0.6, 0.02]])
    names = ["cyl_all", "cyl_py", "sph_all", "sph_py", "sph_my", "ranged", "moving"]
    idx = [edge.path_names.index(n) for n in names]
    MA = edge.moment_arms(Q, errors="nan")[:, idx]
    h = 1e-7
    for c in range(2):
        E = np.zeros(2)
        E[c] = h
        num = -(edge.path_lengths(Q + E, errors="nan") - edge.path_lengths(Q - E, errors="nan"))[:, idx] / (2 * h)
        np.testing.assert_allclose(MA[:, :, c], num, atol=1e-7)


@oracle
def test_edge_cases_equal_opensim(edge):
    """Every path of the corpus on a grid through every switch, and at the pose where cyl_all just
    touches its cylinder (2e-12 rad either side): lengths to 1e-9 m, moment arms to 1e-6."""
    from tests.model.paths_oracle import opensim_paths
    lo, hi = touching_theta(edge)
    Q = np.vstack([grid(), [[lo, 0.0], [hi, 0.0]]])
    names, coords, L0, MA0 = opensim_paths(EDGE, Q)
    assert names == edge.path_names
    L, MA = edge.path_lengths_and_moment_arms(Q)
    np.testing.assert_allclose(L, L0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(MA, MA0, rtol=0, atol=1e-6)
    j = names.index("cyl_all")
    assert abs(L0[-1, j] - L0[-2, j]) < 1e-9     # the length is continuous where the wrap starts


@oracle
@requires_shared
def test_arm26_equals_opensim():
    """arm26: cylinders, ellipsoids with a PathWrap range, and TRIlong's three wrap objects
    (OpenSim's multi-wrap iteration with its stale ground positions of moved wrap points)."""
    from tests.model.paths_oracle import opensim_paths, random_poses
    m = osimlite.read_model(ARM26)
    Q = random_poses(m, 10, seed=3)
    names, _, L0, MA0 = opensim_paths(ARM26, Q)
    L, MA = m.path_lengths_and_moment_arms(Q)
    np.testing.assert_allclose(L, L0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(MA, MA0, rtol=0, atol=1e-6)
    counts = wrap_counts(m, Q)
    assert counts["TRIlong"].max() >= 4 and (counts["BIClong"] > 0).any()


CONSTRAINED = CORPUS / "paths" / "constrained.osim"


@oracle
def test_moment_arms_with_constraints_equal_opensim():
    """``formats/paths/constrained.osim``: a spline coupler (the dependent coordinate's moment arm
    along the constraint too), a locked coordinate, a BallJoint and a FreeJoint (OpenSim's speeds:
    angular velocity in F) and a PointConstraint loop, at the default and random poses (none
    assembled). OpenSim's projectU stops at 1e-10: measured agreement 5e-12."""
    from tests.model.paths_oracle import opensim_paths, random_poses
    m = osimlite.read_model(CONSTRAINED)
    Q = random_poses(m, 6, seed=2)
    names, _, L0, MA0 = opensim_paths(CONSTRAINED, Q)
    L, MA = m.path_lengths_and_moment_arms(Q)
    np.testing.assert_allclose(L, L0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(MA, MA0, rtol=0, atol=1e-6)
    # the coupler makes the knee's moment arm the total derivative along the constraint
    free = MA0[:, :, m.coordinate_index("knee")]
    assert np.abs(free).max() > 0.01
