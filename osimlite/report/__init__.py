"""Batch IK over a study's trials, the paper's tables and figures, in one HTML page.

>>> from osimlite.report import build_report
>>> rep = build_report("fixtures/report/price2019_S01_S02.toml", "report.html")   # doctest: +SKIP
>>> rep.tables.conditions          # mean ± SD per condition, % and variance changes (mm, %)

Writes ``report.html`` (self-contained) and ``report_files/`` beside it (CSV and JSON
tables, PNG figures). IK results are cached in ``.osimlite-report-cache/`` next to the
output (or ``cache_dir``). See ``docs/report.md``.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from .figures import FigureOut, build_figures
from .manifest import Manifest, ManifestError, load_manifest, parse_manifest
from .runs import RunSet, code_version, run_all, run_specs
from .tables import Tables, build_tables, percent_change, variance_change

__all__ = ["Report", "build_report", "Manifest", "ManifestError", "load_manifest", "parse_manifest",
           "Tables", "percent_change", "variance_change", "default_cache_dir", "files_dir"]

CACHE_DIRNAME = ".osimlite-report-cache"


@dataclass
class Report:
    """What :func:`build_report` made: the runs, tables, figures and files written."""
    manifest: Manifest
    runs: RunSet
    tables: Tables
    figures: list[FigureOut]
    html_path: Path | None
    files: list[Path] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def n_computed(self) -> int:
        return len(self.runs.computed)

    @property
    def n_cached(self) -> int:
        return len(self.runs.cached)

    @property
    def ok(self) -> bool:
        return not self.runs.failed


def default_cache_dir(output_html: Path) -> Path:
    """``.osimlite-report-cache`` in the output's folder."""
    return Path(output_html).resolve().parent / CACHE_DIRNAME


def files_dir(output_html: Path) -> Path:
    """``<stem>_files`` beside the page: CSV/JSON tables and PNG figures."""
    p = Path(output_html)
    return p.with_name(p.stem + "_files")


def _records(df) -> list[dict]:
    out = []
    for rec in df.to_dict(orient="records"):
        clean = {}
        for k, v in rec.items():
            if hasattr(v, "item"):
                v = v.item()
            if isinstance(v, float) and not math.isfinite(v):
                v = None
            clean[str(k)] = v
        out.append(clean)
    return out


def _write_outputs(rep: Report, out_html: Path, page: str) -> list[Path]:
    from ..fileio import atomic_write
    d = files_dir(out_html)
    d.mkdir(parents=True, exist_ok=True)
    protect = tuple(p for s in rep.manifest.subjects for p in [*s.models.values(), *(t.setup for t in s.trials)])
    written = []
    for name, df in rep.tables.as_dict().items():
        p = d / f"{name}.csv"
        with atomic_write(p, protect=protect) as fh:
            df.to_csv(fh, index=False, float_format="%.6g")
        written.append(p)
    doc = {"title": rep.manifest.title, "osimlite": code_version(), "baseline": rep.manifest.baseline,
           "models": rep.manifest.models, "conditions": rep.manifest.conditions,
           "subjects": [s.id for s in rep.manifest.subjects],
           "units": {"errors": "mm", "angles": "deg", "changes": "%", "seconds": "s"},
           "runs": {"total": len(rep.runs.results), "computed": len(rep.runs.computed),
                    "cached": len(rep.runs.cached), "failed": len(rep.runs.failed)},
           "tables": {k: _records(v) for k, v in rep.tables.as_dict().items()}}
    p = d / "report.json"
    with atomic_write(p, protect=protect) as fh:
        json.dump(doc, fh, indent=1, allow_nan=False)
    written.append(p)
    for f in rep.figures:
        p = d / f"{f.name}.png"
        with atomic_write(p, "wb", protect=protect) as fh:
            fh.write(f.png)
        written.append(p)
    with atomic_write(out_html, protect=protect) as fh:
        fh.write(page)
    files = [Path(out_html), *written]
    mode = _readable_mode()
    for p in files:          # atomic_write's temporary files are private (0600); a report is for sharing
        try:
            os.chmod(p, mode)
        except OSError:
            pass
    return files


def _readable_mode() -> int:
    """0666 minus the process umask (what ``open()`` would have created)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def build_report(manifest, output_html=None, jobs: int | None = None, cache_dir=None, use_cache: bool = True,
                 progress: bool = False, scheduler=None) -> Report:
    """Run IK for every model × trial of ``manifest`` (path or :class:`Manifest`), build the
    tables and figures, and write the HTML page (plus ``<stem>_files/``) if ``output_html``.

    ``jobs``: worker processes (None: every available core); ``cache_dir``: where IK results
    are cached (None: next to the output; no cache if there is no output and no cache_dir);
    ``use_cache=False`` recomputes everything and stores nothing. ``scheduler``: a Dask
    distributed scheduler (address such as ``"tcp://head:8786"``, a scheduler-file path, a
    cluster or a ``Client``) to run the IK on, one task per run; the tables are the same as
    the local run's (see ``docs/report.md``). Needs the ``dask`` extra.
    """
    from .html import PageInfo, render_html
    t0 = time.perf_counter()
    man = manifest if isinstance(manifest, Manifest) else load_manifest(manifest)
    out = Path(output_html) if output_html is not None else None
    if not use_cache:
        cache = None
    elif cache_dir is not None:
        cache = Path(cache_dir)
    else:
        cache = default_cache_dir(out) if out is not None else None
    runs = run_all(run_specs(man), cache, jobs, progress, scheduler=scheduler)
    tables = build_tables(runs, man)
    figures = build_figures(runs, tables, man)
    rep = Report(man, runs, tables, figures, out)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        d = files_dir(out)
        names = [f"{d.name}/{k}.csv" for k in tables.as_dict()] + [f"{d.name}/report.json"] + \
                [f"{d.name}/{f.name}.png" for f in figures]
        info = PageInfo(code_version(), man.path.name if man.path else "(in memory)", 0.0, names)
        info.seconds = time.perf_counter() - t0
        rep.files = _write_outputs(rep, out, render_html(man, runs, tables, figures, info))
    rep.seconds = time.perf_counter() - t0
    return rep
