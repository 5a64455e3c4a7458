"""Command line of ``python -m osimlite.refine`` (a drop-in for Price et al.'s MATLAB wrappers)."""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from .errors import OsimliteError, WriteError
from .fileio import atomic_write


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m osimlite.refine",
        description="Refine where a model's markers sit on their bodies by minimising IK tracking error over "
                    "dynamic trials (Price et al. 2019), from a <MarkerRefinementTool> setup file.")
    p.add_argument("setup", nargs="?", help="refinement setup file (.xml); see --print-setup")
    p.add_argument("--method", choices=("gradient", "pattern"), help="overrides <method>")
    p.add_argument("--threshold", type=float, metavar="MM", help="pattern convergence threshold in mm")
    p.add_argument("--output", help="refined model to write (overrides <output_model_file>)")
    p.add_argument("--report", help="JSON report to write (overrides <report_file>)")
    p.add_argument("--log", help="search log to write (overrides <log_file>)")
    p.add_argument("--print-setup", nargs="?", const="-", metavar="FILE",
                   help="write a commented template setup (to FILE, or stdout) and exit")
    p.add_argument("--demo", action="store_true", help="run the shipped demo and report recovery of the "
                                                       "displaced markers")
    p.add_argument("--demo-dir", help="where the demo's outputs go (default: a temporary folder)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    return p


def run_refine_setup(path, method=None, threshold_mm=None, output=None, report=None, log=None,
                     quiet: bool = True):
    """Run a refinement setup file; writes the refined model, the report (JSON and .txt) and
    the log; returns the :class:`RefineResult`."""
    from .formats.osim import read_model
    from .refine import Trial, refine_markers
    from .refine_setup import read_refine_setup
    from .ik import setup_tasks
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

    def trial(spec):
        st = spec.setup
        w, ct = setup_tasks(st)
        mf = st.resolve_path(spec.marker_file or st.marker_file, "marker_file")
        return Trial(spec.name, mf, w, ct, spec.time_range or st.time_range, st.path)

    trials = [trial(t) for t in s.trials]
    if not trials:
        raise OsimliteError(f"{path}: <trials> lists no trial")
    evals = [trial(t) for t in s.evaluation_trials]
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
    from . import demo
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


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.print_setup is not None:
        from .refine_setup import TEMPLATE
        if args.print_setup == "-":
            sys.stdout.write(TEMPLATE)
        else:
            with atomic_write(args.print_setup) as fh:
                fh.write(TEMPLATE)
        return 0
    from .cli import run_reporting
    if args.demo:  # exit 0 only when every displaced marker was recovered to 2 mm
        box = {}
        failed = run_reporting(lambda: box.setdefault("rc", run_demo(args.demo_dir, quiet=args.quiet)), quiet=True)
        return failed or box.get("rc", 1)
    if not args.setup:
        build_parser().print_usage(sys.stderr)
        print("error: give a setup file, --demo or --print-setup", file=sys.stderr)
        return 2
    return run_reporting(lambda: run_refine_setup(args.setup, args.method, args.threshold, args.output, args.report,
                                                  args.log, quiet=args.quiet),
                         quiet=args.quiet, summary=lambda r: r.summary())
