"""Marker refinement on every Price subject in the shared data, timed against OpenSim 4.6's
IK of the refinement trial measured in the same run (issue 9, item 4):

* the default gradient refinement of the refinement trial with the paper's settings (tilt
  weight 10, Sternum and both ASIS locked) — target ≤ 3× one OpenSim IK run of that trial
  (issue 22; issue 9's was 10×);
* the subject mode (3 fitted trials spanning the conditions, the other 12 validated, the
  report's before/after IK of all 15 included) — target ≤ 10× (issue 22; issue 9's was 30×).

Each line also splits the time into the before/after scoring IK and the search. Both sides
are timed alike, best of ``--repeat`` runs (3): OpenSim's tool after its library is loaded,
osimlite's refinement after its first run, whose time (it includes importing SciPy's optimizer,
about 1 s, paid once per process) is printed too. The subject mode is timed as a user calls it
(``refine_subject``: reading the setups, the refinement, the joint-angle check).

    python benchmarks/bench_refine.py [--pattern] [--repeat N]

``--pattern`` also runs the paper's pattern search on S01 at 5 mm next to the same search run on
OpenSim 4.6's IK (reference/pattern-search-opensim-4.6).
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's osimlite, not an installed one
import osimlite  # noqa: E402
from osimlite.refine.markers import refine_markers  # noqa: E402
from osimlite.refine.subject import refine_subject  # noqa: E402
from _common import HAVE_OPENSIM, S01, SHARED, best_of  # noqa: E402


def opensim_ik_seconds(setup_path: Path, repeat: int = 3) -> float | None:
    """Best of ``repeat`` wall times of OpenSim's InverseKinematicsTool on the setup (its folder as cwd)."""
    if not HAVE_OPENSIM:
        return None
    import opensim as osim
    osim.Logger.setLevelString("Off")  # its per-frame log would time the terminal, not the IK
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(setup_path.parent)
        try:
            def run():
                tool = osim.InverseKinematicsTool(str(setup_path))
                tool.setResultsDir(tmp)
                tool.setOutputMotionFileName(str(Path(tmp) / "out.mot"))
                tool.run()
            return best_of(run, repeat)
        finally:
            os.chdir(cwd)


def _split(res) -> str:
    t = res.settings.get("timing", {})
    if not t:
        return ""
    return (f"scoring IK before {t['scoring_before_s']:.1f} s + search {t['search_s']:.1f} s + scoring after "
            f"{t['scoring_after_s']:.1f} s")


def _best(fn, repeat: int):
    """(result of the fastest run, its wall time, the first run's wall time)."""
    best = (None, float("inf"))
    first = None
    for _ in range(max(1, repeat)):
        t = time.perf_counter()
        res = fn()
        dt = time.perf_counter() - t
        first = dt if first is None else first
        if dt < best[1]:
            best = (res, dt)
    return best[0], best[1], first


def bench_subject(base: Path, repeat: int = 3) -> None:
    man = json.loads((base / "manifest.json").read_text())["refinement"]
    setup = base / man["ik_setup"]
    model = osimlite.read_model(base / man["input_model"])
    kw = dict(markers=man["markers_refined_in_search_order"], locked=man["locked_marker_coordinates"],
              tilt_weight=man["pelvis_tilt_weight"])
    t_os = opensim_ik_seconds(setup, repeat)
    res, t1, first = _best(lambda: refine_markers(model, setup, **kw), repeat)
    b, a = res.before[0], res.after[0]
    move = max(np.linalg.norm(d) for d in res.displacements.values()) * 1000
    ratio = f", {t1 / t_os:.1f}x OpenSim's IK of the trial (target <= 3x)" if t_os else ""
    print(f"{base.name}: OpenSim 4.6 IK of {man['trial']}: " + (f"{t_os:.2f} s (best of {repeat})" if t_os
                                                              else "not installed"))
    print(f"{base.name}: default gradient on {man['trial']}: {t1:.1f} s (best of {repeat}; first run {first:.1f} s), "
          f"{res.evaluations} evaluations, RMS {b.rms_mm:.2f} -> {a.rms_mm:.2f} mm, largest move {move:.0f} mm{ratio}; "
          f"{_split(res)}")
    sub, ts, first = _best(lambda: refine_subject(base / "ik_setup", model=model, locked=man["locked_marker_coordinates"],
                                                  tilt_weight=man["pelvis_tilt_weight"]), repeat)
    red = np.mean([c.change_percent for c in sub.validation.trials])
    ratio = f", {ts / t_os:.1f}x OpenSim's IK of one trial (target <= 10x)" if t_os else ""
    print(f"{base.name}: subject mode (fitted {', '.join(sub.settings['subject']['fitted'])}; "
          f"{len(sub.settings['subject']['validation'])} validated): {ts:.1f} s (best of {repeat}; first run "
          f"{first:.1f} s), mean RMS reduction {red:.1f} % over {len(sub.validation.trials)} trials, "
          f"{len(sub.worse_trials)} worse, {sub.evaluations} evaluations{ratio}; {_split(sub)}")
    runs = sub.settings.get("search_runs", [])
    print(f"{base.name}: subject mode search runs: " + "; ".join(
        f"λ {r['lambda']:.3g}: {r['iterations']} it, stop {r['stop']}" for r in runs))


def bench_pattern() -> None:
    man = json.loads((S01 / "manifest.json").read_text())["refinement"]
    ref = json.loads((S01 / "reference" / "pattern-search-opensim-4.6" / "threshold_5mm_summary.json").read_text())
    model = osimlite.read_model(S01 / man["input_model"])
    print(f"OpenSim-4.6-based pattern search (reference): {ref['n_evals']} evaluations, {ref['wall_s']:.0f} s, "
          f"objective {ref['initial_objective']:.2f} -> {ref['final_objective_best']:.2f}")
    res = refine_markers(model, S01 / man["ik_setup"], markers=man["markers_refined_in_search_order"],
                         locked=man["locked_marker_coordinates"], tilt_weight=man["pelvis_tilt_weight"],
                         method="pattern", threshold=0.005)
    print(f"osimlite pattern: {res.evaluations} evaluations, {res.seconds:.1f} s, objective "
          f"{res.objective_initial:.2f} -> {res.objective_final:.2f}, speed-up vs reference "
          f"{ref['wall_s'] / res.seconds:.0f}x")


def main() -> None:
    subjects = sorted(p for p in (SHARED / "price2019").glob("S*") if (p / "manifest.json").exists())
    repeat = int(sys.argv[sys.argv.index("--repeat") + 1]) if "--repeat" in sys.argv else 3
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    for base in subjects:
        bench_subject(base, repeat)
    print(f"load average {os.getloadavg()[0]:.2f}")
    if "--pattern" in sys.argv:
        bench_pattern()


if __name__ == "__main__":
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        main()
