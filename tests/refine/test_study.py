"""A study on a cluster (issue 22, item 3): ``python -m osimlite.refine --subject 'study/*/ik_setup'
--scheduler ADDRESS`` refines every subject as one Dask task, writes each subject's outputs as
it finishes and one study summary; a worker lost mid-task is rerun without a half-written file.

The study is S01 + S02 of the shared Price data cut down to keep the test short: three trials
per subject (one fitted, two validating) on a 0.2 s window (48 frames) of each.
"""
from __future__ import annotations

import json
import re
import time
import warnings

import numpy as np
import pytest

import osimlite
from osimlite.refine.__main__ import main as refine_main
from osimlite.refine.study import (FAULT_KILL_ONCE, StudyOptions, find_study_subjects, is_study, refine_study,
                                   subject_names)
from osimlite.refine.subject import refine_subject
from osimlite.refine.tool import subject_inputs
from tests.conftest import SHARED, requires_shared

TRIALS = {"S01": ("S01_M20_T10", "S01_P20_T21", "S01_PSF_T11"), "S02": ("S02_M20_T09", "S02_P20_T24", "S02_PSF_T03")}
WINDOW = 0.2


def make_study(root):
    """study/S0x/ik_setup/*.xml: a few of each subject's IK setups, absolute paths, short window."""
    for subj, trials in TRIALS.items():
        src = SHARED / "price2019" / subj / "ik_setup"
        dst = root / "study" / subj / "ik_setup"
        dst.mkdir(parents=True)
        for t in trials:
            text = (src / f"{t}_IK_Settings.xml").read_text().replace("../", f"{(SHARED / 'price2019' / subj).as_posix()}/")
            m = re.search(r"<time_range>\s*([0-9.eE+-]+)", text)
            t0 = float(m.group(1))
            text = re.sub(r"<time_range>[^<]*</time_range>", f"<time_range>{t0} {t0 + WINDOW}</time_range>", text)
            (dst / f"{t}_IK_Settings.xml").write_text(text)
    return root / "study"


def one_by_one(folder, n_fit=1):
    paths, _, model, locked, tilt = subject_inputs(folder)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return refine_subject(paths, model=model, n_fit=n_fit, locked=locked, tilt_weight=tilt)


def test_subject_names_and_study_detection(tmp_path):
    for s in ("A", "B"):
        (tmp_path / "st" / s / "ik_setup").mkdir(parents=True)
    folders = find_study_subjects(str(tmp_path / "st" / "*" / "ik_setup"))
    assert subject_names(folders) == ["A", "B"]
    assert is_study(str(tmp_path / "st" / "*" / "ik_setup")) and not is_study(str(tmp_path / "st" / "A"))
    assert subject_names([tmp_path / "st" / "A" / "ik_setup"]) == ["A"]
    assert refine_main(["--subject", str(tmp_path / "none*" / "x"), "--scheduler", "tcp://127.0.0.1:1", "-q"]) == 2


@requires_shared
def test_study_on_a_local_cluster_equals_one_by_one_and_survives_a_lost_worker(tmp_path, monkeypatch, capsys):
    distributed = pytest.importorskip("distributed")
    study = make_study(tmp_path)
    flag = tmp_path / "kill-once"
    flag.write_text("")
    monkeypatch.setenv(FAULT_KILL_ONCE, str(flag))     # the first task to start kills its worker
    out = tmp_path / "out"
    t0 = time.perf_counter()
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=50) as cluster:
        rc = refine_main(["--subject", str(study / "*" / "ik_setup"), "--scheduler", cluster.scheduler_address,
                          "--n-fit", "1", "--out-dir", str(out), "-q"])
    seconds = time.perf_counter() - t0
    assert rc == 0, capsys.readouterr().err
    assert not flag.exists()                             # a worker was lost mid-task, and the task rerun
    summary = json.loads((out / "refine_study_summary.json").read_text())
    assert [r["subject"] for r in summary["subjects"]] == ["S01", "S02"]
    assert summary["done"] == summary["of"] == 2
    assert "S01" in (out / "refine_study_summary.txt").read_text()
    assert not list(out.glob(".*.tmp"))                  # no half-written output
    monkeypatch.delenv(FAULT_KILL_ONCE)
    for row in summary["subjects"]:
        name = row["subject"]
        assert row["status"] == "ok" and len(row["fitted"]) == 1 and len(row["validation"]) == 2
        ref = one_by_one(study / name / "ik_setup")
        got = osimlite.read_model(out / f"{name}_refined.osim")
        for m, d in ref.displacements.items():         # the same model as the subject run alone
            assert np.allclose(got.marker(m).location, ref.model.marker(m).location, atol=1e-6), m
        rep = json.loads((out / f"{name}_refine_report.json").read_text())
        assert rep["validation"]["mean_rms_reduction_percent"]["all"] == pytest.approx(
            ref.validation.as_dict()["mean_rms_reduction_percent"]["all"], abs=0.05)
        assert row["largest_move_mm"] == pytest.approx(rep["largest_move_mm"])
        assert row["fitted_reduction_percent"] > 0 and row["seconds"] > 0
        assert (out / f"{name}_refine.log").read_text().count("Eval") >= 2
    print(f"study of 2 subjects on a 1-worker LocalCluster with one lost worker: {seconds:.1f} s")


def test_a_failing_subject_is_recorded_and_the_others_go_on(tmp_path):
    for s in ("S03", "S04"):
        (tmp_path / "study" / s / "ik_setup").mkdir(parents=True)   # subject folders without IK setups
    res = refine_study(str(tmp_path / "study" / "*" / "ik_setup"), tmp_path / "o", StudyOptions(n_fit=1))
    assert res.failed == ["S03", "S04"]
    rows = json.loads((tmp_path / "o" / "refine_study_summary.json").read_text())["subjects"]
    assert [r["status"] for r in rows] == ["failed", "failed"] and all("no IK setup" in r["error"] for r in rows)
    assert refine_main(["--subject", str(tmp_path / "study" / "*" / "ik_setup"), "--out-dir", str(tmp_path / "o"),
                        "-q"]) == 1
