"""Command line of ``python -m osimlite.refine`` (a drop-in for Price et al.'s MATLAB wrappers)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..fileio import atomic_write
from .tool import run_demo, run_refine_setup, run_subject


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m osimlite.refine",
        description="Refine where a model's markers sit on their bodies by minimising IK tracking error over "
                    "dynamic trials (Price et al. 2019), from a <MarkerRefinementTool> setup file.")
    p.add_argument("setup", nargs="*", help="refinement setup file (.xml); see --print-setup. Several files are "
                                            "stages run in order (a stage may refine the previous one's output)")
    p.add_argument("--method", choices=("gradient", "pattern"), help="overrides <method>")
    p.add_argument("--threshold", type=float, metavar="MM", help="pattern convergence threshold in mm")
    p.add_argument("--output", help="refined model to write (overrides <output_model_file>)")
    p.add_argument("--report", help="JSON report to write (overrides <report_file>)")
    p.add_argument("--log", help="search log to write (overrides <log_file>)")
    p.add_argument("--marker-set", metavar="XML",
                   help="also write the refined model's markers as an OpenSim <MarkerSet> file (for ScaleTool's "
                        "marker_set_file or Model.updateMarkerSet; with several stages: the last stage's)")
    p.add_argument("--print-setup", nargs="?", const="-", metavar="NEW_FILE",
                   help="write a commented template setup to NEW_FILE (never over an existing file) or, without "
                        "NEW_FILE, to stdout, and exit")
    p.add_argument("--demo", action="store_true", help="run the shipped demo and report recovery of the "
                                                       "displaced markers")
    p.add_argument("--demo-dir", help="where the demo's outputs go (default: a temporary folder)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    add_validation_arguments(p)
    return p


# ---------------------------------------------------------------- validation and subject mode
def add_validation_arguments(p: argparse.ArgumentParser) -> None:
    """--subject, --strict and the subject mode's options (docs/refine.md)."""
    p.add_argument("--subject", metavar="DIR_OR_GLOB",
                   help="subject mode: all of a subject's IK setups (a folder or a glob); fits on --n-fit trials "
                        "spanning the conditions and validates on the rest (with a setup file: its settings)")
    p.add_argument("--n-fit", type=int, default=3, metavar="N", help="subject mode: trials to fit on (3)")
    p.add_argument("--scale", metavar="SCALE_SETUP",
                   help="subject mode: first run this ScaleTool setup (scale the generic model, place the markers on "
                        "the static trial; its outputs as the setup names them), then refine the placed model on the "
                        "--subject trials; one report (example: --subject subject01/ --scale subject01_Setup_Scale.xml "
                        "--n-fit 1)")
    p.add_argument("--model", help="subject mode without a setup: the model to refine (default: the IK setups' "
                                   "model_file)")
    p.add_argument("--lock", action="append", metavar="'MARKER AXIS'",
                   help="subject mode without a setup: a marker coordinate that stays fixed, e.g. 'Sternum x' "
                        "(repeat; comma-separated lists allowed; default: the paper's anchors Sternum, R.ASIS and "
                        "L.ASIS x, y, z, those the model has)")
    p.add_argument("--strict", action="store_true",
                   help="exit code 1 when any trial got worse with the refined model")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a study: refine every subject matched by --subject (a glob of folders) as one task on "
                        "this Dask scheduler (tcp://host:8786 or a scheduler .json file); outputs in --out-dir")
    p.add_argument("--out-dir", metavar="DIR", default=".",
                   help="a study: where each subject's model, report and log and the study summary go (.)")


def _locks(raw):
    if not raw:
        return None
    return [" ".join(x.split()) for item in raw for x in item.split(",") if x.strip()]


def _strict_exit(res, strict: bool) -> int:
    worse = res.worse_trials
    if strict and worse:
        print(f"error: --strict: {len(worse)} trial(s) got worse with the refined model: {', '.join(worse)}",
              file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from ..cli import report_error, run_reporting
    if args.print_setup is not None:
        from .setup import TEMPLATE
        if args.print_setup == "-":
            sys.stdout.write(TEMPLATE)
        else:
            from ..errors import WriteError
            from ..fileio import exists
            try:
                if exists(args.print_setup):  # never over an existing file (it may be the model: issue 23)
                    raise WriteError(f"{args.print_setup}: refusing to overwrite an existing file with the template "
                                     "setup; expected a new file name (or --print-setup alone for stdout)")
                with atomic_write(args.print_setup) as fh:
                    fh.write(TEMPLATE)
            except (OSError, KeyboardInterrupt) as exc:
                return report_error(exc)
        return 0
    if args.demo:  # exit 0 only when every displaced marker was recovered to 2 mm
        box = {}
        failed = run_reporting(lambda: box.setdefault("rc", run_demo(args.demo_dir, quiet=args.quiet)), quiet=True)
        return failed or box.get("rc", 1)
    if not args.setup and not args.subject:
        build_parser().print_usage(sys.stderr)
        print("error: give a setup file, --subject, --demo or --print-setup", file=sys.stderr)
        return 2
    if len(args.setup) > 1:
        return _run_stages(args)
    if args.subject and not args.setup:
        from .study import is_study
        if args.scheduler or is_study(args.subject):
            return _run_study(args)
    box = {}
    if args.setup:
        def run():
            return run_refine_setup(args.setup[0], args.method, args.threshold, args.output, args.report, args.log,
                                    quiet=args.quiet, subject=args.subject)
    elif args.scale:
        from .scaled import run_scaled_subject, scaled_summary

        def job():
            return box.setdefault("res", run_scaled_subject(args.scale, args.subject, args.output, args.report,
                                                            args.log, n_fit=args.n_fit, method=args.method or "gradient",
                                                            locked=_locks(args.lock), quiet=args.quiet))
        rc = run_reporting(job, quiet=args.quiet, summary=scaled_summary)
        return rc or _strict_exit(box["res"], args.strict)
    else:
        def run():
            return run_subject(args.subject, args.model, args.output, args.report, args.log, n_fit=args.n_fit,
                               method=args.method or "gradient", locked=_locks(args.lock), quiet=args.quiet)

    def job():
        if args.marker_set:
            from ..errors import WriteError
            from ..fileio import exists
            if exists(args.marker_set) and any(Path(args.marker_set).resolve() == Path(x).resolve()
                                               for x in (*args.setup, args.model) if x):
                raise WriteError(f"{args.marker_set}: refusing to overwrite an input file with the marker set")
        res = box.setdefault("res", run())
        if args.marker_set:
            _write_marker_set(res, args)
        return res
    rc = run_reporting(job, quiet=args.quiet, summary=lambda r: _summary(r, args))
    return rc or _strict_exit(box["res"], args.strict)


def _summary(res, args) -> str:
    """The result's summary, then the files written."""
    text = res.summary()
    files = [f for r in res for f in getattr(r, "written", [])] if isinstance(res, list) else getattr(res, "written", [])
    return text + (f"\nwrote {', '.join(str(f) for f in files)}" if files else "")


def _write_marker_set(res, args) -> None:
    """--marker-set: the refined (last stage's) model's markers as a <MarkerSet> document."""
    from ..scale.markerset import write_marker_set_file     # as OpenSim's Model::writeMarkerFile
    last = res[-1] if isinstance(res, list) else res
    write_marker_set_file(last.model, args.marker_set, protect=tuple(args.setup) + tuple(
        x for x in (args.model, last.model.path) if x))
    last.written = [*getattr(last, "written", []), Path(args.marker_set)]


def _run_study(args) -> int:
    """--subject matching several subject folders (or --scheduler): one task per subject."""
    from ..cli import run_reporting
    from .study import StudyOptions, refine_study
    if args.output or args.report or args.log or args.model:
        print("error: a study writes one model, report and log per subject into --out-dir; --output/--report/"
              "--log/--model name a single subject's", file=sys.stderr)
        return 2
    opts = StudyOptions(n_fit=args.n_fit, method=args.method or "gradient", locked=_locks(args.lock))
    box = {}

    def done(row):
        if not args.quiet:
            print(f"refine study: {row.subject} {row.status}" + (f" ({row.error})" if row.error else
                  f": all-trial RMS reduction {row.all_reduction_percent:.1f} %, {row.seconds:.1f} s"),
                  file=sys.stderr)
    rc = run_reporting(lambda: box.setdefault("res", refine_study(args.subject, args.out_dir, opts,
                                                                  scheduler=args.scheduler, on_done=done)),
                       quiet=args.quiet, summary=lambda r: r.summary())
    if rc:
        return rc
    res = box["res"]
    if res.failed:
        print(f"error: {len(res.failed)} subject(s) failed: {', '.join(res.failed)} (see {res.summary_file})",
              file=sys.stderr)
        return 1
    return _strict_exit(res, args.strict)


def _run_stages(args) -> int:
    """Several setup files: stages in order (``run_refine_stages``); per-stage outputs only."""
    from ..cli import run_reporting
    from .tool import run_refine_stages
    if args.output or args.report or args.log:
        print("error: --output/--report/--log name one stage's outputs; with several stages set them in each "
              "stage's setup file", file=sys.stderr)
        return 2
    box = {}
    def job():
        res = box.setdefault("res", run_refine_stages(args.setup, args.method, args.threshold, quiet=args.quiet))
        if args.marker_set:
            _write_marker_set(res, args)
        return res
    rc = run_reporting(job, quiet=args.quiet, summary=lambda r: _summary(r, args))
    return rc or _strict_exit(box["res"], args.strict)


if __name__ == "__main__":
    raise SystemExit(main())
