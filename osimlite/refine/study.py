"""A study: every subject refined in subject mode, one task per subject, on this machine or on
a Dask cluster (``python -m osimlite.refine --subject 'study/*/ik_setup' --scheduler ADDRESS``;
docs/refine.md, "A study on a cluster").

Each task (:func:`refine_study_subject`) runs :func:`~osimlite.refine.subject.refine_subject`
on one subject and returns its outputs as bytes and text; the caller writes them — the
refined model, the JSON report with its ``.txt`` summary and the search log — atomically as
each task finishes, so a worker lost mid-task (the cluster reruns the task) leaves no
half-written file, and a run interrupted between subjects keeps the subjects already done.
After every subject the study summary (``refine_study_summary.json`` / ``.txt``: per subject
the fitted and validation RMS reductions, the trials made worse, the largest move and the
time) is rewritten, atomically too.
"""
from __future__ import annotations

import glob
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from ..errors import OsimliteError
from ..fileio import atomic_write
from .problem import RefineError

SUMMARY_NAME = "refine_study_summary"
#: Fault injection for tests of a worker lost mid-task: when this environment variable names an
#: existing file, the first task that sees it deletes it and kills its own process.
FAULT_KILL_ONCE = "OSIMLITE_REFINE_FAULT_KILL_ONCE"


@dataclass
class StudyOptions:
    """Settings shared by every subject of a study (those of ``--subject`` without a setup)."""
    n_fit: int = 3
    method: str = "gradient"
    locked: list | None = None           # None: Sternum x, y, z where the model has it
    tilt_weight: float = 10.0
    model: str | None = None             # None: each subject's IK setups' model_file


@dataclass
class SubjectOutcome:
    """One subject's line of the study summary (reductions in % of the input model's RMS)."""
    subject: str
    folder: str
    status: str = "ok"                   # "ok" or "failed"
    error: str | None = None
    fitted: list = field(default_factory=list)
    validation: list = field(default_factory=list)
    fitted_reduction_percent: float | None = None
    validation_reduction_percent: float | None = None
    all_reduction_percent: float | None = None
    n_worse_trials: int = 0
    worse_trials: list = field(default_factory=list)
    largest_move_mm: float | None = None
    seconds: float | None = None
    evaluations: int | None = None
    regularization_chosen: float | None = None
    outputs: dict = field(default_factory=dict)


def find_study_subjects(spec) -> list[Path]:
    """The subject folders of a study: ``spec`` a glob whose matches are folders (each one
    subject's IK setups, or a folder with an ``ik_setup/`` subfolder) or a list of folders.
    Raises :class:`RefineError` naming the pattern when no folder matches."""
    if isinstance(spec, (list, tuple)):
        found = [Path(p) for p in spec]
    else:
        found = sorted(Path(p) for p in glob.glob(str(spec)) if Path(p).is_dir())
    if not found:
        raise RefineError(f"study: the pattern {spec!r} matches no subject folder")
    return found


def is_study(spec) -> bool:
    """True when ``spec`` (a ``--subject`` value) is a glob matching folders: a study."""
    s = str(spec)
    return any(c in s for c in "*?[") and any(Path(p).is_dir() for p in glob.glob(s))


def subject_names(folders: Sequence[Path]) -> list[str]:
    """A short, unique name per subject folder: the path parts that differ between them
    (``study/S01/ik_setup``, ``study/S02/ik_setup`` → ``S01``, ``S02``)."""
    parts = [Path(os.path.abspath(f)).parts for f in folders]
    if len(parts) == 1:
        p = parts[0]
        return [p[-2] if p[-1] == "ik_setup" and len(p) > 1 else p[-1]]
    lo = 0
    while all(len(p) > lo + 1 for p in parts) and len({p[lo] for p in parts}) == 1:
        lo += 1
    hi = 0
    while all(len(p) - hi - 1 > lo for p in parts) and len({p[len(p) - hi - 1] for p in parts}) == 1:
        hi += 1
    names = ["_".join(p[lo:len(p) - hi]) for p in parts]
    if len(set(names)) != len(names):
        raise RefineError(f"study: two subject folders give the same name ({', '.join(names)})")
    return names


def refine_study_subject(name: str, folder: str, options: StudyOptions) -> dict:
    """One study task: refine subject ``folder`` in subject mode; returns its outputs (model
    bytes, report, summary text, log) and its summary line. Runs on a worker; writes nothing."""
    from ..formats.osim import model_to_bytes
    from .subject import refine_subject
    from .tool import subject_inputs
    import warnings
    flag = os.environ.get(FAULT_KILL_ONCE)
    if flag and os.path.exists(flag):
        os.remove(flag)
        os._exit(70)   # a worker lost mid-task (tests): the cluster must rerun this task
    t0 = time.perf_counter()
    lines: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        paths, model_path, model, locked, tilt = subject_inputs(folder, options.model, options.locked,
                                                               options.tilt_weight)
        res = refine_subject(paths, model=model, n_fit=options.n_fit, method=options.method, tilt_weight=tilt,
                             locked=locked, log=lines.append)
    report = res.report()
    report.update(subject=str(folder), model_file=str(model_path))
    return {"name": name, "model_path": str(model_path), "model": model_to_bytes(res.model), "report": report,
            "summary": res.summary(), "log": lines, "warnings": [str(w.message) for w in caught],
            "seconds": time.perf_counter() - t0}


def _outcome(name: str, folder: str, value: dict | None, error: BaseException | None, out: dict) -> SubjectOutcome:
    if error is not None:
        from ..cli import error_line
        return SubjectOutcome(name, folder, "failed", error_line(error), outputs=out)
    rep = value["report"]
    val = rep["validation"]
    red = val["mean_rms_reduction_percent"]
    sub = rep["settings"].get("subject", {})
    return SubjectOutcome(name, folder, fitted=list(sub.get("fitted", [])), validation=list(sub.get("validation", [])),
                          fitted_reduction_percent=red.get("fitted"), validation_reduction_percent=red.get("validation"),
                          all_reduction_percent=red.get("all"), n_worse_trials=rep["n_worse_trials"],
                          worse_trials=list(rep["worse_trials"]), largest_move_mm=rep["largest_move_mm"],
                          seconds=value["seconds"], evaluations=rep["evaluations"],
                          regularization_chosen=rep["settings"].get("regularization_chosen"), outputs=out)


def summary_text(rows: Sequence[SubjectOutcome]) -> str:
    """The study summary as a table (reductions in %, moves in mm, times in s)."""
    head = (f"{'subject':12s} {'status':7s} {'fitted %':>9s} {'valid. %':>9s} {'all %':>7s} {'worse':>5s} "
            f"{'move mm':>8s} {'time s':>8s}")
    out = [head]

    def f(v, w, d=1):
        return f"{v:{w}.{d}f}" if isinstance(v, (int, float)) else f"{'-':>{w}s}"
    for r in rows:
        out.append(f"{r.subject:12s} {r.status:7s} {f(r.fitted_reduction_percent, 9)} "
                   f"{f(r.validation_reduction_percent, 9)} {f(r.all_reduction_percent, 7)} {r.n_worse_trials:5d} "
                   f"{f(r.largest_move_mm, 8)} {f(r.seconds, 8)}" + (f"  {r.error}" if r.error else ""))
    return "\n".join(out)


def write_study_summary(rows: Sequence[SubjectOutcome], out_dir: Path, extra: dict | None = None) -> Path:
    """``refine_study_summary.json`` and ``.txt`` in ``out_dir`` (atomically); returns the JSON path."""
    path = out_dir / f"{SUMMARY_NAME}.json"
    data = dict(extra or {})
    data["subjects"] = [asdict(r) for r in rows]
    with atomic_write(path) as fh:
        json.dump(data, fh, indent=1)
    with atomic_write(path.with_suffix(".txt")) as fh:
        fh.write(summary_text(rows) + "\n")
    return path


@dataclass
class StudyResult:
    """What :func:`refine_study` did: one :class:`SubjectOutcome` per subject, in subject order."""
    subjects: list
    summary_file: Path
    seconds: float

    @property
    def failed(self) -> list[str]:
        return [r.subject for r in self.subjects if r.status != "ok"]

    @property
    def worse_trials(self) -> list[str]:
        return [f"{r.subject}: {t}" for r in self.subjects for t in r.worse_trials]

    def summary(self) -> str:
        return (f"refine study: {len(self.subjects)} subject(s) in {self.seconds:.1f} s; summary in "
                f"{self.summary_file}\n" + summary_text(self.subjects))


def refine_study(spec, out_dir=".", options: StudyOptions | None = None, scheduler=None, jobs: int = 1,
                 on_done: Callable[[SubjectOutcome], None] | None = None) -> StudyResult:
    """Refine every subject of a study (``spec``: a glob of subject folders, or a list), one
    task per subject: in this process (``jobs`` 1), on ``jobs`` local processes, or on a Dask
    cluster (``scheduler``: an address, a scheduler file, a cluster or a Client; see
    :mod:`osimlite.parallel`). Each subject's ``<name>_refined.osim``,
    ``<name>_refine_report.json/.txt`` and ``<name>_refine.log`` are written to ``out_dir`` as it
    finishes, and the study summary after every subject. A subject that fails is recorded in
    the summary with its error; the others go on. Inputs are never overwritten."""
    from ..fileio import refuse_overwrite
    from ..parallel import imap_unordered
    t0 = time.perf_counter()
    options = options or StudyOptions()
    folders = find_study_subjects(spec)
    names = subject_names(folders)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: dict[int, SubjectOutcome] = {}
    items = [(n, str(f), options) for n, f in zip(names, folders)]
    outs = [{"model": str(out_dir / f"{n}_refined.osim"), "report": str(out_dir / f"{n}_refine_report.json"),
             "log": str(out_dir / f"{n}_refine.log")} for n in names]
    for i, value, error in imap_unordered(refine_study_subject, items, scheduler=scheduler, jobs=jobs,
                                          names=[f"refine-{n}" for n in names]):
        out = outs[i]
        if error is None:
            try:
                protect = [value["model_path"], *value["report"]["settings"].get("subject", {}).get("setups", [])]
                rep = Path(out["report"])
                refuse_overwrite([Path(out["model"]), rep, rep.with_suffix(".txt"), Path(out["log"])], protect)
                with atomic_write(out["model"], mode="wb") as fh:
                    fh.write(value["model"])
                with atomic_write(rep) as fh:
                    json.dump({**value["report"], "output_model_file": out["model"]}, fh, indent=1)
                with atomic_write(rep.with_suffix(".txt")) as fh:
                    fh.write(value["summary"] + "\n")
                with atomic_write(out["log"]) as fh:
                    fh.write("\n".join(value["log"]) + "\n")
            except (OsimliteError, OSError) as exc:
                error = exc
        rows[i] = _outcome(names[i], str(folders[i]), value, error, out if error is None else {})
        if on_done is not None:
            on_done(rows[i])
        ordered = [rows[k] for k in sorted(rows)]
        summary = write_study_summary(ordered, out_dir, {"study": str(spec), "options": asdict(options),
                                                         "done": len(rows), "of": len(items)})
    ordered = [rows[k] for k in sorted(rows)]
    return StudyResult(ordered, summary, time.perf_counter() - t0)
