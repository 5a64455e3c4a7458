"""The full Price S01 + S02 study report, built once per session (local processes, cached):
the Dask test and the browser test start from it."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from ..conftest import REPO, SHARED

STUDY = REPO / "fixtures" / "report" / "price2019_S01_S02.toml"


@pytest.fixture(scope="session")
def study(tmp_path_factory):
    """(folder, Report) of ``fixtures/report/price2019_S01_S02.toml`` (60 IK runs, 2 local
    processes); its cache is ``folder / "cache"``."""
    pytest.importorskip("matplotlib")
    if not (SHARED / "price2019" / "S01").is_dir():
        pytest.skip(f"shared data not found at {SHARED}")
    from osimlite.report import build_report
    d = tmp_path_factory.mktemp("study")
    old = os.environ.get("OSIMLITE_SHARED_DATA")
    os.environ["OSIMLITE_SHARED_DATA"] = str(SHARED)
    try:
        rep = build_report(STUDY, d / "local" / "report.html", jobs=2, cache_dir=d / "cache")
    finally:
        if old is None:
            os.environ.pop("OSIMLITE_SHARED_DATA", None)
        else:
            os.environ["OSIMLITE_SHARED_DATA"] = old
    assert rep.ok, rep.runs.failed
    return Path(d), rep
