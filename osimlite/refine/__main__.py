"""Command line of ``python -m osimlite.refine`` (a drop-in for Price et al.'s MATLAB wrappers)."""
from __future__ import annotations

import argparse
import sys


from ..fileio import atomic_write
from .tool import run_demo, run_refine_setup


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


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from ..cli import report_error, run_reporting
    if args.print_setup is not None:
        from .setup import TEMPLATE
        if args.print_setup == "-":
            sys.stdout.write(TEMPLATE)
        else:
            try:
                with atomic_write(args.print_setup) as fh:
                    fh.write(TEMPLATE)
            except (OSError, KeyboardInterrupt) as exc:
                return report_error(exc)
        return 0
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


if __name__ == "__main__":
    raise SystemExit(main())
