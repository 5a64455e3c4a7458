"""Shared test fixtures: where the shared OpenSim data live, and the OpenSim oracle."""
from __future__ import annotations

import importlib.util
import os
from pathlib import Path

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
