"""Shared test fixtures: where the shared OpenSim data live, and the OpenSim oracle."""
from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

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
