"""Command line of ``python -m osimlite.scale``."""
from __future__ import annotations

import argparse


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m osimlite.scale",
        description="Run OpenSim's ScaleTool from a setup file: scale the generic model to the subject "
                    "(measurements and manual scales), place its markers on the static trial, and write the "
                    "files the setup names.",
        epilog="example: python -m osimlite.scale subject01_Setup_Scale.xml")
    p.add_argument("setup", help="ScaleTool setup file (.xml)")
    p.add_argument("--model", help="generic model file (overrides GenericModelMaker's model_file)")
    p.add_argument("--exact-pose", action="store_true",
                   help="solve MarkerPlacer's static pose to the exact IK optimum (default: where OpenSim's "
                        "optimizer stops at its accuracy 1e-4, as OpenSim's MarkerPlacer does)")
    p.add_argument("-q", "--quiet", action="store_true", help="no log and no summary")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from ..cli import run_reporting
    from .tool import run_scale_setup
    return run_reporting(lambda: run_scale_setup(args.setup, model=args.model, exact_pose=args.exact_pose),
                         quiet=args.quiet, summary=lambda r: r.summary())


if __name__ == "__main__":
    raise SystemExit(main())
