"""Command line of ``python -m osimlite.analyze``."""
from __future__ import annotations

import argparse


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m osimlite.analyze",
        description="OpenSim's MuscleAnalysis of a motion: write <name>_MuscleAnalysis_Length.sto and "
                    "<name>_MuscleAnalysis_MomentArm_<coordinate>.sto (muscle-tendon lengths and moment arms, m) "
                    "as OpenSim's AnalyzeTool does.")
    p.add_argument("model", help="OpenSim model (.osim)")
    p.add_argument("motion", help="motion (.mot or .sto: coordinates over time, e.g. an IK result)")
    p.add_argument("--results-dir", default=".", help="folder for the .sto files (default: the current folder)")
    p.add_argument("--name", help="file name prefix (default: the model's name)")
    p.add_argument("--time-range", nargs=2, type=float, metavar=("T0", "T1"), help="seconds (default: the whole motion)")
    p.add_argument("--muscles", nargs="+", metavar="MUSCLE", help="muscles to analyse (default: all)")
    p.add_argument("--coordinates", nargs="+", metavar="COORD", help="coordinates for moment arms (default: all)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    return p


def run(args):
    from pathlib import Path

    from ..fileio import refuse_overwrite
    from ..formats.osim import read_model
    from .muscle_analysis import muscle_analysis
    model = read_model(args.model)
    name = args.name or model.name or Path(args.model).stem
    res = muscle_analysis(model, args.motion, time_range=args.time_range, muscles=args.muscles,
                          coordinates=args.coordinates, progress=not args.quiet)
    outs = [Path(args.results_dir) / f"{name}_MuscleAnalysis_Length.sto"] + \
        [Path(args.results_dir) / f"{name}_MuscleAnalysis_MomentArm_{c}.sto" for c in res.coordinates]
    refuse_overwrite(outs, (args.model, args.motion))
    res.write(args.results_dir, name, protect=(args.model, args.motion))
    return res


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from ..cli import run_reporting
    return run_reporting(lambda: run(args), quiet=args.quiet, summary=lambda r: r.summary())


if __name__ == "__main__":
    raise SystemExit(main())
