"""What a refinement report keeps of a Scale tool run (``refine --subject --scale``, or a
``<scale_setup_file>`` in a refinement setup): factors, measurements, the static pose's error."""
from __future__ import annotations

import numpy as np


def scale_report(sres) -> dict:
    """JSON-ready summary of a :class:`~osimlite.scale.ScaleToolResult`."""
    out = {"setup": str(sres.setup.path), "subject_mass_kg": sres.setup.mass,
           "factors": {name: [float(v) for v in f] for name, f in sres.factors
                       if any(b.name == name for b in sres.model.bodies)},
           "measurements": [{"name": r.name, "factor": None if not np.isfinite(r.factor) else float(r.factor),
                             "pairs": [{"markers": list(p.markers), "model_m": p.model, "experimental_m": p.experimental}
                                       for p in r.pairs], "skipped": r.reason or None} for r in sres.measurements],
           "written": [str(p) for p in sres.written]}
    pl = sres.placement
    if pl is not None:
        out["static_pose"] = {"time_s": pl.time, "total_squared_error_m2": pl.total_squared_error,
                              "rms_mm": pl.rms * 1000, "max_error_mm": pl.max_error * 1000,
                              "worst_marker": pl.worst_marker, "markers_moved": len(pl.moved),
                              "largest_move_mm": max(pl.moved.values(), default=0.0) * 1000,
                              "markers_deleted": list(pl.deleted)}
    return out


def scale_summary(rep: dict) -> list[str]:
    """The report's scale part as summary lines."""
    lines = [f"scale ({rep['setup']}): " + ", ".join(f"{k} {v[0]:.4g}" + ("" if v[0] == v[1] == v[2] else
                                                                        f"/{v[1]:.4g}/{v[2]:.4g}")
                                                     for k, v in rep["factors"].items())]
    sp = rep.get("static_pose")
    if sp:
        lines.append(f"static pose (t = {sp['time_s']:g} s) before placement: marker RMS {sp['rms_mm']:.2f} mm, "
                     f"max error {sp['max_error_mm']:.1f} mm ({sp['worst_marker']}); {sp['markers_moved']} markers "
                     f"placed (largest move {sp['largest_move_mm']:.1f} mm)")
    return lines
