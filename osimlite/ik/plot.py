"""``osimlite plot MOTION.mot`` (and ``osimlite ik SETUP --plot``): one PNG of an IK result
without a report manifest — the coordinates over time (rotations in degrees, translations in
metres: a column named ``*_tx``/``*_ty``/``*_tz`` is a translation, as in OpenSim's models) and,
when the marker-error file is found, the marker RMS and maximum error per frame in mm.

The errors file is ``--errors FILE``, else ``<trial>_ik_marker_errors.sto`` beside the motion
(``<trial>_ik.mot`` → ``<trial>_ik_marker_errors.sto``, IK's names). Needs matplotlib
(``pip install 'osimlite[report]'``); figures are drawn on an Agg canvas, no display.
"""
from __future__ import annotations

import argparse
import re
from pathlib import Path


from ..errors import OsimliteError

_TRANSLATION = re.compile(r"_t[xyz]$")


def errors_file_for(motion: Path) -> Path | None:
    """The marker-error file IK wrote beside ``motion`` (None when there is none)."""
    stem = motion.stem[:-3] if motion.stem.endswith("_ik") else motion.stem
    p = motion.with_name(f"{stem}_ik_marker_errors.sto")
    return p if p.is_file() else None


def plot_motion(motion, output=None, errors=None, title: str | None = None) -> Path:
    """Write the PNG of ``motion`` (a .mot/.sto of coordinates) and its marker errors
    (``errors``, or the file found by :func:`errors_file_for`); returns the PNG path
    (default: the motion's path with ``.png``), written atomically, never over an input."""
    from ..fileio import atomic_write
    from ..formats.storage import read_mot
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ModuleNotFoundError:  # pragma: no cover - depends on the environment
        raise OsimliteError("plotting needs matplotlib: pip install 'osimlite[report]'") from None
    motion = Path(motion)
    out = Path(output) if output is not None else motion.with_suffix(".png")
    if out.suffix.lower() != ".png":
        raise OsimliteError(f"{out}: expected a .png output, got {out.suffix or 'no suffix'!r}")
    df = read_mot(motion)
    if "time" not in df.columns or df.shape[1] < 2:
        raise OsimliteError(f"{motion}: expected a motion with a time column and coordinates, got columns "
                            f"{list(df.columns)[:5]}")
    err_path = Path(errors) if errors is not None else errors_file_for(motion)
    err = read_mot(err_path) if err_path is not None else None
    t = df.iloc[:, 0].to_numpy(float)
    cols = [c for c in df.columns[1:] if c != "time"]
    trans = [c for c in cols if _TRANSLATION.search(str(c))]
    rot = [c for c in cols if c not in trans]
    degrees = df.attrs.get("inDegrees")
    panels = [p for p in (("rot", rot), ("trans", trans)) if p[1]] + ([("err", None)] if err is not None else [])
    fig = Figure(figsize=(10, 3.2 * len(panels)), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (kind, names) in zip(axes, panels):
        if kind == "err":
            et = err.iloc[:, 0].to_numpy(float)
            for col, label in (("marker_error_RMS", "RMS"), ("marker_error_max", "max (the largest marker's)")):
                if col in err.columns:
                    ax.plot(et, err[col].to_numpy(float) * 1000.0, label=label)
            ax.set_ylabel("marker error (mm)")
            ax.set_title("marker error per frame")
            ax.legend(loc="upper right", fontsize=8)
        else:
            for c in names:
                ax.plot(t, df[c].to_numpy(float), label=str(c), lw=1)
            unit = "m" if kind == "trans" else ("deg" if degrees in (True, None) else "rad")
            ax.set_ylabel(f"{'translations' if kind == 'trans' else 'rotations'} ({unit})")
            ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, ncol=1 + len(names) // 14)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title or motion.name)
    fig.tight_layout()
    protect = tuple(p for p in (motion, err_path) if p is not None)
    with atomic_write(out, "wb", protect=protect) as fh:
        fig.savefig(fh, format="png")
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="osimlite plot", description=__doc__.split("\n\n")[0].replace("``", ""))
    p.add_argument("motion", help="IK motion (.mot) or any coordinates .sto")
    p.add_argument("-o", "--output", help="PNG to write (default: the motion's name with .png)")
    p.add_argument("--errors", help="marker-error .sto (default: <trial>_ik_marker_errors.sto beside the motion)")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary line")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from ..cli import run_reporting
    return run_reporting(lambda: plot_motion(args.motion, args.output, args.errors), quiet=args.quiet,
                         summary=lambda out: f"wrote {out}")


if __name__ == "__main__":
    raise SystemExit(main())
