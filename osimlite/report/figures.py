"""The report's figures (matplotlib, Agg canvas, PNG): errors in **mm**, angles in **degrees**.

* Fig. 1 — per trial, the RMS change (%) of each model against the baseline, fitted trials
  and validation trials in different colours, trials made worse flagged (red outline, ▲).
* Fig. 2 — RMS and maximum marker error by condition and model (bars: mean ± SD across
  trials; symbols: each subject's mean).
* Fig. 3 — error on the sweep condition and refinement time against the convergence
  threshold (only when the manifest lists a sweep).
* Fig. 4 — joint angles over the normalised gait cycle (0–100 % of each trial's IK frames),
  mean ± SD across a subject's trials, one line per model.

Figures are built on :class:`matplotlib.figure.Figure` (no pyplot state) and rendered with
the Agg canvas.
"""
from __future__ import annotations

import io
import math
from dataclasses import dataclass, field

import numpy as np

from .manifest import Manifest
from .runs import RunSet
from .tables import ALL, STUDY, Tables, coordinate_values, joint_angle_names, normalise_cycle

#: Fig. 1 colours (and the page's): fitted trials, validation trials, role unknown; worse.
ROLE_COLOURS = {"fitted": "#6a3d9a", "validation": "#2a9d8f", "unknown": "#8c8c8c"}
WORSE_COLOUR = "#c0162b"
MAX_PANELS = 12
SUBJECT_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">", "h", "p")
DPI = 110


def _require_mpl():
    try:
        import matplotlib  # noqa: F401
        from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401
        from matplotlib.figure import Figure
    except ModuleNotFoundError:  # pragma: no cover - depends on the environment
        from ..errors import OsimliteError
        raise OsimliteError("the report needs matplotlib: pip install 'osimlite[report]'") from None
    return Figure


def _colours(n: int) -> list:
    from matplotlib import colormaps
    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


@dataclass
class FigureOut:
    """A rendered figure and the text it carries (checked by the tests)."""
    name: str
    title: str
    caption: str
    png: bytes
    texts: dict[str, list[str]] = field(default_factory=dict)   # suptitle, titles, xlabels, ylabels, legend


def figure_texts(fig) -> dict[str, list[str]]:
    """Titles, axis labels and legend entries of a figure."""
    out: dict[str, list[str]] = {"suptitle": [], "titles": [], "xlabels": [], "ylabels": [], "legend": []}
    if getattr(fig, "_suptitle", None) is not None:
        out["suptitle"].append(fig._suptitle.get_text())
    legends = list(fig.legends)
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        out["titles"].append(ax.get_title())
        out["xlabels"].append(ax.get_xlabel())
        out["ylabels"].append(ax.get_ylabel())
        if ax.get_legend() is not None:
            legends.append(ax.get_legend())
    for lg in legends:
        out["legend"] += [t.get_text() for t in lg.get_texts()]
    return out


def render_png(fig) -> bytes:
    """PNG bytes of a figure (Agg canvas)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


# ---------------------------------------------------------------------- Fig. 1
def fig_trials(tables: Tables, manifest: Manifest):
    """Fig. 1: per subject × model, each trial's RMS change (%) against the baseline; bars
    coloured by role (fitted / validation), worse trials outlined in red and marked ▲.
    None when there is no model to compare."""
    Figure = _require_mpl()
    from matplotlib.patches import Patch
    t = tables.trials
    t = t[(t["model"] != manifest.baseline) & t["model"].isin(manifest.models) & t["rms_change_pct"].notna()]
    panels = [(s.id, m) for s in manifest.subjects for m in manifest.models
              if ((t["subject"] == s.id) & (t["model"] == m)).any()]
    if not panels:
        return None
    shown = panels[:MAX_PANELS]
    ncol = 2 if len(shown) > 1 else 1
    nrow = math.ceil(len(shown) / ncol)
    fig = Figure(figsize=(12, 3.1 * nrow + 0.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrow, ncol, squeeze=False)).ravel()
    order = {c: i for i, c in enumerate(manifest.conditions)}
    rank = {"fitted": 0, "validation": 1, "unknown": 2}
    for ax, (sid, m) in zip(axes, shown):
        d = t[(t["subject"] == sid) & (t["model"] == m)].copy()
        keys = [(rank.get(r, 3), order.get(c, 99), n) for r, c, n in zip(d["role"], d["condition"], d["trial"])]
        d = d.iloc[sorted(range(len(d)), key=keys.__getitem__)]
        x = np.arange(len(d))
        y = d["rms_change_pct"].to_numpy(float)
        worse = d["worse"].to_numpy(bool)
        cols = [ROLE_COLOURS.get(r, ROLE_COLOURS["unknown"]) for r in d["role"]]
        ax.bar(x, y, 0.75, color=cols, edgecolor=[WORSE_COLOUR if w else c for w, c in zip(worse, cols)],
               linewidth=[2.2 if w else 0.5 for w in worse])
        if worse.any():
            top = np.nanmax(np.abs(y)) if np.isfinite(y).any() else 1.0
            ax.scatter(x[worse], y[worse] + 0.04 * top, marker="^", s=40, color=WORSE_COLOUR, zorder=3)
        ax.axhline(0, color="0.3", lw=0.8)
        labels = [n[len(sid) + 1:] if n.startswith(sid + "_") else n for n in d["trial"]]
        ax.set_xticks(x, labels, rotation=60, ha="right", fontsize=7)
        ax.set_ylabel("RMS change vs baseline (%)")
        ax.set_xlabel("Trial")
        n_w = int(worse.sum())
        ax.set_title(f"{sid}: {m} vs {manifest.baseline}" + (f" — {n_w} trial{'s' if n_w != 1 else ''} worse"
                                                             if n_w else ""), fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    for ax in axes[len(shown):]:
        ax.set_visible(False)
    handles = [Patch(color=ROLE_COLOURS["fitted"], label="fitted trial"),
               Patch(color=ROLE_COLOURS["validation"], label="validation trial"),
               Patch(facecolor="white", edgecolor=WORSE_COLOUR, linewidth=2, label="worse than baseline")]
    if (t["role"] == "unknown").any():
        handles.insert(2, Patch(color=ROLE_COLOURS["unknown"], label="not validated"))
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), frameon=False)
    more = f" (first {MAX_PANELS} of {len(panels)} panels)" if len(panels) > MAX_PANELS else ""
    fig.suptitle("Fig. 1 — Per-trial RMS change against the baseline: fitted vs validation trials" + more)
    return fig


# ---------------------------------------------------------------------- Fig. 2
def fig_errors(tables: Tables, manifest: Manifest):
    """Fig. 2: RMS and max marker error (mm) by condition and model, per-subject symbols."""
    Figure = _require_mpl()
    cond = tables.conditions
    levels = [s.id for s in manifest.subjects]
    top = STUDY if (cond["level"] == STUDY).any() else levels[0]
    conditions = [c for c in manifest.conditions if (cond["condition"] == c).any()] + [ALL]
    models = [m for m in manifest.models if (cond["model"] == m).any()]
    colours = _colours(len(models))
    fig = Figure(figsize=(12, 4.6), layout="constrained")
    axes = fig.subplots(1, 2)
    width = 0.8 / max(1, len(models))
    x0 = np.arange(len(conditions))
    for ax, key, label in ((axes[0], "rms", "RMS marker error"), (axes[1], "max", "Maximum marker error")):
        for k, m in enumerate(models):
            xs = x0 - 0.4 + width * (k + 0.5)
            mean, sd = [], []
            for c in conditions:
                r = cond[(cond["level"] == top) & (cond["condition"] == c) & (cond["model"] == m)]
                mean.append(float(r[f"{key}_mean_mm"].iloc[0]) if len(r) else np.nan)
                sd.append(float(r[f"{key}_sd_mm"].iloc[0]) if len(r) else np.nan)
            ax.bar(xs, mean, width * 0.92, yerr=np.nan_to_num(sd), color=colours[k], alpha=0.55,
                   edgecolor=colours[k], capsize=3, label=m, error_kw=dict(elinewidth=1, ecolor="0.25"))
            for j, sid in enumerate(levels):
                ys = []
                for c in conditions:
                    r = cond[(cond["level"] == sid) & (cond["condition"] == c) & (cond["model"] == m)]
                    ys.append(float(r[f"{key}_mean_mm"].iloc[0]) if len(r) else np.nan)
                ax.scatter(xs, ys, marker=SUBJECT_MARKERS[j % len(SUBJECT_MARKERS)], s=30, color=colours[k],
                           edgecolors="k", linewidths=0.7, zorder=3)
        ax.set_xticks(x0, [c if c != ALL else "all trials" for c in conditions])
        ax.set_xlabel("Condition")
        ax.set_ylabel(f"{label} (mm)")
        ax.set_title(label if key == "rms" else f"{label} (each trial's peak)")
        ax.grid(axis="y", alpha=0.3)
        ax.set_ylim(bottom=0)
    from matplotlib.lines import Line2D
    handles, labels = axes[0].get_legend_handles_labels()
    handles += [Line2D([], [], marker=SUBJECT_MARKERS[j % len(SUBJECT_MARKERS)], linestyle="", color="0.6",
                       markeredgecolor="k", label=f"subject {sid}") for j, sid in enumerate(levels)]
    fig.legend(handles=handles, loc="outside right upper", fontsize=8, title="model (bar) /\nsubject mean",
               title_fontsize=8)
    pooled = "all subjects' trials" if top == STUDY else f"{top}'s trials"
    fig.suptitle(f"Fig. 2 — Marker error by condition and model: {manifest.title}\n"
                 f"bars: mean ± SD across {pooled}; symbols: each subject's mean", fontsize=11)
    return fig


# ---------------------------------------------------------------------- Fig. 3
def fig_sweep(tables: Tables, manifest: Manifest):
    """Fig. 3: error (mm) on the sweep condition and refinement time (s) vs threshold (mm); None without a sweep."""
    sw = tables.sweep
    if sw.empty:
        return None
    Figure = _require_mpl()
    fig = Figure(figsize=(11, 4.4), layout="constrained")
    ax_e, ax_t = fig.subplots(1, 2)
    subjects = list(dict.fromkeys(sw["subject"]))
    colours = _colours(max(1, len(subjects)))
    base_rows = tables.conditions[(tables.conditions["model"] == manifest.baseline)
                                  & (tables.conditions["condition"] == manifest.sweep_condition)]
    any_time = False
    for j, sid in enumerate(subjects):
        g = sw[sw["subject"] == sid].sort_values("threshold_mm")
        mk = SUBJECT_MARKERS[j % len(SUBJECT_MARKERS)]
        ax_e.errorbar(g["threshold_mm"], g["rms_mean_mm"], yerr=np.nan_to_num(g["rms_sd_mm"].to_numpy()),
                      marker=mk, color=colours[j], capsize=3, label=f"{sid} refined")
        b = base_rows[base_rows["level"] == sid]
        if len(b):
            ax_e.axhline(float(b["rms_mean_mm"].iloc[0]), color=colours[j], linestyle="--", linewidth=1,
                         label=f"{sid} {manifest.baseline}")
        t = g.dropna(subset=["seconds"])
        if len(t):
            any_time = True
            ax_t.plot(t["threshold_mm"], t["seconds"], marker=mk, color=colours[j], label=sid)
    thr = sw["threshold_mm"].to_numpy()
    for ax in (ax_e, ax_t):
        if thr.min() > 0 and thr.max() / thr.min() >= 10:
            ax.set_xscale("log")
        ax.set_xlabel("Convergence threshold (mm)")
        ax.grid(alpha=0.3)
    ax_e.set_ylabel(f"RMS marker error, {manifest.sweep_condition} trials (mm)")
    ax_e.set_title(f"Error vs threshold (mean ± SD over {manifest.sweep_condition} trials)")
    ax_e.legend(fontsize=8)
    ax_t.set_ylabel("Refinement time (s)")
    ax_t.set_title("Refinement time vs threshold")
    if any_time:
        ax_t.legend(fontsize=8)
    else:
        ax_t.text(0.5, 0.5, "no refinement times in the manifest", ha="center", va="center",
                  transform=ax_t.transAxes, color="0.4")
    fig.suptitle(f"Fig. 3 — Threshold sweep: {manifest.title}")
    return fig


# ---------------------------------------------------------------------- Fig. 4
def cycle_curves(runs: RunSet, subject: str, model: str, coordinate: str, n: int = 101):
    """(pct (n,), mean (n,), sd (n,), n_trials, unit) of a coordinate over a subject's trials."""
    curves, unit = [], "deg"
    for (sid, _, m), r in runs.results.items():
        if sid == subject and m == model and r.ok and coordinate in r.coordinate_names and len(r.times) > 1:
            v, unit = coordinate_values(r, coordinate)
            curves.append(normalise_cycle(r.times, v, n))
    pct = np.linspace(0.0, 100.0, n)
    if not curves:
        return pct, np.full(n, np.nan), np.full(n, np.nan), 0, unit
    a = np.vstack(curves)
    sd = a.std(axis=0, ddof=1) if len(a) > 1 else np.zeros(n)
    return pct, a.mean(axis=0), sd, len(a), unit


def fig_joint_angles(runs: RunSet, manifest: Manifest, subject: str):
    """Fig. 4: a subject's joint angles (deg) over the gait cycle (%), mean ± SD per model."""
    Figure = _require_mpl()
    coords = joint_angle_names(manifest, runs)
    ncol = 3 if len(coords) > 4 else max(1, len(coords))
    nrow = max(1, math.ceil(len(coords) / ncol))
    fig = Figure(figsize=(4.0 * ncol, 2.9 * nrow + 0.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrow, ncol, squeeze=False)).ravel()
    subj = next(s for s in manifest.subjects if s.id == subject)
    models = [m for m in manifest.models if m in subj.models]
    colours = _colours(len(models))
    n_trials = 0
    for ax, c in zip(axes, coords):
        for k, m in enumerate(models):
            pct, mean, sd, n, unit = cycle_curves(runs, subject, m, c)
            n_trials = max(n_trials, n)
            ax.plot(pct, mean, color=colours[k], label=m, linewidth=1.5)
            ax.fill_between(pct, mean - sd, mean + sd, color=colours[k], alpha=0.2, linewidth=0)
        ax.set_title(c)
        ax.set_xlabel("Gait cycle (%)")
        ax.set_ylabel(f"{c} ({'deg' if unit == 'deg' else 'mm'})")
        ax.set_xlim(0, 100)
        ax.grid(alpha=0.3)
    for ax in axes[len(coords):]:
        ax.set_visible(False)
    axes[0].legend(fontsize=8, title="model (mean ± SD)", title_fontsize=8)
    fig.suptitle(f"Fig. 4 — {subject}: joint angles over the normalised gait cycle "
                 f"(mean ± SD of {n_trials} trials)")
    return fig


# ---------------------------------------------------------------------- all
def _out(name: str, fig, caption: str) -> FigureOut:
    texts = figure_texts(fig)
    png = render_png(fig)
    title = texts["suptitle"][0] if texts["suptitle"] else name
    fig.clear()
    return FigureOut(name, title, caption, png, texts)


def build_figures(runs: RunSet, tables: Tables, manifest: Manifest) -> list[FigureOut]:
    """Render Fig. 1 (if a model is compared), Fig. 2, Fig. 3 (if a sweep) and one Fig. 4 per subject."""
    out = []
    f1 = fig_trials(tables, manifest)
    if f1 is not None:
        out.append(_out("fig1_trials", f1, "Each bar: 100·(RMS_model − RMS_baseline)/RMS_baseline on one trial "
                                           "(mean over its IK frames). Purple: a trial the model was fitted on; teal: "
                                           "a validation trial; red outline and ▲: the model is worse than the "
                                           "baseline on that trial."))
    out += [_out("fig2_errors", fig_errors(tables, manifest),
                "Bars: mean ± SD across trials (study level pools every subject's trials); "
                "symbols: each subject's mean. Max error = each trial's peak per-frame maximum.")]
    f3 = fig_sweep(tables, manifest)
    if f3 is not None:
        out.append(_out("fig3_sweep", f3, f"Each refined model scored by IK on the {manifest.sweep_condition} "
                                          "trials; dashed: the baseline model. Times as given in the manifest."))
    for s in manifest.subjects:
        out.append(_out(f"fig4_angles_{s.id}", fig_joint_angles(runs, manifest, s.id),
                        "Each trial's IK frames mapped linearly to 0–100 % (first to last frame of its "
                        "time range) and resampled at 1 % steps; line: mean, band: ± SD across trials."))
    return out
