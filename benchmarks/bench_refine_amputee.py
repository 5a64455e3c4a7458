"""The amputee workflow (LaPrè et al. 2017) on A01: both stages of docs/examples with the default
method (gradient), and stage 2 as the authors ran it (pattern, from their stage-1 model), timed
next to one OpenSim 4.6 IK run of the refinement stride in the same process run (subprocess).

    PYTHONPATH=. python benchmarks/bench_refine_amputee.py [--no-faithful]

Prints each stage's time and evaluations, the ratio to one OpenSim IK run, the socket-frame move
and the mean marker RMS per stride (osimlite's IK, stage-2 coordinate lock states) of the input,
the authors' final model, the faithful and the default result.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import osimlite
from osimlite.refine.markers import evaluate_trials
from osimlite.refine.problem import Trial
from osimlite.refine.setup import read_refine_setup
from osimlite.refine.tool import joint_moves, run_refine_setup, run_refine_stages
from _common import HAVE_OPENSIM, REPO, SHARED

A01 = SHARED / "lapre2017" / "A01"
EXAMPLES = REPO / "docs" / "examples"
STRIDES = ("A01_PREF_T0015", "A01_PREF_T0017", "A01_PREF_T0018")


def localise(src: Path, d: Path) -> Path:
    out = d / src.name
    out.write_text(src.read_text().replace("../shared/data/", f"{SHARED.as_posix()}/"))
    return out


def score(path, locks) -> np.ndarray:
    m = osimlite.read_model(path)
    for n, v in locks.items():
        m.coordinate(n).locked = v
    trials = [Trial.from_setup(A01 / "ik_setup" / f"{s}_IK_Settings.xml") for s in STRIDES]
    return np.array([s.rms_mm for s in evaluate_trials(m, trials)])


def opensim_ik_seconds(d: Path) -> float:
    """Wall time of OpenSim's InverseKinematicsTool on the refinement stride (input model)."""
    code = (f"import time, opensim as osim\ntool = osim.InverseKinematicsTool({str(A01 / 'ik_setup' / (STRIDES[0] + '_IK_Settings.xml'))!r})\n"
            f"model = osim.Model({str(A01 / 'models' / 'A01_Left_TTAmp_SR1_scaled.osim')!r})\ntool.setModel(model)\n"
            f"tool.setResultsDir({str(d)!r})\ntool.setOutputMotionFileName({str(d / 'x.mot')!r})\n"
            "t = time.perf_counter()\ntool.run()\nprint('SECONDS', time.perf_counter() - t)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=d, timeout=900)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("SECONDS")]
    if not lines:
        raise RuntimeError(f"OpenSim IK failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    return float(lines[-1].split()[1])


def main() -> None:
    d = Path(tempfile.mkdtemp(prefix="bench-amputee-"))
    locks = read_refine_setup(EXAMPLES / "A01_stage2.xml").coordinate_locks
    t_os = opensim_ik_seconds(d) if HAVE_OPENSIM else float("nan")
    print(f"OpenSim 4.6 IK of {STRIDES[0]} (288 frames): {t_os:.1f} s")
    s1, s2 = localise(EXAMPLES / "A01_stage1.xml", d), localise(EXAMPLES / "A01_stage2.xml", d)
    t = time.perf_counter()
    res = run_refine_stages([s1, s2])
    total = time.perf_counter() - t
    for k, r in enumerate(res, start=1):
        print(f"default stage {k}: {r.evaluations} evaluations, {r.seconds:.1f} s, objective "
              f"{r.objective_initial:.1f} -> {r.objective_final:.1f}")
    (mv,) = joint_moves(res[1]).values()
    print(f"default, both stages: {total:.1f} s = {total / t_os:.1f}x one OpenSim IK run; socket frame moved "
          f"{mv['translation_mm']} mm ({mv['distance_mm']:.2f} mm), rotated {mv['orientation_deg']} deg")
    rows = {"input": score(A01 / "models" / "A01_Left_TTAmp_SR1_scaled.osim", locks),
            "authors": score(A01 / "models" / "A01_passive_FULL_auto_marker_place_4DOF_9-Aug-2017_15.54.16.osim",
                             locks)}
    if "--no-faithful" not in sys.argv:
        fd = d / "faithful"
        fd.mkdir()
        f2 = localise(EXAMPLES / "A01_stage2.xml", fd)
        fr = run_refine_setup(f2, method="pattern")
        (fmv,) = joint_moves(fr).values()
        print(f"faithful stage 2 (pattern from the authors' stage-1 model): {fr.evaluations} evaluations, "
              f"{fr.passes} passes, {fr.seconds:.1f} s = {fr.seconds / t_os:.1f}x one OpenSim IK run; objective "
              f"{fr.objective_initial:.1f} -> {fr.objective_final:.1f}; socket frame moved {fmv['translation_mm']} mm, "
              f"rotated {fmv['orientation_deg']} deg")
        rows["faithful"] = score(fd / "A01_stage2_refined.osim", locks)
    rows["default stage 1"] = score(d / "A01_stage1_refined.osim", locks)
    rows["default"] = score(d / "A01_stage2_refined.osim", locks)
    print("mean marker RMS (mm) per stride, osimlite IK with the stage-2 lock states:")
    print(f"{'model':16s} " + " ".join(f"{s:>15s}" for s in STRIDES))
    for k, v in rows.items():
        print(f"{k:16s} " + " ".join(f"{x:15.3f}" for x in v))
    print(json.dumps({k: [round(float(x), 4) for x in v] for k, v in rows.items()}))


if __name__ == "__main__":
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        main()
