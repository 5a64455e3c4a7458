"""The report on a Dask distributed cluster (``scheduler=`` / ``--scheduler``) gives
byte-identical tables to the local run (``distributed.LocalCluster`` of 2 worker processes)."""
from __future__ import annotations

import json
import shutil
import sys

import numpy as np
import pytest

from osimlite.parallel import SchedulerError, imap_unordered, scheduler_client

from ..conftest import SHARED
from .conftest import STUDY

distributed = pytest.importorskip("distributed", reason="distributed (the optional 'dask' extra) is not installed")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as c:
        yield c


@pytest.fixture()
def shared_env(monkeypatch):
    monkeypatch.setenv("OSIMLITE_SHARED_DATA", str(SHARED))


PROVENANCE = "runs.csv"      # wall time and cache state per run: differs from one run to the next by design


def _tables(folder):
    """Every result table's bytes (all CSVs but the provenance table)."""
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.csv")) if p.name != PROVENANCE}


def test_dask_tables_are_byte_identical_to_local(study, cluster, tmp_path, shared_env):
    from osimlite.report import build_report, files_dir
    from osimlite.report.runs import cache_load
    d, local = study
    cache = tmp_path / "cache"
    shutil.copytree(d / "cache", cache)
    entries = sorted(cache.glob("*.npz"))
    assert len(entries) == len(local.runs.results) == 60
    dropped = entries[::3]                      # a third of the runs are solved again, on the cluster
    for p in dropped:
        p.unlink()
    rep = build_report(STUDY, tmp_path / "dask" / "report.html", cache_dir=cache, scheduler=cluster.scheduler_address)
    assert rep.ok and rep.n_computed == len(dropped) and rep.n_cached == 60 - len(dropped)
    a, b = _tables(files_dir(local.html_path)), _tables(files_dir(rep.html_path))
    assert a.keys() == b.keys() and {"trials.csv", "conditions.csv", "markers.csv", "angles.csv"} <= a.keys()
    for name in a:
        assert a[name] == b[name], f"{name} differs between the local and the Dask run"
    ja = json.loads((files_dir(local.html_path) / "report.json").read_text())
    jb = json.loads((files_dir(rep.html_path) / "report.json").read_text())
    ja["tables"].pop("runs"), jb["tables"].pop("runs")
    assert ja["tables"] == jb["tables"] and jb["runs"]["computed"] == len(dropped)
    # the runs solved on the cluster are the local ones, to the bit, and are cached again
    for p in dropped:
        key = p.stem
        new = cache_load(cache, key)
        old = cache_load(d / "cache", key)
        assert new is not None and old is not None
        for k in ("times", "coordinates", "marker_errors", "observed"):
            np.testing.assert_array_equal(new[k], old[k])


def test_dask_cli_and_client_object(study, cluster, tmp_path, shared_env):
    from osimlite.report import build_report, files_dir
    from osimlite.report.__main__ import main as cli_main
    d, local = study
    out = tmp_path / "cli.html"
    assert cli_main([str(STUDY), "-o", str(out), "--cache", str(d / "cache"), "-q",
                     "--scheduler", cluster.scheduler_address]) == 0
    assert _tables(files_dir(out)) == _tables(files_dir(local.html_path))
    # a Client (or cluster) object is accepted as well; no cache: every run goes to the cluster
    one = STUDY.parent / "price2019_S01_S02.toml"
    from osimlite.report import load_manifest
    man = load_manifest(one)
    man.subjects = man.subjects[:1]
    man.subjects[0].trials = man.subjects[0].trials[:2]
    with distributed.Client(cluster, set_as_default=False) as client:
        rep = build_report(man, None, use_cache=False, scheduler=client)
    assert rep.ok and rep.n_computed == 4
    for rid, r in rep.runs.results.items():   # other batches (2 trials, not 8): equal to round-off
        np.testing.assert_allclose(r.coordinates, local.runs.results[rid].coordinates, rtol=0, atol=1e-7)


def _square(x):
    return x * x


def _boom(x):
    raise ValueError(f"bad {x}")


def test_imap_unordered_local_and_dask(cluster):
    items = [(i,) for i in range(5)]
    for kw in ({}, {"jobs": 1}, {"jobs": 2}, {"scheduler": cluster.scheduler_address}, {"scheduler": cluster}):
        got = {i: v for i, v, e in imap_unordered(_square, items, **kw)}
        assert got == {i: i * i for i in range(5)}, kw
        errs = [(i, str(e)) for i, v, e in imap_unordered(_boom, [(7,)], **kw)]
        assert errs == [(0, "bad 7")], kw


def test_scheduler_errors(monkeypatch):
    with pytest.raises(SchedulerError, match="cannot connect to the Dask scheduler 'tcp://127.0.0.1:9'"):
        with scheduler_client("tcp://127.0.0.1:9", timeout=2):
            pass
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(SchedulerError, match=r"osimlite\[dask\]"):
        list(imap_unordered(_square, [(1,)], scheduler="tcp://127.0.0.1:8786"))
