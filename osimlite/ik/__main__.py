"""Command line of ``python -m osimlite.ik``."""
from __future__ import annotations

import argparse
import os
import sys

_BLAS_VARS = ("OSIMLITE_BLAS_THREADS", "OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def _one_blas_thread_at_start() -> None:
    """Called first by :func:`main` (``python -m osimlite.ik``, ``osimlite ik``, ``osimlite run``):
    when NumPy is not imported yet, start OpenBLAS with one thread
    (``OPENBLAS_NUM_THREADS=1``) unless the environment sets a thread count. The solve runs on one
    BLAS thread anyway (:mod:`osimlite.ik.threads`), and starting OpenBLAS's second thread costs
    ~0.1 s of CPU in every fresh process (measured, ``benchmarks/README.md``, "IK tool run");
    nothing else the tool does uses BLAS on arrays large enough to be threaded, so every number
    written is the same."""
    if "numpy" not in sys.modules and not any(os.environ.get(v) for v in _BLAS_VARS):
        os.environ["OPENBLAS_NUM_THREADS"] = "1"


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
    loc = p.add_mutually_exclusive_group()
    loc.add_argument("--marker-locations", dest="marker_locations", action="store_true", default=None,
                     help="also write <name>_ik_model_marker_locations.sto (overrides report_marker_locations)")
    loc.add_argument("--no-marker-locations", dest="marker_locations", action="store_false",
                     help="do not write the marker locations, whatever report_marker_locations says")
    p.add_argument("--plot", action="store_true",
                   help="also write <motion>.png: the coordinates and marker errors over time (needs matplotlib)")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="one line per frame, as OpenSim's IK tool logs it: Frame N (t = ...): total squared error, "
                        "marker error RMS and max (marker)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    return p


def frame_lines(r) -> list[str]:
    """OpenSim's per-frame IK log lines (InverseKinematicsTool, report_errors): the frame's row in
    the marker file, its time, the total squared error (m²), the RMS and the largest marker error (m)
    and the marker that has it."""
    worst = r.worst_marker
    g = _fmt_double
    return [f"Frame {int(row)} (t = {g(t)}):\t total squared error = {g(tse)}, marker error: RMS = "
            f"{g(rms)}, max = {g(mx)} ({name})"
            for row, t, tse, rms, mx, name in zip(r.rows, r.times, r.total_squared_error, r.marker_error_rms,
                                                  r.marker_error_max, worst)]


def _fmt_double(x) -> str:
    """A double as OpenSim's log prints it (fmt's ``{}``): the shortest text that reads back, no ``.0``."""
    t = repr(float(x))
    return t[:-2] if t.endswith(".0") else t


def _summary(r, args) -> str:
    lines = frame_lines(r) if args.verbose else []
    lines.append(r.summary())
    written = [str(p) for p in getattr(r, "written", [])]
    if getattr(r, "plot", None) is not None:
        written.append(str(r.plot))
    if written:
        lines.append("wrote " + ", ".join(written))
    return "\n".join(lines)


def main(argv=None) -> int:
    _one_blas_thread_at_start()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        weight = _weight(args.constraint_weight)
    except ValueError as e:
        parser.error(str(e))
    from ..cli import run_reporting
    from .tool import run_ik_setup

    def job():
        r = run_ik_setup(args.setup, output=args.output, results_dir=args.results_dir, model=args.model,
                         markers=args.markers, time_range=tuple(args.time_range) if args.time_range else None,
                         progress=not args.quiet, constraint_weight=weight, marker_locations=args.marker_locations)
        if args.plot:
            _plot(r)
        return r
    return run_reporting(job, quiet=args.quiet, summary=lambda r: _summary(r, args))


def _plot(r) -> None:
    """``--plot``: the PNG beside the motion written (errors from the marker-error file written)."""
    from ..errors import OsimliteError
    from .plot import plot_motion
    written = [p for p in getattr(r, "written", [])]
    motions = [p for p in written if p.suffix.lower() == ".mot"]
    if not motions:
        raise OsimliteError("--plot: no motion file was written (the setup names no output_motion_file; give "
                            "--output)")
    errors = next((p for p in written if p.name.endswith("_ik_marker_errors.sto")), None)
    r.plot = plot_motion(motions[0], errors=errors, title=f"IK {r.name}".strip())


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
