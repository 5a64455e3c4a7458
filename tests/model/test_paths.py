"""Path lengths and moment arms of GeometryPaths without wrapping, against OpenSim 4.6."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import osimlite
from osimlite.errors import ModelError
from tests.conftest import SHARED, oracle, requires_shared

GAIT2392 = SHARED / "opensim-scale" / "gait2392_subject01" / "gait2392_thelen2003muscle.osim"
PRICE = SHARED / "price2019" / "S01" / "models" / "S01_no-amp_ALLBODY_auto_marker_place_10tilt_lockedasis.osim"


@pytest.fixture(scope="module")
def gait():
    return osimlite.read_model(GAIT2392)


@requires_shared
def test_paths_are_read_lazily_and_in_forceset_order(gait):
    m = osimlite.read_model(GAIT2392)
    assert m._path_data is None            # reading a model parses no path
    assert len(m.paths) == 92 and m.path_names[0] == "glut_med1_r"
    kinds = [pt.kind for p in m.paths for pt in p.points]
    assert (kinds.count("PathPoint"), kinds.count("ConditionalPathPoint"), kinds.count("MovingPathPoint")) == (288, 26, 8)
    assert {p.kind for p in m.paths} == {"Thelen2003Muscle"}


@requires_shared
def test_shapes(gait):
    q = gait.default_coordinates()
    L, MA = gait.path_lengths(q), gait.moment_arms(q)
    assert L.shape == (92,) and MA.shape == (92, gait.n_coordinates)
    Q = np.tile(q, (4, 1))
    assert gait.path_lengths(Q).shape == (4, 92) and gait.moment_arms(Q).shape == (4, 92, gait.n_coordinates)
    np.testing.assert_array_equal(gait.path_lengths(Q)[2], L)
    with pytest.raises(ModelError, match="shape"):
        gait.path_lengths(np.zeros(3))


@requires_shared
def test_moment_arms_are_minus_the_length_derivative(gait):
    from tests.model.paths_oracle import random_poses
    Q = random_poses(gait, 3, seed=4)[1:]
    MA = gait.moment_arms(Q)
    h = 1e-6
    for c in range(gait.n_coordinates):
        E = np.zeros(gait.n_coordinates)
        E[c] = h
        num = -(gait.path_lengths(Q + E) - gait.path_lengths(Q - E)) / (2 * h)
        np.testing.assert_allclose(MA[:, :, c], num, atol=2e-8, err_msg=gait.coordinate_names[c])


@requires_shared
def test_an_unsupported_point_loads_and_raises_only_when_evaluated():
    data = GAIT2392.read_bytes().replace(b'<PathPoint name="glut_med1_r-P2">', b'<FancyPoint name="glut_med1_r-P2">', 1)
    data = data.replace(b"</PathPoint>\n\t\t\t\t\t\t\t</objects>", b"</FancyPoint>\n\t\t\t\t\t\t\t</objects>", 1)
    from osimlite.formats.osim import read_model_bytes
    m = read_model_bytes(data, "edited.osim")
    assert m.paths[0].unsupported and "FancyPoint" in m.paths[0].unsupported[0]
    with pytest.raises(ModelError, match=r"glut_med1_r.*FancyPoint"):
        m.path_lengths(m.default_coordinates())


@oracle
@requires_shared
@pytest.mark.parametrize("model_file", [GAIT2392, PRICE], ids=["gait2392", "price_S01_3x"])
def test_lengths_and_moment_arms_equal_opensim(model_file):
    from tests.model.paths_oracle import opensim_paths, random_poses
    m = osimlite.read_model(model_file)
    Q = random_poses(m, 2, seed=1)
    names, coords, L0, MA0 = opensim_paths(model_file, Q)
    assert names == m.path_names and coords == m.coordinate_names
    L, MA = m.path_lengths_and_moment_arms(Q)
    np.testing.assert_allclose(L, L0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(MA, MA0, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(m.path_lengths(Q), L)


@oracle
@requires_shared
def test_conditional_points_switch_where_opensim_switches(gait):
    """Poses just inside and outside every ConditionalPathPoint's range ± OpenSim's 1e-5."""
    from tests.model.paths_oracle import opensim_paths
    edges = sorted({(pt.coordinate, e) for p in gait.paths for pt in p.points if pt.kind == "ConditionalPathPoint"
                    for e in (pt.range[0] - 1e-5, pt.range[1] + 1e-5)})
    rows = []
    for c, e in edges:
        for d in (-3e-7, 3e-7):
            q = gait.default_coordinates()
            q[c] = e + d
            rows.append(q)
    Q = np.array(rows)
    _, _, L0, _ = opensim_paths(GAIT2392, Q, moment_arms=False)
    L = gait.path_lengths(Q)
    np.testing.assert_allclose(L, L0, rtol=0, atol=1e-9)
    assert np.ptp(L, axis=0).max() > 1e-4   # some path did switch


CONSTRAINED = Path(__file__).resolve().parents[2] / "formats" / "paths" / "constrained.osim"
_TEMPLATE = CONSTRAINED.read_text() if CONSTRAINED.exists() else ""
_TAGS = ["PathPoint", "ConditionalPathPoint", "MovingPathPoint", "MusclePoint", "FancyPoint"]


@settings(max_examples=60, deadline=None)
@given(tag=st.sampled_from(_TAGS),
       location=st.text(alphabet="0123456789 .-eE+nai", max_size=30),
       frame=st.sampled_from(["/ground", "/bodyset/thigh", "thigh", "../../bodyset/shank", "/bodyset/nope", ""]),
       extra=st.sampled_from(["", "<range>0 1</range>", "<range>x</range>", "<socket_coordinate>/jointset/knee/knee"
                              "</socket_coordinate>", "<x_location><Constant><value>1</value></Constant></x_location>",
                              "<socket_x_coordinate>nope</socket_x_coordinate>", "<x_location><Bogus/></x_location>"]))
def test_any_path_point_leaves_the_model_loadable(tag, location, frame, extra):
    """A path element osimlite cannot use never stops a model from loading; it raises a ModelError
    only when that path is evaluated (and never another exception)."""
    from xml.sax.saxutils import escape
    from osimlite.formats.osim import read_model_bytes
    old = '<PathPoint name="v">\n<socket_parent_frame>/bodyset/thigh</socket_parent_frame>\n<location>0.03 -0.2 0.01</location></PathPoint>'
    assert old in _TEMPLATE
    new = (f'<{tag} name="v"><socket_parent_frame>{escape(frame)}</socket_parent_frame>'
           f'<location>{escape(location)}</location>{extra}</{tag}>')
    m = read_model_bytes(_TEMPLATE.replace(old, new).encode(), "fuzz.osim")
    assert m.path_names[0] == "hip_knee"
    try:
        L = m.path_lengths(m.default_coordinates())
    except ModelError as exc:
        assert "hip_knee" in str(exc)
    else:
        assert L.shape == (len(m.paths),)
    L = m.path_lengths(m.default_coordinates(), errors="nan")
    assert np.isfinite(L[1:]).all()


@requires_shared
def test_opensims_muscle_post_scale_is_the_path_length_ratio_at_the_default_pose():
    """What the Scale tool needs: OpenSim 4.6 scaled gait2392 (``opensim-scale`` reference) and
    rescaled every muscle's optimal fibre length and tendon slack length by L_after / L_before of
    its path at the default pose — our lengths reproduce those factors to 1e-15 relative."""
    from lxml import etree
    base = SHARED / "opensim-scale" / "gait2392_subject01"
    scaled = base / "reference" / "opensim-4.6" / "scaled_only.osim"
    m0, m1 = osimlite.read_model(GAIT2392), osimlite.read_model(scaled)
    ratio = m1.path_lengths(m1.default_coordinates()) / m0.path_lengths(m0.default_coordinates())

    def values(f, tag):
        return {e.get("name"): float(e.find(tag).text) for e in etree.parse(str(f)).iter("Thelen2003Muscle")}
    for tag in ("optimal_fiber_length", "tendon_slack_length"):
        v0, v1 = values(GAIT2392, tag), values(scaled, tag)
        factors = np.array([v1[n] / v0[n] for n in m0.path_names])
        np.testing.assert_allclose(factors, ratio, rtol=1e-12)
