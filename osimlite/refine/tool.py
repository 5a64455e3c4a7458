"""What ``python -m osimlite.refine SETUP`` does: read the setup, refine, write the model,
the report and the log; and the shipped demo."""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..errors import OsimliteError, WriteError
from ..fileio import atomic_write


def run_refine_setup(path, method=None, threshold_mm=None, output=None, report=None, log=None,
                     quiet: bool = True, subject=None):
    """Run a refinement setup file; writes the refined model, the report (JSON and .txt) and
    the log; returns the :class:`RefineResult`. ``subject`` (a folder or glob of IK setups)
    overrides ``<subject>``: subject mode instead of ``<trials>`` (see :func:`refine_subject`)."""
    from ..formats.osim import read_model
    from .markers import refine_markers
    from .setup import read_refine_setup
    s = read_refine_setup(path)
    model_path = s.resolve(s.model_file, "model_file")
    if model_path is None:
        raise OsimliteError(f"{path}: the setup names no model_file")
    out_model = Path(output) if output else s.output(s.output_model_file)
    if out_model is not None and out_model.exists() and out_model.resolve() == Path(model_path).resolve():
        raise WriteError(f"{out_model}: refusing to overwrite the input model; choose another output_model_file")
    model = read_model(model_path)
    for name, locked in s.coordinate_locks.items():
        model.coordinate(name).locked = locked
    joints = [f"{j.joint}/{j.frame}" for j in s.joints]
    locked = list(s.locked) + [f"{j.joint}/{j.frame} {p}" for j in s.joints for p in j.locked]
    lines = []
    meth = method or s.method
    kw = dict(markers=s.markers, locked=locked, objective=s.objective,
              tilt_weight=s.tilt_weight, tilt_coordinate=s.tilt_coordinate, method=meth,
              threshold=(threshold_mm if threshold_mm is not None else s.convergence_threshold_mm) / 1000.0,
              step=s.step_size, angle_step=s.angle_step_size, joints=joints, penalties=s.penalties,
              max_displacement=s.max_marker_displacement, max_move=s.max_marker_move,
              regularization=s.regularization, early_stopping=s.early_stopping, log=lines.append,
              progress=not quiet)
    subject = subject or s.subject
    if subject:
        res = _run_subject_mode(subject, model, s, path, kw)
    else:
        trials = _setup_trials(s.trials, path)
        if not trials:
            raise OsimliteError(f"{path}: <trials> lists no trial (or give <subject>)")
        res = refine_markers(model, trials, validation_trials=_setup_trials(s.validation_trials, path),
                             evaluation_trials=_setup_trials(s.evaluation_trials, path), **kw)
    rep = Path(report) if report else s.output(s.report_file)
    lg = Path(log) if log else s.output(s.log_file)
    write_refine_outputs(res, out_model, rep, lg, lines, protect=(model_path, path),
                         extra=dict(setup=str(path), model_file=str(model_path)))
    return res


# ---------------------------------------------------------------- validation and subject mode
def _setup_trials(specs, path):
    """TrialSpec list (from a setup file) → :class:`Trial` list."""
    from ..ik.tool import setup_tasks
    from .problem import Trial
    out = []
    for spec in specs:
        st = spec.setup
        w, ct = setup_tasks(st)
        mf = st.resolve_path(spec.marker_file or st.marker_file, "marker_file")
        out.append(Trial(spec.name, mf, w, ct, spec.time_range or st.time_range, st.path))
    return out


def _run_subject_mode(subject, model, s, path, kw):
    """Subject mode from a setup file: the setup's settings, the subject's IK setups as trials
    (``<trials>``/``<validation_trials>`` must then be empty)."""
    from .subject import refine_subject
    if s.trials or s.validation_trials:
        raise OsimliteError(f"{path}: give either <subject> or <trials>/<validation_trials>, not both")
    return refine_subject(subject, model=model, n_fit=s.n_fit_trials,
                          evaluation_trials=_setup_trials(s.evaluation_trials, path), **kw)


def run_subject(subject, model=None, output=None, report=None, log=None, n_fit: int = 3,
                method: str = "gradient", locked=None, tilt_weight: float = 10.0, quiet: bool = True):
    """``python -m osimlite.refine --subject DIR_OR_GLOB`` without a setup file: the model is
    the IK setups' ``model_file`` (or ``model``); outputs default to ``<model>_refined.osim``,
    ``<model>_refine_report.json/.txt`` and ``<model>_refine.log`` in the working directory.
    ``locked`` None: Sternum x, y, z if the model has that marker (else none, with a warning);
    the tilt penalty is dropped for a model without ``pelvis_tilt``."""
    from ..formats.osim import read_model
    from .subject import find_subject_setups, refine_subject
    from ..ik.setup import read_ik_setup
    from .validation import RefineWarning
    paths = find_subject_setups(subject)
    if model is None:
        st = read_ik_setup(paths[0])
        model = st.resolve_path(st.model_file, "model_file") if st.model_file else None
        if model is None:
            raise OsimliteError(f"{paths[0]}: the IK setup names no model_file; give --model")
    model_path = Path(model)
    stem = model_path.stem
    out_model = Path(output) if output else Path(f"{stem}_refined.osim")
    if out_model.exists() and out_model.resolve() == model_path.resolve():
        raise WriteError(f"{out_model}: refusing to overwrite the input model; choose another --output")
    lines = []
    model_obj = read_model(model_path)
    if locked is None:  # refine_markers' default anchor, if the model has it
        locked = [f"Sternum {a}" for a in "xyz"] if "Sternum" in model_obj.marker_names else []
        if not locked:
            import warnings
            warnings.warn(f"{model_path}: no marker is locked (the model has no Sternum marker; give --lock): "
                          "without anchors the marker placement is not unique", RefineWarning, stacklevel=2)
    if tilt_weight and "pelvis_tilt" not in model_obj.coordinate_names:
        tilt_weight = 0.0
    res = refine_subject(paths, model=model_obj, n_fit=n_fit, method=method, tilt_weight=tilt_weight,
                         locked=list(locked), log=lines.append, progress=not quiet)
    rep = Path(report) if report else Path(f"{stem}_refine_report.json")
    lg = Path(log) if log else Path(f"{stem}_refine.log")
    write_refine_outputs(res, out_model, rep, lg, lines, protect=(model_path, *paths),
                         extra=dict(subject=str(subject), model_file=str(model_path)))
    return res


def write_refine_outputs(res, out_model, report, log, lines, protect=(), extra=None) -> None:
    """The refined model, the JSON report with its .txt summary, and the search log (each
    written atomically, never over an input)."""
    if out_model is not None:
        if any(Path(p).resolve() == Path(out_model).resolve() for p in protect if p is not None):
            raise WriteError(f"{out_model}: refusing to overwrite an input file; choose another output")
        res.model.save(out_model)
    if report is not None:
        data = res.report()
        data.update(extra or {})
        data["output_model_file"] = str(out_model) if out_model else None
        with atomic_write(report, protect=protect) as fh:
            json.dump(data, fh, indent=1)
        with atomic_write(Path(report).with_suffix(".txt"), protect=protect) as fh:
            fh.write(res.summary() + "\n")
    if log is not None:
        with atomic_write(log, protect=protect) as fh:
            fh.write("\n".join(lines) + "\n")


def run_demo(out_dir=None, quiet=False) -> int:
    """Copy the shipped demo to ``out_dir`` (or a temporary folder), refine, print recovery."""
    from .. import demo
    work = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="osimlite-demo-"))
    work.mkdir(parents=True, exist_ok=True)
    for f in demo.DEMO_DIR.iterdir():
        if f.is_file():
            shutil.copy2(f, work / f.name)
    truth = json.loads((work / "truth.json").read_text())
    res = run_refine_setup(work / "demo_refine_setup.xml", quiet=quiet)
    print(f"osimlite demo: refined {len(res.displacements)} cluster markers of a synthetic two-leg model on a "
          f"{len(res.before[0].per_marker_mm) if res.before else 0}-marker walking trial "
          f"({res.evaluations} IK evaluations, {res.seconds:.2f} s).")
    print(f"{'marker':22s} {'displaced by (mm)':>20s} {'error before':>13s} {'error after':>12s}")
    worst_displaced = 0.0
    for name, true_loc in truth["true_locations"].items():
        if name not in res.displacements:
            continue
        before = np.linalg.norm(res.model.marker_location(name) - res.displacements[name] - np.array(true_loc)) * 1000
        after = np.linalg.norm(res.model.marker_location(name) - np.array(true_loc)) * 1000
        disp = truth["displaced_by"].get(name)
        if disp is not None:
            worst_displaced = max(worst_displaced, after)
        tag = f"{np.linalg.norm(disp) * 1000:8.1f}" if disp is not None else "       -"
        print(f"{name:22s} {tag:>20s} {before:10.2f} mm {after:9.2f} mm")
    b, a = res.before[0], res.after[0]
    print(f"IK marker RMS on the trial: {b.rms_mm:.2f} mm -> {a.rms_mm:.2f} mm; the displaced markers end "
          f"{worst_displaced:.2f} mm or less from their true locations.")
    print(f"outputs in {work}: demo_refined.osim, demo_refine_report.json/.txt, demo_refine.log")
    return 0 if worst_displaced <= 2.0 else 1


