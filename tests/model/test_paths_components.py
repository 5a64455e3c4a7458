"""Path-carrying forces outside the ForceSet (``formats/paths/components_forces.osim``): the model's
``<components>`` (written after the ForceSet), a component's ``<components>`` and a body's, read as
paths in OpenSim's component order and equal to OpenSim 4.6."""
from __future__ import annotations

import numpy as np
import pandas as pd

import osimlite
from osimlite.analyze.muscle_analysis import muscle_analysis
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
