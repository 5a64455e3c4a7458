"""Time ``osimlite.validate`` on the S01 manual model with one trial and its IK setup (goal <= 0.2 s).

    python benchmarks/bench_validate.py [--repeat N]

The first timed run is cold (files not yet in the page cache, lazy imports done beforehand);
the reported number is the median of the runs.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

SHARED = Path(os.environ.get("OSIMLITE_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
S01 = SHARED / "price2019" / "S01"
MODEL = S01 / "models" / "S01_RRA_Model_newmass.osim"
TRIAL = S01 / "trc" / "S01_PSF_T06.trc"
SETUP = S01 / "ik_setup" / "S01_PSF_T06_IK_Settings.xml"
GOAL = 0.2


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    for p in (MODEL, TRIAL, SETUP):
        if not p.exists():
            print(f"missing {p} (set OSIMLITE_SHARED_DATA)", file=sys.stderr)
            return 2
    t0 = time.perf_counter()
    from osimlite.validate import run
    from osimlite.validate import output, rules_model, rules_setup, rules_trc  # noqa: F401  (import cost excluded)
    import osimlite.formats.osim, osimlite.formats.trc, osimlite.ik.setup  # noqa: E401,F401
    t_import = time.perf_counter() - t0
    times, report = [], None
    for _ in range(args.repeat):
        t = time.perf_counter()
        report = run([str(MODEL)], trc=[str(TRIAL)], setups=[str(SETUP)])
        times.append(time.perf_counter() - t)
    med = statistics.median(times)
    print(f"import: {t_import:.3f} s")
    print(f"validate S01 model + trial + setup: median {med:.3f} s, min {min(times):.3f} s, first {times[0]:.3f} s "
          f"over {args.repeat} runs (goal <= {GOAL} s): {'OK' if med <= GOAL else 'SLOW'}")
    print(f"findings: {report.count('error')} error(s), {report.count('warning')} warning(s), "
          f"{report.count('info')} info")
    return 0


if __name__ == "__main__":
    sys.exit(main())
