"""The report's tables (pandas DataFrames, errors in **mm**, angles in **degrees**).

Definitions (also in ``docs/report.md``), for a group G of trials (one subject's trials of
a condition, or every subject's at study level) and a model M against the baseline B:

* trial values: ``mean_rms_mm`` = mean over the trial's IK frames of OpenSim's per-frame
  marker RMS; ``max_error_mm`` = the largest per-frame maximum marker error of the trial
  (peak); ``mean_max_error_mm`` = mean over frames of the per-frame maximum.
* ``*_mean_mm``, ``*_sd_mm``: mean and sample SD (ddof = 1) of the trial values over G.
* ``*_change_pct`` = 100 · (mean_G(M) − mean_G(B)) / mean_G(B)   (the paper's % change).
* ``*_var_change_pct`` = 100 · (var_G(M) − var_G(B)) / var_G(B), var = sample variance
  across G's trials (the paper's variance change).
* ``*_trial_change_pct`` = mean over G of 100 · (x_t(M) − x_t(B)) / x_t(B)   (paired).
Changes use the trials of G solved with both models.

Fitted and validation trials (``fitted_on`` in the manifest, else ``refinement_trial``): a
model's trial is ``fitted`` if the model was fitted on it, ``validation`` otherwise;
``baseline`` for the baseline model and ``unknown`` when the manifest does not say what a
model was fitted on. A trial is ``worse`` when the model's mean RMS exceeds the baseline's
on that trial.
"""
from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .manifest import Manifest
from .runs import RunResult, RunSet

STUDY = "study"
ALL = "all"
METRICS = {"rms": "mean_rms_mm", "max": "max_error_mm"}


@dataclass
class Tables:
    """Every table of the report."""
    trials: pd.DataFrame          # one row per subject × trial × model
    conditions: pd.DataFrame      # per level (subject or study) × condition (and 'all') × model
    refinement: pd.DataFrame      # refinement trial vs the other trials, per subject and study
    validation: pd.DataFrame      # per subject × model: fitted vs validation trials, before/after, worse
    markers: pd.DataFrame         # per level × marker × model: mean error (mm)
    marker_classes: pd.DataFrame  # per level × class (anatomical / tracking) × model
    angles: pd.DataFrame          # per level × coordinate × model: |q − q_baseline| (deg)
    sweep: pd.DataFrame           # per subject × threshold: error on the sweep condition and time
    failures: pd.DataFrame = field(default_factory=pd.DataFrame)
    runs: pd.DataFrame = field(default_factory=pd.DataFrame)   # provenance: seconds, cache (differs run to run)

    def as_dict(self) -> dict[str, pd.DataFrame]:
        return {"trials": self.trials, "conditions": self.conditions, "refinement": self.refinement,
                "validation": self.validation,
                "markers": self.markers, "marker_classes": self.marker_classes, "angles": self.angles,
                "sweep": self.sweep, "failures": self.failures, "runs": self.runs}


# ---------------------------------------------------------------------- definitions
def percent_change(new: float, base: float) -> float:
    """100 · (new − base) / base; NaN when base is 0 or either is NaN."""
    if not np.isfinite(new) or not np.isfinite(base) or base == 0:
        return float("nan")
    return 100.0 * (new - base) / base


def variance_change(new: np.ndarray, base: np.ndarray) -> float:
    """100 · (var(new) − var(base)) / var(base), sample variances (ddof = 1) across trials."""
    new, base = np.asarray(new, float), np.asarray(base, float)
    if len(new) < 2 or len(base) < 2:
        return float("nan")
    return percent_change(float(np.var(new, ddof=1)), float(np.var(base, ddof=1)))


def _sd(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1)) if len(x) > 1 else float("nan")


def classify_marker(name: str, tracking: tuple[str, ...]) -> str:
    """'tracking' if the name matches one of the fnmatch patterns, else 'anatomical'."""
    return "tracking" if any(fnmatch.fnmatchcase(name, p) for p in tracking) else "anatomical"


# ---------------------------------------------------------------------- trials
def trial_table(runs: RunSet) -> pd.DataFrame:
    """Per subject × trial × model: frames, mean RMS, peak max, mean max error (mm). Only
    results: how a run went (wall time, cache) is in :func:`run_table`, so that the same
    inputs give the same bytes wherever the runs were solved."""
    rows = []
    for r in runs.results.values():
        if not r.ok or len(r.times) == 0:
            continue
        rms, mx = r.marker_error_rms, r.marker_error_max        # m, as IKResult's
        s = r.spec
        rows.append(dict(subject=s.subject, trial=s.trial, condition=s.condition, model=s.model,
                         frames=len(r.times), mean_rms_mm=float(rms.mean()) * 1000.0,
                         max_error_mm=float(mx.max()) * 1000.0, mean_max_error_mm=float(mx.mean()) * 1000.0))
    cols = ["subject", "trial", "condition", "model", "frames", "mean_rms_mm", "max_error_mm",
            "mean_max_error_mm"]
    return pd.DataFrame(rows, columns=cols)


def run_table(runs: RunSet) -> pd.DataFrame:
    """Per run, how it went: IK wall time (s, when it was solved), whether it came from the cache."""
    rows = [dict(subject=r.spec.subject, trial=r.spec.trial, model=r.spec.model, ok=r.ok, ik_seconds=r.seconds,
                 cached=r.cached) for r in runs.results.values()]
    return pd.DataFrame(rows, columns=["subject", "trial", "model", "ok", "ik_seconds", "cached"])


def failure_table(runs: RunSet) -> pd.DataFrame:
    rows = [dict(subject=r.spec.subject, trial=r.spec.trial, model=r.spec.model, error=r.error)
            for r in runs.results.values() if not r.ok]
    return pd.DataFrame(rows, columns=["subject", "trial", "model", "error"])


# ---------------------------------------------------------------------- conditions
def _group_rows(g: pd.DataFrame, level: str, condition: str, models: list[str], baseline: str) -> list[dict]:
    out = []
    wide = {k: g.pivot_table(index=["subject", "trial"], columns="model", values=col, aggfunc="first")
            for k, col in METRICS.items()}
    for m in models:
        if m not in wide["rms"].columns:
            continue
        row: dict = dict(level=level, condition=condition, model=m)
        row["n_trials"] = int(wide["rms"][m].notna().sum())
        for k, w in wide.items():
            x = w[m].dropna().to_numpy()
            row[f"{k}_mean_mm"] = float(x.mean()) if len(x) else float("nan")
            row[f"{k}_sd_mm"] = _sd(x)
        for k, w in wide.items():
            if m == baseline or baseline not in w.columns:
                row[f"{k}_change_pct"] = row[f"{k}_var_change_pct"] = row[f"{k}_trial_change_pct"] = float("nan")
                continue
            pair = w[[baseline, m]].dropna()
            b, x = pair[baseline].to_numpy(), pair[m].to_numpy()
            row[f"{k}_change_pct"] = percent_change(x.mean(), b.mean()) if len(b) else float("nan")
            row[f"{k}_var_change_pct"] = variance_change(x, b)
            row[f"{k}_trial_change_pct"] = float(np.mean(100.0 * (x - b) / b)) if len(b) else float("nan")
        out.append(row)
    return out


CONDITION_COLUMNS = ["level", "condition", "model", "n_trials", "rms_mean_mm", "rms_sd_mm", "max_mean_mm",
                     "max_sd_mm", "rms_change_pct", "max_change_pct", "rms_var_change_pct", "max_var_change_pct",
                     "rms_trial_change_pct", "max_trial_change_pct"]


def condition_table(trials: pd.DataFrame, baseline: str, models: list[str] | None = None,
                    conditions: list[str] | None = None, study: bool = True) -> pd.DataFrame:
    """Per subject (and pooled 'study' level) × condition (and 'all') × model: mean ± SD across
    trials and the changes against ``baseline`` as defined in the module docstring.

    ``trials`` needs columns subject, trial, condition, model, mean_rms_mm, max_error_mm.
    """
    models = models or list(dict.fromkeys(trials["model"]))
    conditions = conditions or list(dict.fromkeys(trials["condition"]))
    rows: list[dict] = []
    subjects = list(dict.fromkeys(trials["subject"]))
    levels = [(s, trials[trials["subject"] == s]) for s in subjects]
    if study:
        levels.append((STUDY, trials))
    for level, df in levels:
        for c in conditions:
            g = df[df["condition"] == c]
            if len(g):
                rows += _group_rows(g, level, c, models, baseline)
        if len(df):
            rows += _group_rows(df, level, ALL, models, baseline)
    return pd.DataFrame(rows, columns=CONDITION_COLUMNS)


# ---------------------------------------------------------------------- refinement trial vs others
def refinement_table(trials: pd.DataFrame, manifest: Manifest) -> pd.DataFrame:
    """Per subject with a ``refinement_trial``: its change, and the changes over the other trials."""
    rows = []
    base = manifest.baseline
    for s in manifest.subjects:
        if s.refinement_trial is None:
            continue
        df = trials[trials["subject"] == s.id]
        rms = df.pivot_table(index="trial", columns="model", values="mean_rms_mm", aggfunc="first")
        mx = df.pivot_table(index="trial", columns="model", values="max_error_mm", aggfunc="first")
        if base not in rms.columns or s.refinement_trial not in rms.index:
            continue
        for m in manifest.models:
            if m == base or m not in rms.columns:
                continue
            others = rms.drop(index=s.refinement_trial)[[base, m]].dropna()
            others_mx = mx.drop(index=s.refinement_trial)[[base, m]].dropna()
            b, x = others[base].to_numpy(), others[m].to_numpy()
            rows.append(dict(
                level=s.id, model=m, refinement_trial=s.refinement_trial,
                trial_rms_base_mm=rms.at[s.refinement_trial, base], trial_rms_mm=rms.at[s.refinement_trial, m],
                trial_rms_change_pct=percent_change(rms.at[s.refinement_trial, m], rms.at[s.refinement_trial, base]),
                trial_max_change_pct=percent_change(mx.at[s.refinement_trial, m], mx.at[s.refinement_trial, base]),
                others_n=len(others),
                others_rms_trial_change_pct=float(np.mean(100 * (x - b) / b)) if len(b) else float("nan"),
                others_rms_change_pct=percent_change(x.mean(), b.mean()) if len(b) else float("nan"),
                others_max_change_pct=percent_change(others_mx[m].mean(), others_mx[base].mean())
                if len(others_mx) else float("nan"),
                others_worse=int((x > b).sum())))
    cols = ["level", "model", "refinement_trial", "trial_rms_base_mm", "trial_rms_mm", "trial_rms_change_pct",
            "trial_max_change_pct", "others_n", "others_rms_trial_change_pct", "others_rms_change_pct",
            "others_max_change_pct", "others_worse"]
    out = pd.DataFrame(rows, columns=cols)
    if out["level"].nunique() > 1:
        num = [c for c in cols if c not in ("level", "model", "refinement_trial")]
        study = out.groupby("model", sort=False)[num].mean().reset_index()
        study["others_n"] = out.groupby("model", sort=False)["others_n"].sum().to_numpy()
        study["others_worse"] = out.groupby("model", sort=False)["others_worse"].sum().to_numpy()
        study.insert(0, "level", STUDY)
        study.insert(2, "refinement_trial", "(mean of subjects)")
        out = pd.concat([out, study[cols]], ignore_index=True)
    return out


# ---------------------------------------------------------------------- fitted vs validation
ROLES = ("fitted", "validation", "baseline", "unknown")


def annotate_roles(trials: pd.DataFrame, manifest: Manifest) -> pd.DataFrame:
    """``trials`` plus ``role`` (see the module doc), ``baseline_rms_mm``, ``rms_change_pct``
    (vs the baseline on the same trial) and ``worse`` (RMS above the baseline's)."""
    out = trials.copy()
    subj = {s.id: s for s in manifest.subjects}
    base = out[out["model"] == manifest.baseline].set_index(["subject", "trial"])["mean_rms_mm"]
    roles, brms = [], []
    for sid, tr, m in zip(out["subject"], out["trial"], out["model"]):
        s = subj.get(sid)
        fitted = s.fitted_trials(m, manifest.baseline) if s is not None else None
        roles.append("baseline" if m == manifest.baseline else "unknown" if fitted is None
                     else "fitted" if tr in fitted else "validation")
        brms.append(float(base.get((sid, tr), np.nan)))
    out["role"] = pd.Series(roles, index=out.index, dtype=object)
    out["baseline_rms_mm"] = np.array(brms, dtype=float)
    b = out["baseline_rms_mm"].to_numpy()
    x = out["mean_rms_mm"].to_numpy(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        out["rms_change_pct"] = np.where((out["model"] != manifest.baseline) & (b > 0), 100 * (x - b) / b, np.nan)
    out["worse"] = (out["model"] != manifest.baseline) & np.isfinite(b) & (x > b)
    return out


def validation_table(trials: pd.DataFrame, manifest: Manifest) -> pd.DataFrame:
    """Per subject × model (not the baseline): mean RMS (mm) of the baseline ("before") and of
    the model ("after") over its fitted trials and over its validation trials, the % change
    of the means, and the trials made worse (names joined by spaces)."""
    rows = []
    for s in manifest.subjects:
        for m in manifest.models:
            if m == manifest.baseline:
                continue
            d = trials[(trials["subject"] == s.id) & (trials["model"] == m) & trials["baseline_rms_mm"].notna()]
            if d.empty:
                continue
            fitted = s.fitted_trials(m, manifest.baseline)
            row: dict = dict(subject=s.id, model=m, fitted_on=" ".join(fitted) if fitted is not None else "",
                             validated=bool(fitted is not None and (d["role"] == "validation").any()))
            for role in ("fitted", "validation"):
                g = d[d["role"] == role]
                before, after = g["baseline_rms_mm"].to_numpy(), g["mean_rms_mm"].to_numpy()
                row[f"{role}_n"] = int(len(g))
                row[f"{role}_rms_before_mm"] = float(before.mean()) if len(g) else float("nan")
                row[f"{role}_rms_after_mm"] = float(after.mean()) if len(g) else float("nan")
                row[f"{role}_rms_change_pct"] = percent_change(after.mean(), before.mean()) if len(g) else float("nan")
                row[f"{role}_worse"] = int(g["worse"].sum())
            row["worse"] = int(d["worse"].sum())
            row["worse_trials"] = " ".join(d.loc[d["worse"], "trial"])
            rows.append(row)
    cols = ["subject", "model", "fitted_on", "validated"] + [
        f"{r}_{k}" for r in ("fitted", "validation")
        for k in ("n", "rms_before_mm", "rms_after_mm", "rms_change_pct", "worse")] + ["worse", "worse_trials"]
    return pd.DataFrame(rows, columns=cols)


# ---------------------------------------------------------------------- markers
def _levels(manifest, df) -> list:
    """(level, rows): each subject's rows, then all of them as the study when there are several."""
    levels = [(s.id, df[df["subject"] == s.id]) for s in manifest.subjects]
    if len(manifest.subjects) > 1:
        levels.append((STUDY, df))
    return levels


def _marker_means(r: RunResult) -> dict[str, float]:
    """Mean error (mm) of each marker over the frames where it was observed."""
    out = {}
    for i, n in enumerate(r.marker_names):
        sel = r.observed[:, i]
        if sel.any():
            out[n] = float(r.marker_errors[sel, i].mean() * 1000.0)
    return out


def marker_table(runs: RunSet, manifest: Manifest) -> pd.DataFrame:
    """Per level × marker × model: mean over trials of the marker's per-trial mean error (mm)."""
    per = []
    for r in runs.results.values():
        if r.ok and r.spec.model in manifest.models:
            for n, v in _marker_means(r).items():
                per.append(dict(subject=r.spec.subject, trial=r.spec.trial, model=r.spec.model, marker=n, err=v))
    cols = ["level", "marker", "marker_class", "model", "n_trials", "mean_error_mm", "change_pct"]
    if not per:
        return pd.DataFrame(columns=cols)
    df = pd.DataFrame(per)
    levels = _levels(manifest, df)
    rows = []
    for level, d in levels:
        g = d.groupby(["marker", "model"], sort=False)["err"].agg(["mean", "count"])
        markers = list(dict.fromkeys(d["marker"]))
        for mk in markers:
            base = g["mean"].get((mk, manifest.baseline), float("nan"))
            for m in manifest.models:
                if (mk, m) not in g.index:
                    continue
                v = float(g.at[(mk, m), "mean"])
                rows.append(dict(level=level, marker=mk, marker_class=classify_marker(mk, manifest.tracking),
                                 model=m, n_trials=int(g.at[(mk, m), "count"]), mean_error_mm=v,
                                 change_pct=float("nan") if m == manifest.baseline else percent_change(v, base)))
    return pd.DataFrame(rows, columns=cols)


def marker_class_table(markers: pd.DataFrame, baseline: str) -> pd.DataFrame:
    """Per level × class × model: mean over the class's markers of their mean error (mm)."""
    cols = ["level", "marker_class", "model", "n_markers", "mean_error_mm", "change_pct"]
    if markers.empty:
        return pd.DataFrame(columns=cols)
    g = (markers.groupby(["level", "marker_class", "model"], sort=False)["mean_error_mm"]
         .agg(["mean", "count"]).reset_index())
    rows = []
    for _, r in g.iterrows():
        b = g[(g["level"] == r["level"]) & (g["marker_class"] == r["marker_class"]) & (g["model"] == baseline)]
        bv = float(b["mean"].iloc[0]) if len(b) else float("nan")
        rows.append(dict(level=r["level"], marker_class=r["marker_class"], model=r["model"],
                         n_markers=int(r["count"]), mean_error_mm=float(r["mean"]),
                         change_pct=float("nan") if r["model"] == baseline else percent_change(float(r["mean"]), bv)))
    return pd.DataFrame(rows, columns=cols)


# ---------------------------------------------------------------------- joint angles
def coordinate_values(r: RunResult, name: str) -> tuple[np.ndarray, str]:
    """A coordinate's trajectory in display units: degrees if rotational, else mm."""
    i = r.coordinate_names.index(name)
    q = r.coordinates[:, i]
    if r.motion_types[i] == 1:
        return np.rad2deg(q), "deg"
    return q * 1000.0, "mm"


def normalise_cycle(times: np.ndarray, values: np.ndarray, n: int = 101) -> np.ndarray:
    """Resample ``values`` linearly onto 0…100 % of the trial (first to last IK frame), n points."""
    times = np.asarray(times, float)
    if len(times) < 2:
        return np.full(n, np.nan)
    pct = 100.0 * (times - times[0]) / (times[-1] - times[0])
    return np.interp(np.linspace(0.0, 100.0, n), pct, values)


def joint_angle_names(manifest: Manifest, runs: RunSet) -> list[str]:
    """The manifest's joint angles present in the results (else the first 9 rotational ones)."""
    names: list[str] = []
    for r in runs.results.values():
        if r.ok:
            names = r.coordinate_names
            present = [c for c in manifest.joint_angles if c in names]
            if present:
                return present
            return [c for c, t in zip(r.coordinate_names, r.motion_types) if t == 1][:9]
    return names


def angle_table(runs: RunSet, manifest: Manifest) -> pd.DataFrame:
    """Per level × coordinate × model: mean and peak |q − q_baseline| over frames and trials (deg / mm)."""
    coords = joint_angle_names(manifest, runs)
    per = []
    base = manifest.baseline
    for (sid, trial, model), r in runs.results.items():
        if model == base or model not in manifest.models or not r.ok:
            continue
        b = runs.get(sid, trial, base)
        if b is None or not b.ok:
            continue
        common, ib, ir = np.intersect1d(b.times, r.times, return_indices=True)
        if not len(common):
            continue
        for c in coords:
            if c not in r.coordinate_names or c not in b.coordinate_names:
                continue
            qr, unit = coordinate_values(r, c)
            qb, _ = coordinate_values(b, c)
            d = np.abs(qr[ir] - qb[ib])
            per.append(dict(subject=sid, model=model, coordinate=c, unit=unit, mean=d.mean(), peak=d.max()))
    cols = ["level", "coordinate", "unit", "model", "n_trials", "mean_abs_diff", "max_abs_diff"]
    if not per:
        return pd.DataFrame(columns=cols)
    df = pd.DataFrame(per)
    levels = _levels(manifest, df)
    rows = []
    for level, d in levels:
        for (c, unit, m), g in d.groupby(["coordinate", "unit", "model"], sort=False):
            rows.append(dict(level=level, coordinate=c, unit=unit, model=m, n_trials=len(g),
                             mean_abs_diff=float(g["mean"].mean()), max_abs_diff=float(g["peak"].max())))
    return pd.DataFrame(rows, columns=cols)


# ---------------------------------------------------------------------- threshold sweep
def sweep_table(trials: pd.DataFrame, manifest: Manifest) -> pd.DataFrame:
    """Per subject × threshold: RMS/max (mm) over the sweep condition's trials, refinement seconds."""
    rows = []
    for s in manifest.subjects:
        for p in s.sweep:
            g = trials[(trials["subject"] == s.id) & (trials["model"] == p.model)
                       & (trials["condition"] == manifest.sweep_condition)]
            x, m = g["mean_rms_mm"].to_numpy(), g["max_error_mm"].to_numpy()
            rows.append(dict(subject=s.id, threshold_mm=p.threshold_mm, model=p.model,
                             condition=manifest.sweep_condition, n_trials=len(g),
                             rms_mean_mm=float(x.mean()) if len(x) else float("nan"), rms_sd_mm=_sd(x),
                             max_mean_mm=float(m.mean()) if len(m) else float("nan"), max_sd_mm=_sd(m),
                             seconds=float("nan") if p.seconds is None else p.seconds))
    cols = ["subject", "threshold_mm", "model", "condition", "n_trials", "rms_mean_mm", "rms_sd_mm",
            "max_mean_mm", "max_sd_mm", "seconds"]
    return pd.DataFrame(rows, columns=cols)


# ---------------------------------------------------------------------- all
def build_tables(runs: RunSet, manifest: Manifest) -> Tables:
    """Every table of the report from the runs."""
    trials = annotate_roles(trial_table(runs), manifest)
    compared = trials[trials["model"].isin(manifest.models)]
    conditions = condition_table(compared, manifest.baseline, manifest.models, manifest.conditions,
                                 study=len(manifest.subjects) > 1)
    markers = marker_table(runs, manifest)
    return Tables(trials=trials, conditions=conditions, refinement=refinement_table(compared, manifest),
                  validation=validation_table(compared, manifest),
                  markers=markers, marker_classes=marker_class_table(markers, manifest.baseline),
                  angles=angle_table(runs, manifest), sweep=sweep_table(trials, manifest),
                  failures=failure_table(runs), runs=run_table(runs))
