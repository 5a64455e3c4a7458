"""Subject mode never held back by its own early stopping (issue 22, item 2).

The cause found: early stopping counted its patience (5 iterations without a better admissible
validation iterate) from the best iterate of the *whole* search, so after a λ-path stage that
ended by patience, the next stage (λ/10, a fresh L-BFGS run without curvature memory, whose
first step is a short steepest-descent step) was stopped after ONE iteration unless that very
step beat the best validation RMS — and the path then ended for "no improvement". On the
subjects of the issue this cut the λ path short (subject E: 19 evaluations in all). Now every
search run gets its own patience.

The case is constructed: a scripted validation curve (stage 0 improves, then stalls for five
iterations; the next stage's first step is slightly worse, its later ones better) on the demo
model, fitted for real. The report logs each search run (λ, iterations, why it stopped), the
path's stopping reason and the validation curve.
"""
from __future__ import annotations

import warnings

import numpy as np

import osimlite
from osimlite import demo
from osimlite.refine import Trial, refine_markers
from osimlite.refine.markers import EARLY_STOPPING_PATIENCE
from osimlite.refine.validation import ValidationTracker

SETUP = demo.DEMO_DIR / "demo_walk_IK_Setup.xml"


def scripted_tracker(monkeypatch, curve):
    """ValidationTracker whose RMS after the start follows ``curve`` (fractions of the start RMS)
    per record, then rises; the IK it re-solves is real."""
    real = ValidationTracker._rms
    calls = {"n": 0, "start": None}

    def fake(self):
        rms = real(self)
        k = calls["n"]
        calls["n"] += 1
        if k <= 1:                          # __init__ and the start's record (iteration 0)
            calls["start"] = rms.copy()
            return rms
        k -= 2
        v = curve[k] if k < len(curve) else curve[-1] + 0.001 * (k - len(curve))
        return calls["start"] * v
    monkeypatch.setattr(ValidationTracker, "_rms", fake)


def test_a_lambda_stage_gets_its_own_patience(monkeypatch):
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")
    full = Trial.from_setup(SETUP)
    t0, t1 = full.time_range
    first = Trial.from_setup(SETUP, time_range=(t0, 0.5 * (t0 + t1)))
    second = Trial.from_setup(SETUP, time_range=(0.5 * (t0 + t1), t1))
    second.name = "second_half"
    stage0 = [0.9, 0.8, 0.7, 0.72, 0.72, 0.72, 0.72, 0.72]      # best at iteration 3, then 5 stalled
    stage1 = [0.71, 0.65, 0.6, 0.55, 0.6, 0.6, 0.6, 0.6, 0.6]    # first step worse, then better
    scripted_tracker(monkeypatch, stage0 + stage1 + [0.62] * 40)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = refine_markers(model, [first], validation_trials=[second], markers=None, locked=(), tilt_weight=0,
                             regularization=0.02)
    runs = res.settings["search_runs"]
    assert runs[0]["stop"] == "validation" and runs[0]["iterations"] == len(stage0)
    # the second stage is not cut after one iteration: it runs to its own best + patience
    assert runs[1]["lambda"] == 0.002 and runs[1]["iterations"] >= EARLY_STOPPING_PATIENCE
    assert runs[1]["best_iteration"] == len(stage0) + 4 and runs[1]["best_mean_rms_mm"] < runs[0]["best_mean_rms_mm"]
    assert res.settings["regularization_chosen"] == 0.002
    assert res.validation.stopped_early_at == len(stage0) + 4
    # the report carries the path, its stopping reason and the curve
    rep = res.report()
    assert rep["settings"]["search_runs"] == runs and rep["settings"]["regularization_path_stop"]
    assert [h["iteration"] for h in rep["validation"]["history"]][:3] == [0, 1, 2]
    assert any(ln.startswith("search run: λ = 0.002") for ln in res.log)


def test_one_trial_prior_chosen_from_the_trial_itself():
    """regularization="auto" (issue 22, item 1): with no validation trials, λ is chosen by 2-fold
    cross-validation over the trial's halves in time. The demo's displaced markers are well
    determined (synthetic data, no soft-tissue artefact): the halves choose a weak prior, and
    the markers end much nearer their true places than with the fixed λ = 0.02."""
    import json
    truth = json.loads((demo.DEMO_DIR / "truth.json").read_text())
    markers = list(truth["displaced_by"])
    model = osimlite.read_model(demo.DEMO_DIR / "demo_manual.osim")

    def worst_error(res):
        return max(np.linalg.norm(res.model.marker(n).location - np.array(truth["true_locations"][n]))
                   for n in markers)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fixed = refine_markers(model, SETUP, markers=markers, locked=(), tilt_weight=0)
        auto = refine_markers(model, SETUP, markers=markers, locked=(), tilt_weight=0, regularization="auto")
    ev = auto.settings["regularization_auto"]
    assert len(ev["folds"]) == 2 and all(f["regularization_chosen"] < 0.02 for f in ev["folds"])
    assert auto.settings["regularization"] == ev["regularization"] < 0.02
    assert worst_error(auto) < 0.5 * worst_error(fixed) and worst_error(auto) < 0.001
    assert auto.after[0].rms_mm < fixed.after[0].rms_mm
    import pytest
    from osimlite.refine import RefineError
    with pytest.raises(RefineError, match="auto"):
        refine_markers(model, SETUP, markers=markers, locked=(), regularization="automatic")
