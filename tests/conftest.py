"""Shared test fixtures: where the shared OpenSim data live, and the OpenSim oracle."""
from __future__ import annotations

import importlib.util
import os
import shutil
from pathlib import Path

import numpy as np

import pytest
from hypothesis import settings

# Hypothesis profiles (select with --hypothesis-profile=NAME): "fast" is the normal run (100
# examples per property, as hypothesis' own default); "long" is the fuzzing campaign of
# docs/validate.md (10,000 examples per property, e.g. per reader in tests/fuzz/).
settings.register_profile("fast", max_examples=100)
settings.register_profile("long", max_examples=10_000)
settings.load_profile("fast")

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("OSIMLITE_SHARED_DATA", REPO.parent / "shared" / "data")).resolve()
FIXTURES = REPO / "fixtures"
CORPUS = REPO / "formats"

HAVE_OPENSIM = importlib.util.find_spec("opensim") is not None

requires_shared = pytest.mark.skipif(not SHARED.is_dir(), reason=f"shared data not found at {SHARED}")
oracle = pytest.mark.skipif(not HAVE_OPENSIM, reason="opensim (the oracle) is not installed")


@pytest.fixture(scope="session")
def shared() -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"shared data not found at {SHARED}")
    return SHARED


def copy_demo(dst: Path) -> Path:
    """Copy the demo the package ships (model, trial, setups) into ``dst``; returns ``dst``."""
    from osimlite import demo
    for f in demo.DEMO_DIR.iterdir():
        if f.is_file():
            shutil.copy2(f, dst / f.name)
    return dst


@pytest.fixture()
def demo_dir(tmp_path) -> Path:
    """A scratch copy of the shipped demo (tests may edit or overwrite its files)."""
    return copy_demo(tmp_path)


def objective_excess(model, setup, q_ours: np.ndarray, q_opensim: np.ndarray) -> np.ndarray:
    """Per frame, osimlite's IK objective (``opensim-semantics.md`` §6.4) at our coordinates minus
    at OpenSim's (T, n_coords in rad/m), for the problem the IK ``setup`` poses on ``model``."""
    from osimlite.ik.problem import build_problem
    from osimlite.ik.setup import read_ik_setup
    from osimlite.ik.solver import BatchSolver
    from osimlite.ik.tool import setup_tasks
    st = read_ik_setup(setup)
    w, ct = setup_tasks(st)
    pr = build_problem(model, st.resolve_path(st.marker_file, "marker_file"), w, ct, st.time_range)
    solver = BatchSolver(pr)
    frames = np.arange(len(q_opensim))
    return solver.objective(q_ours[:, pr.free], frames) - solver.objective(q_opensim[:, pr.free], frames)
