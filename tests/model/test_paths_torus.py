"""WrapTorus (``model/wrap_torus.py``) against OpenSim 4.6, on ``formats/paths/torus_edge_cases.osim``:
paths sweeping through a torus's hole, touching, crossing and leaving its tube; quadrants ``+x``,
``−x`` (wraps only just where the path enters the hole: one θ of 81), ``+y``; a tilted torus, a fat one, one on a moving body, one whose ring
lies in the path's plane, a path through the hole's centre, a torus and a cylinder on one path, an
inactive torus."""
from __future__ import annotations

import math

import numpy as np
import pytest

import osimlite
from osimlite.model import wrap_torus as wt
from tests.conftest import CORPUS, oracle

TORUS = CORPUS / "paths" / "torus_edge_cases.osim"
NEVER = {"tor_off"}                    # inactive
ALWAYS = {"tor_flat"}                  # the ring lies in the path's plane


@pytest.fixture(scope="module")
def model():
    return osimlite.read_model(TORUS)


def grid(n=81, s=0.0):
    g = np.linspace(-1, 1, n)
    return np.c_[g, np.full(n, s)]


def poses():
    from tests.model.paths_oracle import random_poses
    m = osimlite.read_model(TORUS)
    return np.vstack([grid(), grid(41, 0.1), grid(41, -0.07), random_poses(m, 10, seed=4)])


# ---------------------------------------------------------------------- lmdif, alone
def test_lmdif1_stops_at_its_tolerance_and_reports_why():
    """OpenSim's lmdif on one residual: a root within xtol·|x|, the termination code, and the
    number of evaluations; a constant residual stops at once with a zero gradient (info 4)."""
    x, info, nfev = wt.lmdif1(lambda u: u * u - 2.0, 1.0)
    assert info in (1, 2, 3) and abs(x - math.sqrt(2)) < 1e-4 * math.sqrt(2) and nfev < 50
    x2, _, _ = wt.lmdif1(lambda u: u * u - 2.0, 1.0, ftol=1e-15, xtol=1e-15)
    assert abs(x2 - math.sqrt(2)) < 1e-12
    assert wt.lmdif1(lambda u: 3.0, 0.5) == (0.5, 4, 1)


def test_the_closest_circle_point_is_opensims_with_its_doubled_radius():
    """OpenSim's residual is the stationarity condition of the distance to a circle of *twice* the
    ring radius (its last term has a factor 2 too many): on the line x = 0.049 across the ring
    (radius 0.05, met at y = ±0.00995) lmdif converges to y = ∓0.0872, where the line is at 0.1 from
    the axis. The two passes (from p1, from p2) give mirror points; unconstrained, the second wins
    a tie; a quadrant picks the pass on its side, and one neither pass is on gives no wrap."""
    p1, p2 = (0.049, -0.3, 0.0), (0.049, 0.3, 0.0)
    g1, n = wt.circle_residual(p1, p2, 0.05)
    u1, info, _ = wt.lmdif1(g1)
    y = p1[1] + u1 * n[1]
    assert info in (1, 2, 3) and abs(g1(u1)) < 1e-9
    assert abs(math.hypot(0.049, y) - 0.1) < 1e-4 * 0.3          # within OpenSim's xtol
    c = wt.closest_circle_point(0.05, p1, p2, 0, 0)
    assert c[1] > 0.04 and abs(math.hypot(c[0], c[1]) - 0.05) < 1e-15      # the second pass
    assert wt.closest_circle_point(0.05, p1, p2, 1, 1) == c                  # +y
    cm = wt.closest_circle_point(0.05, p1, p2, -1, 1)                        # -y: the first pass
    assert cm[1] == -c[1] and cm[0] == c[0]
    assert wt.closest_circle_point(0.05, p1, p2, -1, 0) is None              # -x: no wrap
    assert wt.wrap_torus(p1, p2, 0.01, 0.05, -1, 0, True).code == wt.NO_WRAP


# ---------------------------------------------------------------------- the corpus
def test_the_corpus_switches_every_torus_on_and_off(model):
    from tests.model.paths_oracle import osimlite_wrap_points
    W = osimlite_wrap_points(model, np.vstack([grid(), grid(81, 0.1)]))
    for j, name in enumerate(model.path_names):
        on = np.array([any(w.startswith("tor") for w in row[j]) for row in W])
        if name in NEVER:
            assert not on.any(), name
        elif name in ALWAYS:
            assert on.all(), name
        else:
            assert on.any() and not on.all(), f"{name} should wrap at some poses and not at others"
    j = model.path_names.index("tor_cyl")
    assert any(row[j] == ["mcyl", "mcyl", "tor_all", "tor_all"] for row in W)   # both at once


def test_exact_torus_wraps_have_moment_arms_minus_the_length_derivative(model):
    """Where the wrap is symmetric about the circle point (a path through the hole's centre; the
    fat torus's paths in the ring's symmetry plane) the tangent-point forces give −∂L/∂q (central
    differences, 1e-7). Elsewhere OpenSim's moment arm over a torus is not its length's derivative
    (its cylinder's placement moves with q, its tangent points are the helix's approximate ones):
    measured up to 4.4e-6 (tor_all), 7.7e-4 (tor_tilted), 1.3e-2 (tor_cyl) — osimlite gives
    OpenSim's value (the oracle test below)."""
    Q = np.c_[np.linspace(-0.95, 0.95, 20), np.linspace(-0.05, 0.05, 20)]
    idx = [model.path_names.index(n) for n in ("tor_center", "tor_fat")]
    MA = model.moment_arms(Q)[:, idx]
    h = 1e-7
    for c in range(2):
        E = np.zeros(2)
        E[c] = h
        num = -(model.path_lengths(Q + E) - model.path_lengths(Q - E))[:, idx] / (2 * h)
        np.testing.assert_allclose(MA[:, :, c], num, rtol=0, atol=1e-7)
    assert np.abs(MA[:, :, 0]).max() > 0.01


@oracle
def test_torus_paths_equal_opensim(model):
    """Every path on three θ grids and at random poses: lengths to 1e-9 m, moment arms to 1e-6
    (measured: 1.1e-16 m and 3.1e-16), and the same wrap objects on OpenSim's current path, in the
    same order, on every sample."""
    from tests.model.paths_oracle import opensim_paths, opensim_wrap_points, osimlite_wrap_points
    Q = poses()
    names, _, L0, MA0 = opensim_paths(TORUS, Q)
    assert names == model.path_names
    L, MA = model.path_lengths_and_moment_arms(Q)
    np.testing.assert_allclose(L, L0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(MA, MA0, rtol=0, atol=1e-6)
    assert opensim_wrap_points(TORUS, Q) == osimlite_wrap_points(model, Q)


@oracle
def test_following_opensims_iteration_is_what_makes_the_lengths_equal(model, monkeypatch):
    """OpenSim's lmdif stops at ftol = xtol = 1e-4: the lengths at the point its iteration would
    converge to differ from OpenSim's by more than 1e-7 m somewhere on the grid (measured 5.2e-6;
    SciPy's MINPACK from the same start: 4.9e-6), while osimlite's step-by-step lmdif agrees."""
    from tests.model.paths_oracle import opensim_paths
    Q = grid()
    _, _, L0, _ = opensim_paths(TORUS, Q, moment_arms=False)
    L = model.path_lengths(Q)
    lmdif = wt.lmdif1

    def converged(fcn, x=0.0, **kw):
        u, info, nfev = lmdif(fcn, x, **kw)
        return lmdif(fcn, u, ftol=1e-15, xtol=1e-15)

    monkeypatch.setattr(wt, "lmdif1", converged)
    L_conv = osimlite.read_model(TORUS).path_lengths(Q)
    assert np.abs(L - L0).max() <= 1e-12
    assert np.abs(L_conv - L0).max() > 1e-7


def random_torus_model(path, n: int = 24, seed: int = 11) -> None:
    """A model of ``n`` PathActuators, each over its own WrapTorus of random placement, radii and
    quadrant, from a ground point to a point of the pinned arm (written from torus_edge_cases.osim)."""
    import re
    rng = np.random.default_rng(seed)
    text = TORUS.read_text()
    tori, forces = [], []
    for k in range(n):
        inner = rng.uniform(0.005, 0.03)
        outer = inner + rng.uniform(0.005, 0.06)
        rot = " ".join(f"{v:.17g}" for v in rng.uniform(-np.pi, np.pi, 3))
        tr = " ".join(f"{v:.17g}" for v in rng.uniform(-0.03, 0.03, 3))
        quad = rng.choice(["all", "all", "+x", "-x", "+y", "-y", "+z", "-z"])
        tori.append(f'<WrapTorus name="rt{k}">\n<active>true</active>\n<xyz_body_rotation>{rot}</xyz_body_rotation>\n'
                    f'<translation>{tr}</translation>\n<quadrant>{quad}</quadrant>\n<inner_radius>{inner:.17g}</inner_radius>\n'
                    f'<outer_radius>{outer:.17g}</outer_radius></WrapTorus>\n')
        o = " ".join(f"{v:.17g}" for v in (-0.3, *rng.uniform(-0.06, 0.06, 2)))
        i = " ".join(f"{v:.17g}" for v in (0.3, *rng.uniform(-0.06, 0.06, 2)))
        forces.append(f'<PathActuator name="rt{k}">\n<GeometryPath name="path">\n<PathPointSet>\n<objects>\n'
                      f'<PathPoint name="o">\n<socket_parent_frame>/ground</socket_parent_frame>\n<location>{o}</location></PathPoint>\n'
                      f'<PathPoint name="i">\n<socket_parent_frame>/bodyset/arm</socket_parent_frame>\n<location>{i}</location></PathPoint>'
                      f'</objects>\n</PathPointSet>\n<PathWrapSet>\n<objects>\n<PathWrap name="pw">\n<wrap_object>rt{k}</wrap_object>\n'
                      f'</PathWrap>\n</objects>\n</PathWrapSet></GeometryPath>\n<optimal_force>1</optimal_force></PathActuator>\n')
    text = re.sub(r"(<Ground name=\"ground\">\n<WrapObjectSet name=\"wrapobjectset\">\n<objects>\n)",
                  lambda m: m.group(1) + "".join(tori), text, count=1)
    text = re.sub(r"(<ForceSet name=\"forceset\">\n<objects>\n).*?(</objects>\n<groups /></ForceSet>)",
                  lambda m: m.group(1) + "".join(forces) + m.group(2), text, count=1, flags=re.S)
    path.write_text(text)


@oracle
def test_random_tori_equal_opensim(tmp_path):
    """24 tori of random placement, radii and quadrant, on a 41-point θ grid: the same wrap on
    every sample as OpenSim, lengths to 1e-9 m, moment arms to 1e-6."""
    from tests.model.paths_oracle import opensim_paths, opensim_wrap_points, osimlite_wrap_points
    f = tmp_path / "random_tori.osim"
    random_torus_model(f)
    m = osimlite.read_model(f)
    Q = grid(41, 0.02)
    names, _, L0, MA0 = opensim_paths(f, Q)
    assert names == m.path_names
    L, MA = m.path_lengths_and_moment_arms(Q)
    W = osimlite_wrap_points(m, Q)
    assert opensim_wrap_points(f, Q) == W
    on = np.array([[bool(w) for w in row] for row in W])
    assert on.any(axis=0).sum() >= 12 and (~on).any(axis=0).sum() >= 12   # most tori switch
    np.testing.assert_allclose(L, L0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(MA, MA0, rtol=0, atol=1e-6)
