"""Command line of ``python -m osimlite.ik``."""
from __future__ import annotations

import argparse


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m osimlite.ik",
        description="Run OpenSim's InverseKinematicsTool problem from a setup file, solved to the optimum, "
                    "and write the files OpenSim writes (plus per-marker errors).")
    p.add_argument("setup", help="InverseKinematicsTool setup file (.xml)")
    p.add_argument("--model", help="model file (overrides model_file)")
    p.add_argument("--markers", help="marker file .trc (overrides marker_file)")
    p.add_argument("--time-range", nargs=2, type=float, metavar=("T0", "T1"), help="seconds (overrides time_range)")
    p.add_argument("--output", help="motion file to write (overrides output_motion_file)")
    p.add_argument("--results-dir", help="directory for the .sto files (overrides results_directory)")
    p.add_argument("--constraint-weight", metavar="W",
                   help="penalise the model's constraints with weight W (a number, Inf, or 'setup' for the "
                        "setup's constraint_weight) instead of enforcing them exactly; by default the "
                        "setup's constraint_weight is ignored, as OpenSim 4.6's InverseKinematicsTool does")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress and no summary")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        weight = _weight(args.constraint_weight)
    except ValueError as e:
        parser.error(str(e))
    from ..cli import run_reporting
    from .tool import run_ik_setup
    return run_reporting(
        lambda: run_ik_setup(args.setup, output=args.output, results_dir=args.results_dir, model=args.model,
                             markers=args.markers, time_range=tuple(args.time_range) if args.time_range else None,
                             progress=not args.quiet, constraint_weight=weight),
        quiet=args.quiet, summary=lambda r: r.summary())


def _weight(text):
    """--constraint-weight: None, 'setup', or a number >= 0 (Inf allowed)."""
    if text is None or text.strip().lower() == "setup":
        return None if text is None else "setup"
    try:
        w = float(text)
    except ValueError:
        w = -1.0
    if not w >= 0:
        raise ValueError(f"--constraint-weight must be a number >= 0, Inf or 'setup', got {text!r}")
    return w


if __name__ == "__main__":
    raise SystemExit(main())
