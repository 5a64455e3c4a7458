"""osimlite.report: manifest, numbers vs run_ik_setup, definitions, figures, HTML, cache, CLI."""
from __future__ import annotations

import io
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("matplotlib")

from osimlite.ik.tool import run_ik_setup  # noqa: E402
from osimlite.report import ManifestError, build_report, files_dir, load_manifest, parse_manifest  # noqa: E402
from osimlite.report.__main__ import main as cli_main  # noqa: E402
from osimlite.report.manifest import expand_env  # noqa: E402
from osimlite.report.tables import (classify_marker, condition_table, normalise_cycle,  # noqa: E402
                                    percent_change, variance_change)

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "fixtures" / "report" / "price2019_S01_S02.toml"
TRIALS = ("S01_PSF_T06", "S01_M20_T03")
MANUAL = "models/S01_RRA_Model_newmass.osim"
REFINED = "models/S01_no-amp_ALLBODY_auto_marker_place_10tilt_lockedasis.osim"
REFINED_5 = "models/S01_no-amp_ALLBODY_auto_marker_place_10tilt_lockedasis_5conv.osim"


def small_manifest(root: Path, extra_model: bool = False, sweep: bool = True) -> str:
    """2 trials × 2 models of S01 (+ a sweep whose 5 mm point is a sweep-only model file)."""
    models = f'manual = "{MANUAL}"\nrefined_1mm = "{REFINED}"\n'
    if extra_model:
        models += f'refined_5mm = "{REFINED_5}"\n'
    trials = ",\n".join(f'  {{ name = "{t}", condition = "{t.split("_")[1]}", setup = "ik_setup/{t}_IK_Settings.xml" }}'
                        for t in TRIALS)
    sw = ""
    if sweep:
        sw = ('sweep = [\n  { threshold_mm = 1, model = "refined_1mm", seconds = 300 },\n'
              f'  {{ threshold_mm = 5, file = "{REFINED_5}", seconds = 120 }},\n]\n')
    return f'''title = "S01 small"
baseline = "manual"
[figures]
sweep_condition = "PSF"
[[subjects]]
id = "S01"
root = "{root}"
refinement_trial = "S01_PSF_T06"
trials = [
{trials}
]
{sw}
[subjects.models]
{models}'''


@pytest.fixture(scope="module")
def small(shared, tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    man = d / "small.toml"
    man.write_text(small_manifest(shared / "price2019" / "S01"))
    rep = build_report(man, d / "out" / "report.html", jobs=2, cache_dir=d / "cache")
    return d, man, rep


# ---------------------------------------------------------------------- definitions
def test_percent_and_variance_change_on_a_hand_made_table():
    rows = []
    for subj, base, new in (("A", [10.0, 12.0, 14.0], [5.0, 8.0, 8.0]), ("B", [20.0, 20.0, 26.0], [10.0, 11.0, 12.0])):
        for i, (b, n) in enumerate(zip(base, new)):
            for model, v in (("manual", b), ("refined", n)):
                rows.append(dict(subject=subj, trial=f"{subj}{i}", condition="PSF", model=model,
                                 mean_rms_mm=v, max_error_mm=3 * v))
    t = condition_table(pd.DataFrame(rows), "manual")
    a = t[(t.level == "A") & (t.condition == "PSF") & (t.model == "refined")].iloc[0]
    assert a.rms_mean_mm == pytest.approx(7.0) and a.rms_sd_mm == pytest.approx(np.sqrt(3.0))
    assert a.rms_change_pct == pytest.approx(100 * (7 - 12) / 12)           # change of the means
    assert a.rms_var_change_pct == pytest.approx(100 * (3 - 4) / 4)         # sample variances 3 vs 4
    assert a.rms_trial_change_pct == pytest.approx(np.mean([-50.0, -100 / 3, -300 / 7]))
    assert a.max_change_pct == pytest.approx(a.rms_change_pct)             # scale-free
    s = t[(t.level == "study") & (t.condition == "all") & (t.model == "refined")].iloc[0]
    pooled_b, pooled_n = [10, 12, 14, 20, 20, 26], [5, 8, 8, 10, 11, 12]
    assert s.n_trials == 6
    assert s.rms_change_pct == pytest.approx(100 * (np.mean(pooled_n) / np.mean(pooled_b) - 1))
    assert s.rms_var_change_pct == pytest.approx(100 * (np.var(pooled_n, ddof=1) / np.var(pooled_b, ddof=1) - 1))
    base = t[(t.level == "A") & (t.model == "manual")]
    assert base.rms_change_pct.isna().all()
    assert percent_change(5.0, 0.0) != percent_change(5.0, 0.0)              # NaN
    assert variance_change([1.0], [1.0, 2.0]) != variance_change([1.0], [1.0, 2.0])


def test_marker_classes_and_cycle_normalisation():
    assert classify_marker("R.Thigh.Upper.Post", ("*.Thigh.*", "*.Shank.*")) == "tracking"
    assert classify_marker("L.Shank.Lower.Ant", ("*.Thigh.*", "*.Shank.*")) == "tracking"
    assert classify_marker("R.ASIS", ("*.Thigh.*", "*.Shank.*")) == "anatomical"
    t = np.linspace(0.43, 1.53833, 267)
    np.testing.assert_allclose(normalise_cycle(t, 5 * (t - t[0]) / (t[-1] - t[0])), np.linspace(0, 5, 101),
                               atol=1e-12)


# ---------------------------------------------------------------------- manifest
def test_manifest_env_expansion_json_and_errors(shared, tmp_path, monkeypatch):
    monkeypatch.setenv("OSIMLITE_REPORT_TEST_ROOT", str(shared / "price2019" / "S01"))
    assert expand_env("${OSIMLITE_REPORT_TEST_ROOT}/x") == f"{shared / 'price2019' / 'S01'}/x"
    monkeypatch.delenv("OSIMLITE_REPORT_UNSET", raising=False)
    assert expand_env("${OSIMLITE_REPORT_UNSET:-fallback}/y") == "fallback/y"
    with pytest.raises(ManifestError, match="OSIMLITE_REPORT_UNSET"):
        expand_env("${OSIMLITE_REPORT_UNSET}/y")
    doc = {"subjects": [{"id": "S01", "root": "${OSIMLITE_REPORT_TEST_ROOT}",
                         "models": {"manual": MANUAL, "refined": REFINED},
                         "trials": [{"condition": "PSF", "setup": "ik_setup/S01_PSF_T06_IK_Settings.xml"}]}]}
    p = tmp_path / "m.json"
    p.write_text(json.dumps(doc))
    m = load_manifest(p)
    assert m.baseline == "manual" and m.models == ["manual", "refined"] and m.conditions == ["PSF"]
    assert m.subjects[0].trials[0].name == "S01_PSF_T06"              # the setup's tool name
    assert m.subjects[0].models["manual"] == shared / "price2019" / "S01" / MANUAL
    bad = json.loads(json.dumps(doc))
    bad["subjects"][0]["models"]["manual"] = "models/missing.osim"
    with pytest.raises(ManifestError, match="not found"):
        parse_manifest(bad, p)
    with pytest.raises(ManifestError, match="unknown key"):
        parse_manifest({**doc, "colour": "red"}, p)
    with pytest.raises(ManifestError, match="baseline"):
        parse_manifest({**doc, "baseline": "nope"}, p)


def test_demo_manifest_loads(shared):
    m = load_manifest(DEMO)
    assert [s.id for s in m.subjects] == ["S01", "S02"]
    assert m.models == ["manual", "refined_1mm"] and m.conditions == ["PSF", "M20", "P20"]
    assert all(len(s.trials) == 15 for s in m.subjects)
    assert all(p.is_file() for s in m.subjects for p in s.models.values())


# ---------------------------------------------------------------------- the small report
def test_small_report_numbers_equal_run_ik_setup(small, shared):
    _, _, rep = small
    assert rep.ok and rep.n_computed == 5 and rep.n_cached == 0    # 2 × 2 + the sweep-only model on PSF
    tr = rep.tables.trials.set_index(["trial", "model"])
    s01 = shared / "price2019" / "S01"
    for trial in TRIALS:
        for label, model in (("manual", MANUAL), ("refined_1mm", REFINED)):
            ref = run_ik_setup(s01 / "ik_setup" / f"{trial}_IK_Settings.xml", model=str(s01 / model), write=False)
            row = tr.loc[(trial, label)]
            # the report solves a model's runs in one batch (solve_ik_many): equal to the solver's
            # tolerance (1e-7 rad / m; measured: round-off, 1e-16), not bit for bit
            assert row.frames == len(ref.times)
            assert row.mean_rms_mm == pytest.approx(ref.marker_error_rms.mean() * 1000.0, rel=1e-9)
            assert row.max_error_mm == pytest.approx(ref.marker_error_max.max() * 1000.0, rel=1e-9)
            run = rep.runs.get("S01", trial, label)
            np.testing.assert_allclose(run.coordinates, ref.coordinates, rtol=0, atol=1e-7)
            np.testing.assert_allclose(run.marker_errors, ref.marker_errors, rtol=0, atol=1e-7)
            mk = rep.tables.markers
            got = mk[(mk.level == "S01") & (mk.model == label) & (mk.marker == "R.ASIS")]
            assert got.n_trials.iloc[0] == len(TRIALS)
    # the refinement-trial table uses the same numbers
    rf = rep.tables.refinement.iloc[0]
    b, m = tr.loc[("S01_PSF_T06", "manual")].mean_rms_mm, tr.loc[("S01_PSF_T06", "refined_1mm")].mean_rms_mm
    assert rf.trial_rms_change_pct == pytest.approx(100 * (m - b) / b, rel=1e-12)
    sw = rep.tables.sweep.set_index("threshold_mm")
    assert list(sw.index) == [1.0, 5.0] and list(sw.seconds) == [300.0, 120.0]
    assert sw.loc[1.0].rms_mean_mm == tr.loc[("S01_PSF_T06", "refined_1mm")].mean_rms_mm


def test_figures_are_nonblank_and_labelled(small):
    from matplotlib.image import imread
    _, _, rep = small
    names = [f.name for f in rep.figures]
    assert names == ["fig1_trials", "fig2_errors", "fig3_sweep", "fig4_angles_S01"]
    for f in rep.figures:
        img = imread(io.BytesIO(f.png), format="png")
        assert img.ndim == 3 and img.shape[0] > 200 and float(img[..., :3].var()) > 0, f.name
        t = f.texts
        assert t["suptitle"] and t["suptitle"][0].startswith("Fig."), f.name
        assert all(t["titles"]) and all(t["xlabels"]) and all(t["ylabels"]), f.name
        assert t["legend"], f.name
        assert all(re.search(r"\((mm|deg|s|%)\)", y) for y in t["ylabels"]), (f.name, t["ylabels"])
    fig1 = rep.figures[0].texts
    assert fig1["legend"][:3] == ["fitted trial", "validation trial", "worse than baseline"]
    # the refined model is worse than the manual one on S01_M20_T03 (a validation trial)
    assert fig1["titles"] == ["S01: refined_1mm vs manual — 1 trial worse"]
    fig2 = rep.figures[1].texts
    assert "manual" in fig2["legend"] and "refined_1mm" in fig2["legend"] and "subject S01" in fig2["legend"]
    assert all("(%)" in x for x in rep.figures[3].texts["xlabels"])


def test_html_is_self_contained(small):
    d, _, rep = small
    page = rep.html_path.read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    assert not re.search(r"""src\s*=\s*(?!["']?data:)""", page, re.I)   # every src is a data URI
    assert "href=" not in page.lower()
    assert not re.search(r"<\s*(script|link|iframe|object|embed)\b", page, re.I)
    assert not re.search(r"url\s*\(|@import|https?://", page, re.I)
    imgs = re.findall(r"<img\b[^>]*>", page)
    assert len(imgs) == len(rep.figures)
    assert all('src="data:image/png;base64,' in i for i in imgs)
    # the side files: CSV and JSON tables, PNGs
    fd = files_dir(rep.html_path)
    doc = json.loads((fd / "report.json").read_text())
    assert doc["units"]["errors"] == "mm" and len(doc["tables"]["trials"]) == 5
    csv = pd.read_csv(fd / "trials.csv")
    assert np.allclose(np.sort(csv.mean_rms_mm), np.sort(rep.tables.trials.mean_rms_mm), rtol=1e-5)
    assert all((fd / f"{f.name}.png").read_bytes() == f.png for f in rep.figures)


def test_cache_second_run_computes_nothing_and_new_model_only_its_runs(small, shared):
    d, man, rep = small
    again = build_report(man, d / "out" / "report.html", jobs=2, cache_dir=d / "cache")
    assert again.n_computed == 0 and again.n_cached == 5
    assert all(r.cached for r in again.runs.results.values())
    pd.testing.assert_frame_equal(again.tables.conditions, rep.tables.conditions)
    man2 = d / "small_plus.toml"
    man2.write_text(small_manifest(shared / "price2019" / "S01", extra_model=True, sweep=False))
    plus = build_report(man2, None, jobs=2, cache_dir=d / "cache")
    # the sweep's 5 mm file was solved on the PSF trial already; only refined_5mm on M20 is new
    assert sorted(plus.runs.computed) == [("S01", "S01_M20_T03", "refined_5mm")]
    assert plus.n_cached == 5


def test_cli(small, tmp_path):
    d, man, _ = small
    out = tmp_path / "cli.html"
    assert cli_main([str(man), "-o", str(out), "--cache", str(d / "cache"), "-q", "--jobs", "1"]) == 0
    assert out.is_file() and (tmp_path / "cli_files" / "conditions.csv").is_file()
    bad = tmp_path / "bad.toml"
    bad.write_text("title = 'x'\n")
    assert cli_main([str(bad), "-o", str(tmp_path / "bad.html"), "-q"]) == 2   # unusable input (osimlite/cli.py)
    assert not (tmp_path / "bad.html").exists()


# ---------------------------------------------------------------------- fitted vs validation (issue 9 item 6)
def test_fitted_and_validation_trials_and_the_worse_flag(small):
    d, man, rep = small
    v = rep.tables.validation
    assert len(v) == 1
    r = v.iloc[0]
    t = rep.tables.trials.set_index(["trial", "model"])
    # refinement_trial = S01_PSF_T06 means the refined model was fitted on it; the other trial validates
    assert r["fitted_on"] == "S01_PSF_T06" and r["validated"] and r["fitted_n"] == 1 and r["validation_n"] == 1
    assert t.at[("S01_PSF_T06", "refined_1mm"), "role"] == "fitted"
    assert t.at[("S01_M20_T03", "refined_1mm"), "role"] == "validation"
    assert t.at[("S01_M20_T03", "manual"), "role"] == "baseline"
    assert r["validation_rms_before_mm"] == t.at[("S01_M20_T03", "manual"), "mean_rms_mm"]
    assert r["validation_rms_after_mm"] == t.at[("S01_M20_T03", "refined_1mm"), "mean_rms_mm"]
    worse = t.at[("S01_M20_T03", "refined_1mm"), "mean_rms_mm"] > t.at[("S01_M20_T03", "manual"), "mean_rms_mm"]
    assert worse and r["worse"] == 1 and r["worse_trials"] == "S01_M20_T03" and r["validation_worse"] == 1
    assert bool(t.at[("S01_M20_T03", "refined_1mm"), "worse"]) and not t.at[("S01_PSF_T06", "refined_1mm"), "worse"]
    page = rep.html_path.read_text(encoding="utf-8")
    # summary first, then figures, then tables
    assert page.index("<h2 id='summary'>") < page.index("<h2 id='figures'>") < page.index("<img") < \
        page.index("<h2 id='tables'>")
    summary = page[page.index("<h2 id='summary'>"):page.index("<h2 id='figures'>")]
    assert "▲ 1 worse" in summary and "S01_M20_T03" in summary and "chip fitted" in summary
    rows = page[page.index("<table class='trials'>"):]
    assert "<td class='validation'>" in rows and "<td class='fitted'>" in rows and "▲ worse" in rows
    doc = json.loads((files_dir(rep.html_path) / "report.json").read_text())
    assert doc["tables"]["validation"][0]["worse"] == 1


def test_fitted_on_in_the_manifest(small, shared, tmp_path):
    d, man, _ = small
    text = man.read_text()
    both = text + '\n[subjects.fitted_on]\nrefined_1mm = ["S01_PSF_T06", "S01_M20_T03"]\n'
    m2 = tmp_path / "fitted.toml"
    m2.write_text(both)
    rep = build_report(m2, tmp_path / "f.html", jobs=1, cache_dir=d / "cache")
    assert rep.n_computed == 0
    r = rep.tables.validation.iloc[0]
    assert r["fitted_n"] == 2 and r["validation_n"] == 0 and not r["validated"]
    assert set(rep.tables.trials.loc[rep.tables.trials.model == "refined_1mm", "role"]) == {"fitted"}
    assert "not validated" in rep.html_path.read_text(encoding="utf-8")
    for bad, msg in (('nope = ["S01_PSF_T06"]', "'nope' is not one of the subject's models"),
                     ('refined_1mm = ["S01_XX"]', "'S01_XX' is not one of the subject's trials"),
                     ('refined_1mm = ["S01_PSF_T06", "S01_PSF_T06"]', "listed twice"),
                     ('refined_1mm = 3', "expected a list of strings")):
        m3 = tmp_path / "bad.toml"
        m3.write_text(text + f"\n[subjects.fitted_on]\n{bad}\n")
        with pytest.raises(ManifestError, match=re.escape(msg)):
            load_manifest(m3)


def test_manifest_markers_may_be_c3d(shared, tmp_path):
    """A trial's ``markers`` override may be a .c3d (read like the IK reads it)."""
    pytest.importorskip("ezc3d", reason="ezc3d (the optional 'c3d' extra) is not installed")
    from osimlite.formats.trc import read_trc
    from tests.formats.test_c3d import write_c3d
    root = shared / "price2019" / "S01"
    c3d = tmp_path / "T06.c3d"
    write_c3d(c3d, read_trc(root / "trc" / "S01_PSF_T06.trc"))
    man = tmp_path / "c3d.toml"
    man.write_text(f'''title = "c3d"
[[subjects]]
id = "S01"
root = "{root}"
trials = [ {{ name = "T06", condition = "PSF", setup = "ik_setup/S01_PSF_T06_IK_Settings.xml", markers = "{c3d}" }} ]
[subjects.models]
manual = "{MANUAL}"
''')
    rep = build_report(man, None, jobs=1, use_cache=False)
    assert rep.ok, [r.error for r in rep.runs.results.values()]
    direct = run_ik_setup(root / "ik_setup" / "S01_PSF_T06_IK_Settings.xml", model=str(root / MANUAL),
                          markers=str(c3d), write=False)
    got = rep.tables.trials.iloc[0]
    assert got["frames"] == len(direct.times)
    assert got["mean_rms_mm"] == float(direct.marker_error_rms.mean()) * 1000.0
