"""Marker refinement on S01 with the paper's settings (trial S01_PSF_T06, tilt weight 10,
Sternum and both ASIS locked, 1 mm steps, threshold 5 mm): osimlite's `pattern` and `gradient`
next to the same pattern search run on OpenSim 4.6's IK (reference/pattern-search-opensim-4.6).

    python benchmarks/bench_refine.py
"""
from __future__ import annotations

import json
import warnings

import osimlite
from osimlite.refine.markers import refine_markers
from _common import S01


def main() -> None:
    man = json.loads((S01 / "manifest.json").read_text())["refinement"]
    ref = json.loads((S01 / "reference" / "pattern-search-opensim-4.6" / "threshold_5mm_summary.json").read_text())
    model = osimlite.read_model(S01 / man["input_model"])
    kw = dict(markers=man["markers_refined_in_search_order"], locked=man["locked_marker_coordinates"],
              tilt_weight=man["pelvis_tilt_weight"], threshold=0.005)
    print(f"OpenSim-4.6-based pattern search (reference): {ref['n_evals']} evaluations, {ref['wall_s']:.0f} s "
          f"({ref['s_per_eval']:.2f} s/eval), objective {ref['initial_objective']:.2f} -> "
          f"{ref['final_objective_best']:.2f}, trial RMS {ref['initial_avg_rms_mm']:.3f} -> "
          f"{ref['final_scored_by_opensim_ik_tool']['mean_rms_mm']:.3f} mm")
    for method in ("pattern", "gradient"):
        res = refine_markers(model, S01 / man["ik_setup"], method=method, **kw)
        b, a = res.before[0], res.after[0]
        print(f"osimlite {method:8s}: {res.evaluations} evaluations, {res.seconds:.1f} s "
              f"({res.seconds / res.evaluations * 1e3:.0f} ms/eval), objective {res.objective_initial:.2f} -> "
              f"{res.objective_final:.2f}, trial RMS {b.rms_mm:.3f} -> {a.rms_mm:.3f} mm, "
              f"speed-up vs reference {ref['wall_s'] / res.seconds:.0f}x")


if __name__ == "__main__":
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        main()
