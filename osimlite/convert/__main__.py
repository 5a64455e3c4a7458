"""Command line of ``python -m osimlite.convert IN OUT.trc [--rotate AXIS:DEG[,AXIS:DEG...]] [--units mm]``."""
from __future__ import annotations

import argparse

from ..cli import run_reporting
from ..formats.trc import TRC_UNITS


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m osimlite.convert",
        description="Convert a marker file (.c3d, .trc, .sto/.mot marker table) into an OpenSim .trc. "
                    "C3D files are read as OpenSim's C3DFileAdapter reads them (docs/formats.md); "
                    "reading them needs the ezc3d package (pip install 'osimlite[c3d]').")
    p.add_argument("input", help="marker file to read (.c3d, .trc, .sto, .mot)")
    p.add_argument("output", help=".trc file to write (never over the input)")
    p.add_argument("--rotate", metavar="AXIS:DEG", action="append", default=None,
                   help="rotate the markers from the lab's axes into OpenSim's, like osimC3D.rotateData: "
                        "e.g. x:-90 turns a Z-up lab into OpenSim's Y-up; repeat or comma-separate steps, "
                        "applied in order")
    p.add_argument("--units", choices=sorted(TRC_UNITS), default=None,
                   help="units to write (default: the input's, e.g. C3D POINT:UNITS)")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary line")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from . import convert_markers
    rotate = ",".join(args.rotate) if args.rotate else None
    return run_reporting(
        lambda: convert_markers(args.input, args.output, rotate=rotate, units=args.units), quiet=args.quiet,
        summary=lambda trc: f"wrote {args.output}: {trc.n_markers} markers x {trc.n_frames} frames "
                            f"({trc.times[0]:g}..{trc.times[-1]:g} s)" + (f", rotated {rotate}" if rotate else ""))


if __name__ == "__main__":
    raise SystemExit(main())
