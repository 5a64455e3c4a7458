"""Path-carrying forces outside the ForceSet (``formats/paths/components_forces.osim``): the model's
``<components>`` (written after the ForceSet), a component's ``<components>`` and a body's, read as
paths in OpenSim's component order and equal to OpenSim 4.6."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import osimlite
from osimlite.analyze.muscle_analysis import muscle_analysis
from osimlite.errors import ModelError
from tests.conftest import CORPUS, oracle

COMPS = CORPUS / "paths" / "components_forces.osim"
# Model.getComponentsList order (measured with OpenSim 4.6): the model's <components> depth first,
# then the bodies' components, then the ForceSet
ORDER = ["cyl_all", "sph_py", "multi", "moving", "cyl_py", "ell_hybrid", "conditional", "torus"]


def test_forces_in_components_are_paths_in_opensims_order():
    m = osimlite.read_model(COMPS)
    assert m.path_names == ORDER
    assert [p.in_forceset for p in m.paths] == [False] * 4 + [True] * 4
    assert np.isfinite(m.path_lengths(m.default_coordinates())).all()


def test_muscle_analysis_has_only_the_forcesets_muscles():
    """OpenSim's MuscleAnalysis takes the ForceSet's muscles (``MuscleAnalysis.cpp``:
    ``updForceSet``): the Thelen2003Muscle held in a body's <components> is not a column."""
    m = osimlite.read_model(COMPS)
    motion = pd.DataFrame({"time": [0.0, 0.1], "theta": [0.0, 0.2], "s": [0.0, 0.01]})
    motion.attrs["inDegrees"] = False
    ma = muscle_analysis(m, motion)
    assert ma.muscles == ["conditional"]


@oracle
def test_forces_in_components_equal_opensim():
    from tests.model.paths_oracle import opensim_paths
    m = osimlite.read_model(COMPS)
    g = np.linspace(-1, 1, 21)
    Q = np.c_[g, np.linspace(-0.1, 0.1, 21)]
    names, _, L0, MA0 = opensim_paths(COMPS, Q)
    assert names == ORDER
    L, MA = m.path_lengths_and_moment_arms(Q)
    np.testing.assert_allclose(L, L0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(MA, MA0, rtol=0, atol=1e-6)


FBP = CORPUS / "paths" / "function_based.osim"


def test_function_based_paths_are_their_functions():
    """cyl_py: L = MultivariatePolynomialFunction(θ, s), r = −∂L/∂q; conditional: L a polynomial of θ
    with its moment arm given by a function (not the derivative), 0 about s."""
    m = osimlite.read_model(FBP)
    Q = np.array([[0.0, 0.0], [0.3, 0.05], [-0.5, -0.02]])
    L, MA = m.path_lengths_and_moment_arms(Q)
    j, k = m.path_names.index("cyl_py"), m.path_names.index("conditional")
    th, s = Q[:, 0], Q[:, 1]
    np.testing.assert_allclose(L[:, j], 0.5 + 0.1 * s - 0.2 * s**2 + 0.05 * th + 0.03 * th * s + 0.4 * th**2, atol=1e-15)
    np.testing.assert_allclose(MA[:, j, 0], -(0.05 + 0.03 * s + 0.8 * th), atol=1e-15)
    np.testing.assert_allclose(MA[:, j, 1], -(0.1 - 0.4 * s + 0.03 * th), atol=1e-15)
    np.testing.assert_allclose(L[:, k], 0.1 * th**2 - 0.3 * th + 0.6, atol=1e-15)
    np.testing.assert_allclose(MA[:, k], np.c_[0.2 * th + 0.25, 0 * th], atol=1e-15)
    np.testing.assert_array_equal(m.path_lengths(Q), L)


def test_a_function_based_path_opensim_would_refuse_raises_for_its_path(tmp_path):
    text = FBP.read_text().replace("<dimension>2</dimension>", "<dimension>1</dimension>").replace(
        "0.5 0.1 -0.2 0.05 0.03 0.4", "0.5 0.1 -0.2")
    f = tmp_path / "bad.osim"
    f.write_text(text)
    m = osimlite.read_model(f)
    with pytest.raises(ModelError, match=r"cyl_py.*expected 2 argument"):
        m.path_lengths(m.default_coordinates())
    assert np.isnan(m.path_lengths(m.default_coordinates(), errors="nan")[m.path_names.index("cyl_py")])


@oracle
def test_function_based_paths_equal_opensim():
    """OpenSim 4.6 reads FunctionBasedPath from a model file: lengths and computeMomentArm equal."""
    from tests.model.paths_oracle import opensim_paths
    m = osimlite.read_model(FBP)
    g = np.linspace(-1, 1, 11)
    Q = np.c_[g, np.linspace(-0.1, 0.1, 11)]
    names, _, L0, MA0 = opensim_paths(FBP, Q)
    assert names == m.path_names
    L, MA = m.path_lengths_and_moment_arms(Q)
    np.testing.assert_allclose(L, L0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(MA, MA0, rtol=0, atol=1e-12)
