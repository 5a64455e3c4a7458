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
                     quiet: bool = True):
    """Run a refinement setup file; writes the refined model, the report (JSON and .txt) and
    the log; returns the :class:`RefineResult`."""
    from ..formats.osim import read_model
    from .problem import Trial
    from .markers import refine_markers
    from .setup import read_refine_setup
    from ..ik.tool import setup_tasks
    s = read_refine_setup(path)
    model_path = s.resolve(s.model_file, "model_file")
    if model_path is None:
        raise OsimliteError(f"{path}: the setup names no model_file")
    out_model = Path(output) if output else s.output(s.output_model_file)
    if out_model is not None and out_model.exists() and out_model.resolve() == Path(model_path).resolve():
        raise WriteError(f"{out_model}: refusing to overwrite the input model; choose another output_model_file")
    from ..fileio import refuse_overwrite   # outputs over inputs are refused before any work
    inputs = [path, model_path] + [t.setup.path for t in (*s.trials, *s.evaluation_trials)]
    rep_out, log_out = (Path(report) if report else s.output(s.report_file)), (Path(log) if log else s.output(s.log_file))
    outs = [out_model, rep_out, rep_out.with_suffix(".txt") if rep_out else None, log_out]
    refuse_overwrite(outs, inputs)
    model = read_model(model_path)
    for name, locked in s.coordinate_locks.items():
        model.coordinate(name).locked = locked

    def trial(spec):
        st = spec.setup
        w, ct = setup_tasks(st)
        mf = st.resolve_path(spec.marker_file or st.marker_file, "marker_file")
        return Trial(spec.name, mf, w, ct, spec.time_range or st.time_range, st.path)

    trials = [trial(t) for t in s.trials]
    if not trials:
        raise OsimliteError(f"{path}: <trials> lists no trial")
    evals = [trial(t) for t in s.evaluation_trials]
    refuse_overwrite(outs, [t.markers for t in (*trials, *evals) if isinstance(t.markers, (str, Path))])
    joints = [f"{j.joint}/{j.frame}" for j in s.joints]
    locked = list(s.locked) + [f"{j.joint}/{j.frame} {p}" for j in s.joints for p in j.locked]
    lines = []
    meth = method or s.method
    res = refine_markers(model, trials, markers=s.markers, locked=locked, objective=s.objective,
                         tilt_weight=s.tilt_weight, tilt_coordinate=s.tilt_coordinate, method=meth,
                         threshold=(threshold_mm if threshold_mm is not None else s.convergence_threshold_mm) / 1000.0,
                         step=s.step_size, angle_step=s.angle_step_size, joints=joints, penalties=s.penalties,
                         max_displacement=s.max_marker_displacement, evaluation_trials=evals, log=lines.append,
                         progress=not quiet)
    if out_model is not None:
        res.model.save(out_model)
    rep = Path(report) if report else s.output(s.report_file)
    if rep is not None:
        data = res.report()
        data.update(setup=str(path), model_file=str(model_path), output_model_file=str(out_model) if out_model else None)
        with atomic_write(rep, protect=(model_path, path)) as fh:
            json.dump(data, fh, indent=1)
        with atomic_write(rep.with_suffix(".txt"), protect=(model_path, path)) as fh:
            fh.write(res.summary() + "\n")
    lg = Path(log) if log else s.output(s.log_file)
    if lg is not None:
        with atomic_write(lg, protect=(model_path, path)) as fh:
            fh.write("\n".join(lines) + "\n")
    return res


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


