"""One self-contained HTML page: inline CSS, tables inline, figures as base64 ``data:`` URIs.

The page loads nothing: no scripts, no style sheets, no links, no remote or local files.
"""
from __future__ import annotations

import base64
import datetime as _dt
import html
from dataclasses import dataclass

import pandas as pd

from .figures import ROLE_COLOURS, WORSE_COLOUR, FigureOut
from .manifest import Manifest
from .runs import RunSet
from .tables import ALL, STUDY, Tables

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,Helvetica,Arial,sans-serif;margin:1.5em auto;
max-width:1200px;padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
h3{margin-bottom:.3em}
table{border-collapse:collapse;font-size:.85em;margin:.5em 0 1em}
th,td{border:1px solid #ccc;padding:2px 6px;text-align:right}th{background:#f3f3f3}
td:first-child,th:first-child{text-align:left}
.meta{color:#555;font-size:.9em}.neg{color:#1a7f37}.pos{color:#b42318}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ddd}figcaption{font-size:.85em;color:#444}
code{background:#f5f5f5;padding:0 3px}.warn{color:#8a5a00}
.scroll{max-width:100%;overflow-x:auto}
.chip{display:inline-block;padding:0 .45em;border-radius:.6em;font-size:.8em;color:#fff;white-space:nowrap}
.chip.fitted{background:FITTED}.chip.validation{background:VALIDATION}.chip.unknown{background:UNKNOWN}
td.fitted{background:#efe8f6}td.validation{background:#e3f4f1}
.worse{color:WORSE;font-weight:600;white-space:nowrap}.ok{color:#1a7f37}
table.summary td,table.summary th{padding:3px 8px}table.summary td:nth-child(-n+3),table.trials td:nth-child(-n+3){text-align:left}
nav.toc{font-size:.9em}nav.toc span{margin-right:1em}
""".replace("FITTED", ROLE_COLOURS["fitted"]).replace("VALIDATION", ROLE_COLOURS["validation"]).replace(
    "UNKNOWN", ROLE_COLOURS["unknown"]).replace("WORSE", WORSE_COLOUR)


@dataclass
class PageInfo:
    """What the page says about the run itself."""
    version: str
    manifest_name: str
    seconds: float
    outputs: list[str]


def _fmt_table(df: pd.DataFrame, index: bool = False) -> str:
    """A DataFrame as an HTML table: mm to 2 decimals, % to 1, counts as integers."""
    if df is None or df.empty:
        return "<p><em>(empty)</em></p>"
    formatters = {}
    for c in df.columns:
        name = str(c[-1] if isinstance(c, tuple) else c)
        if pd.api.types.is_bool_dtype(df[c]):
            continue
        if pd.api.types.is_integer_dtype(df[c]):
            formatters[c] = lambda v: f"{v:d}"
        elif pd.api.types.is_float_dtype(df[c]):
            if "pct" in name or "%" in name:
                formatters[c] = lambda v: "" if pd.isna(v) else f"{v:+.1f}"
            elif "seconds" in name or name.endswith("_s"):
                formatters[c] = lambda v: "" if pd.isna(v) else f"{v:.2f}"
            else:
                formatters[c] = lambda v: "" if pd.isna(v) else f"{v:.2f}"
    return ('<div class="scroll">' + df.to_html(index=index, escape=True, border=0, formatters=formatters, na_rep="")
            + "</div>")


def _img(fig: FigureOut) -> str:
    data = base64.b64encode(fig.png).decode("ascii")
    return (f'<figure id="{html.escape(fig.name)}"><img alt="{html.escape(fig.title)}" '
            f'src="data:image/png;base64,{data}"><figcaption><b>{html.escape(fig.title)}.</b> '
            f'{html.escape(fig.caption)}</figcaption></figure>')


def _headline(tables: Tables, manifest: Manifest) -> str:
    cond = tables.conditions
    top = STUDY if (cond["level"] == STUDY).any() else manifest.subjects[0].id
    items = []
    for m in manifest.models[1:]:
        r = cond[(cond["level"] == top) & (cond["condition"] == ALL) & (cond["model"] == m)]
        b = cond[(cond["level"] == top) & (cond["condition"] == ALL) & (cond["model"] == manifest.baseline)]
        if not len(r) or not len(b):
            continue
        r, b = r.iloc[0], b.iloc[0]
        items.append(
            f"<li><b>{html.escape(m)}</b> vs <b>{html.escape(manifest.baseline)}</b> over all "
            f"{int(r['n_trials'])} trials ({'study' if top == STUDY else html.escape(top)}): RMS "
            f"{b['rms_mean_mm']:.2f} ± {b['rms_sd_mm']:.2f} → {r['rms_mean_mm']:.2f} ± {r['rms_sd_mm']:.2f} mm "
            f"({r['rms_change_pct']:+.1f} %; variance {r['rms_var_change_pct']:+.1f} %), max "
            f"{b['max_mean_mm']:.1f} ± {b['max_sd_mm']:.1f} → {r['max_mean_mm']:.1f} ± {r['max_sd_mm']:.1f} mm "
            f"({r['max_change_pct']:+.1f} %; variance {r['max_var_change_pct']:+.1f} %).</li>")
    return "<ul>" + "".join(items) + "</ul>" if items else ""


def _trials_wide(trials: pd.DataFrame, models: list[str]) -> pd.DataFrame:
    if trials.empty:
        return trials
    w = trials.pivot_table(index=["subject", "trial", "condition"], columns="model",
                           values=["mean_rms_mm", "max_error_mm"], aggfunc="first")
    cols = [(v, m) for m in models for v in ("mean_rms_mm", "max_error_mm") if (v, m) in w.columns]
    w = w[cols]
    w.columns = [f"{m} {'RMS' if v == 'mean_rms_mm' else 'max'} (mm)" for v, m in cols]
    return w.reset_index()


def _markers_wide(markers: pd.DataFrame, level: str, cls: str, models: list[str], baseline: str) -> pd.DataFrame:
    d = markers[(markers["level"] == level) & (markers["marker_class"] == cls)]
    if d.empty:
        return d
    w = d.pivot_table(index="marker", columns="model", values="mean_error_mm", aggfunc="first", sort=False)
    out = pd.DataFrame({"marker": w.index})
    for m in models:
        if m in w.columns:
            out[f"{m} (mm)"] = w[m].to_numpy()
    for m in models:
        if m != baseline and m in w.columns and baseline in w.columns:
            out[f"{m} change (pct)"] = (100 * (w[m] - w[baseline]) / w[baseline]).to_numpy()
    return out


def _conditions_wide(cond: pd.DataFrame, models: list[str], baseline: str) -> pd.DataFrame:
    """One row per condition: mean ± SD per model, then each model's changes (%) vs the baseline."""
    rows = []
    for c in dict.fromkeys(cond["condition"]):
        g = cond[cond["condition"] == c].set_index("model")
        row = {"condition": c if c != ALL else "all trials", "n": int(g["n_trials"].max())}
        for m in models:
            if m in g.index:
                r = g.loc[m]
                row[f"{m} RMS (mm)"] = f"{r['rms_mean_mm']:.2f} ± {r['rms_sd_mm']:.2f}"
                row[f"{m} max (mm)"] = f"{r['max_mean_mm']:.1f} ± {r['max_sd_mm']:.1f}"
        for m in models:
            if m != baseline and m in g.index:
                r = g.loc[m]
                for k, lab in (("rms_change_pct", "RMS Δ"), ("rms_var_change_pct", "RMS var Δ"),
                               ("max_change_pct", "max Δ"), ("max_var_change_pct", "max var Δ"),
                               ("rms_trial_change_pct", "RMS paired Δ")):
                    row[f"{m} {lab} (%)"] = "" if pd.isna(r[k]) else f"{r[k]:+.1f}"
        rows.append(row)
    return pd.DataFrame(rows)


def _mm(v) -> str:
    return "–" if v is None or pd.isna(v) else f"{v:.2f}"


def _before_after(r, role: str) -> str:
    n = int(r[f"{role}_n"])
    if n == 0:
        return "<td>–</td>"
    ch = r[f"{role}_rms_change_pct"]
    cls = "neg" if ch < 0 else "pos"
    return (f"<td class='{role}'>{_mm(r[f'{role}_rms_before_mm'])} → {_mm(r[f'{role}_rms_after_mm'])} mm "
            f"<span class='{cls}'>({ch:+.1f} %)</span> <span class='meta'>n={n}</span></td>")


def _summary(tables: Tables, manifest: Manifest) -> str:
    """Per subject × model: RMS before → after on fitted and validation trials, trials worse."""
    e = html.escape
    v = tables.validation
    if v is None or v.empty:
        return (f"<p>Only the baseline model <b>{e(manifest.baseline)}</b> was run: nothing to compare.</p>")
    rows = ["<div class='scroll'><table class='summary'><thead><tr><th>subject</th><th>model</th><th>fitted on</th>"
            f"<th><span class='chip fitted'>fitted</span> trials: RMS {e(manifest.baseline)} → model</th>"
            f"<th><span class='chip validation'>validation</span> trials: RMS {e(manifest.baseline)} → model</th>"
            "<th>trials worse than the baseline</th></tr></thead><tbody>"]
    for _, r in v.iterrows():
        if int(r["worse"]):
            worse = (f"<span class='worse'>▲ {int(r['worse'])} worse</span> "
                     f"<span class='meta'>{e(str(r['worse_trials']))}</span>")
        else:
            worse = "<span class='ok'>none</span>"
        fitted = e(str(r["fitted_on"])) if r["fitted_on"] else "<em>unknown</em>"
        val = _before_after(r, "validation") if r["validated"] else "<td><em>not validated</em></td>"
        rows.append(f"<tr><td>{e(str(r['subject']))}</td><td>{e(str(r['model']))}</td><td>{fitted}</td>"
                    f"{_before_after(r, 'fitted')}{val}<td>{worse}</td></tr>")
    rows.append("</tbody></table></div>")
    n_worse = int(v["worse"].sum())
    note = (f"<p class='worse'>▲ {n_worse} trial{'s' if n_worse != 1 else ''} got worse than with the baseline model "
            "(flagged in Fig. 1 and in the per-trial table).</p>" if n_worse else
            "<p class='ok'>No trial got worse than with the baseline model.</p>")
    unval = v[~v["validated"]]
    if len(unval):
        note += ("<p class='meta'>Not validated: " + e(", ".join(f"{a} {b}" for a, b in zip(unval["subject"], unval["model"])))
                 + " — the manifest names no trial the model was not fitted on (<code>fitted_on</code> / "
                 "<code>refinement_trial</code>, docs/report.md).</p>")
    return "".join(rows) + note


def _trials_roles(trials: pd.DataFrame, models: list[str], baseline: str) -> str:
    """The per-trial table: RMS and max per model, each non-baseline model's role (fitted /
    validation) as the cell colour, its change vs the baseline, and the worse flag."""
    e = html.escape
    if trials.empty:
        return "<p><em>(empty)</em></p>"
    ms = [m for m in models if (trials["model"] == m).any()]
    idx = trials.set_index(["subject", "trial", "model"])
    head = "".join(f"<th>{e(m)} RMS (mm)</th><th>{e(m)} max (mm)</th>" +
                   ("" if m == baseline else f"<th>{e(m)} RMS Δ (%)</th>") for m in ms)
    out = [f"<div class='scroll'><table class='trials'><thead><tr><th>subject</th><th>trial</th><th>condition</th>"
           f"{head}</tr></thead><tbody>"]
    keys = list(dict.fromkeys(zip(trials["subject"], trials["trial"], trials["condition"])))
    for sid, tr, cond in keys:
        cells = [f"<td>{e(sid)}</td><td>{e(tr)}</td><td>{e(cond)}</td>"]
        for m in ms:
            if (sid, tr, m) not in idx.index:
                cells.append("<td></td><td></td>" + ("" if m == baseline else "<td></td>"))
                continue
            r = idx.loc[(sid, tr, m)]
            role = str(r["role"])
            cls = f" class='{role}'" if role in ("fitted", "validation") else ""
            cells.append(f"<td{cls}>{_mm(r['mean_rms_mm'])}</td><td{cls}>{_mm(r['max_error_mm'])}</td>")
            if m != baseline:
                ch = r["rms_change_pct"]
                flag = " <span class='worse'>▲ worse</span>" if bool(r["worse"]) else ""
                chip = f"<span class='chip {role}'>{e(role if role != 'unknown' else 'not validated')}</span> "
                cells.append(f"<td{cls}>{chip}{'' if pd.isna(ch) else f'{ch:+.1f}'}{flag}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table></div>")
    return "".join(out)


def _level_name(level: str) -> str:
    return "Study (all subjects' trials pooled)" if level == STUDY else f"Subject {level}"


def render_html(manifest: Manifest, runs: RunSet, tables: Tables, figures: list[FigureOut], info: PageInfo) -> str:
    """The whole report page as a string: summary, then figures, then tables."""
    e = html.escape
    figs = {f.name: f for f in figures}
    now = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
             f"<meta name='viewport' content='width=device-width, initial-scale=1'><title>{e(manifest.title)}</title>"
             f"<style>{CSS}</style></head><body>",
             f"<h1>{e(manifest.title)}</h1>",
             f"<p class='meta'>osimlite {e(info.version)} · manifest <code>{e(info.manifest_name)}</code> · {now} · "
             f"{len(runs.results)} IK runs ({len(runs.computed)} computed, {len(runs.cached)} from cache, "
             f"{len(runs.failed)} failed) on {runs.jobs} process(es) · {info.seconds:.1f} s · baseline model "
             f"<b>{e(manifest.baseline)}</b> · subjects {e(', '.join(s.id for s in manifest.subjects))}</p>",
             "<nav class='toc'><span>1. Summary</span><span>2. Figures</span><span>3. Tables</span></nav>"]

    # ------------------------------------------------------------ 1. summary
    parts += ["<h2 id='summary'>1. Summary</h2>", _headline(tables, manifest), _summary(tables, manifest)]
    if not tables.failures.empty:
        parts += ["<h3 class='worse'>Failed runs</h3>", _fmt_table(tables.failures)]

    # ------------------------------------------------------------ 2. figures
    parts.append("<h2 id='figures'>2. Figures</h2>")
    for name in ("fig1_trials", "fig2_errors", "fig3_sweep"):
        if name in figs:
            parts.append(_img(figs[name]))
    for s in manifest.subjects:
        f = figs.get(f"fig4_angles_{s.id}")
        if f is not None:
            parts.append(_img(f))

    # ------------------------------------------------------------ 3. tables
    parts.append("<h2 id='tables'>3. Tables</h2>")
    parts.append("<h3>Marker error by condition</h3>")
    parts.append("<p>Per trial: mean over IK frames of the marker RMS, and the trial's peak marker error. "
                 "Mean ± SD across trials; <code>change_pct</code> = 100·(mean<sub>model</sub> − mean<sub>baseline</sub>)"
                 "/mean<sub>baseline</sub>; <code>var_change_pct</code> = the same on the across-trial sample variances; "
                 "<code>trial_change_pct</code> = mean of the per-trial paired % changes. Δ columns below: "
                 "RMS Δ = rms_change_pct, RMS var Δ = rms_var_change_pct, RMS paired Δ = rms_trial_change_pct "
                 "(full precision in <code>conditions.csv</code>).</p>")
    cond = tables.conditions
    for level in dict.fromkeys(cond["level"]):
        parts += [f"<h4>{e(_level_name(level))}</h4>",
                  _fmt_table(_conditions_wide(cond[cond["level"] == level], manifest.models, manifest.baseline))]

    if not tables.validation.empty:
        parts += ["<h3>Fitted and validation trials</h3>",
                  "<p>Per subject and model: mean RMS (mm) of the baseline (<code>before</code>) and of the model "
                  "(<code>after</code>) over the trials it was fitted on and over its validation trials; "
                  "<code>worse</code>: trials where the model's RMS exceeds the baseline's.</p>",
                  _fmt_table(tables.validation)]
    if not tables.refinement.empty:
        parts += ["<h3>Refinement trial vs the other trials</h3>",
                  "<p>RMS change on the trial the model was refined on, and over the other trials "
                  "(<code>others_rms_trial_change_pct</code>: mean of per-trial changes; "
                  "<code>others_rms_change_pct</code>: change of the mean; <code>others_worse</code>: trials "
                  "where the model's RMS exceeds the baseline's).</p>", _fmt_table(tables.refinement)]

    if not tables.sweep.empty:
        parts += ["<h3>Threshold sweep</h3>", _fmt_table(tables.sweep)]

    parts.append("<h3>Per-marker error</h3>")
    parts.append(f"<p>Mean over trials of each marker's mean distance (mm) over the frames where it was observed. "
                 f"Tracking markers: names matching {e(', '.join(manifest.tracking))}; all others anatomical.</p>")
    parts.append(_fmt_table(tables.marker_classes))
    mk = tables.markers
    for level in dict.fromkeys(mk["level"]):
        for cls in ("anatomical", "tracking"):
            w = _markers_wide(mk, level, cls, manifest.models, manifest.baseline)
            if len(w):
                parts += [f"<h4>{e(_level_name(level))}: {cls} markers</h4>", _fmt_table(w)]

    if not tables.angles.empty:
        parts += ["<h3>Joint angles</h3>",
                  f"<p>Mean and peak |q<sub>model</sub> − q<sub>{e(manifest.baseline)}</sub>| over frames "
                  "and trials (deg; mm for translations).</p>", _fmt_table(tables.angles)]

    parts += ["<h3>Per trial</h3>",
              "<p>Cell colour: <span class='chip fitted'>fitted</span> a trial the model was fitted on, "
              "<span class='chip validation'>validation</span> a trial it was not; "
              "<span class='worse'>▲ worse</span>: the model's RMS exceeds the baseline's on that trial.</p>",
              _trials_roles(tables.trials, manifest.models, manifest.baseline)]
    msgs: dict[str, list[str]] = {}
    for r in runs.results.values():
        for w in r.warnings:
            msgs.setdefault(w, []).append(f"{r.spec.subject}/{r.spec.trial}/{r.spec.model}")
    if msgs:
        parts.append("<h3>IK warnings</h3><ul>")
        for w, where in list(msgs.items())[:50]:
            parts.append(f"<li class='warn'>{e(w)} <span class='meta'>({e(', '.join(where[:6]))}"
                         f"{' …' if len(where) > 6 else ''})</span></li>")
        parts.append("</ul>")
    if not tables.runs.empty:
        parts += ["<details><summary>IK runs (wall time, cache)</summary>", _fmt_table(tables.runs), "</details>"]
    if info.outputs:
        parts += ["<h3>Files written with this page</h3><p class='meta'>",
                  e(", ".join(info.outputs)), "</p>"]
    parts.append("</body></html>")
    return "\n".join(parts)
