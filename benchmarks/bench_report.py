"""Time the whole S01+S02 report (60 IK runs) cold, i.e. with an empty cache (goal <= 30 s on 2 cores).

    python benchmarks/bench_report.py [--jobs N] [--keep DIR]

Runs ``build_report`` on ``fixtures/report/price2019_S01_S02.toml`` into a fresh temporary
folder (so the IK cache is empty), then once more warm (everything from the cache), and
prints one line per run. The wall time includes IK, tables, figures and writing the page.
With OpenSim installed, also the IK time per run (the IK phase over the computed runs; a
model's runs are solved in batches of 8 by ``solve_ik_many``) against one OpenSim
InverseKinematicsTool run of S01_PSF_T06 (3 runs just before the report and 3 just after, so that
both see the same load).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MANIFEST = REPO / "fixtures" / "report" / "price2019_S01_S02.toml"
GOAL = 30.0


def opensim_per_run() -> list[float] | None:
    """Wall times of 3 runs of OpenSim's InverseKinematicsTool on S01_PSF_T06 (its manual model)."""
    try:
        import opensim as osim
    except ImportError:
        return None
    osim.Logger.setLevelString("Off")
    shared = Path(os.environ.get("OSIMLITE_SHARED_DATA", REPO.parent / "shared" / "data"))
    setup = shared / "price2019" / "S01" / "ik_setup" / "S01_PSF_T06_IK_Settings.xml"
    if not setup.exists():
        return None
    cwd = os.getcwd()
    times = []
    with tempfile.TemporaryDirectory() as out:
        os.chdir(setup.parent)
        try:
            for _ in range(3):
                t = time.perf_counter()
                tool = osim.InverseKinematicsTool(str(setup))
                tool.setResultsDir(out)
                tool.setOutputMotionFileName(str(Path(out) / "os.mot"))
                tool.run()
                times.append(time.perf_counter() - t)
        finally:
            os.chdir(cwd)
    return times


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=None, help="worker processes (default: every available core)")
    ap.add_argument("--keep", metavar="DIR", help="write the report here instead of a temporary folder")
    args = ap.parse_args()
    from osimlite.report import build_report, default_cache_dir
    from osimlite.report.runs import default_jobs
    with tempfile.TemporaryDirectory(prefix="bench_report_") as tmp:
        out = Path(args.keep or tmp) / "report.html"
        cache = default_cache_dir(out)
        if cache.exists() and any(cache.iterdir()):
            print(f"cache {cache} is not empty; use an empty --keep folder", file=sys.stderr)
            return 2
        os_before = opensim_per_run()     # OpenSim just before and just after: the same machine load
        t0 = time.perf_counter()
        rep = build_report(MANIFEST, out, jobs=args.jobs)
        cold = time.perf_counter() - t0
        t1 = time.perf_counter()
        warm_rep = build_report(MANIFEST, out, jobs=args.jobs)
        warm = time.perf_counter() - t1
        ik = sum(r.seconds for r in rep.runs.results.values())
        jobs = args.jobs or default_jobs()
        print(f"report S01+S02 cold: {len(rep.runs.results)} IK runs ({rep.n_computed} computed) in {cold:.1f} s "
              f"on {jobs} process(es) [IK phase {rep.runs.seconds:.1f} s, sum of per-run IK {ik:.1f} s, "
              f"{os.cpu_count()} CPUs] (goal <= {GOAL:.0f} s: {'met' if cold <= GOAL else 'MISSED'})")
        print(f"report S01+S02 warm: {warm_rep.n_cached} runs from the cache, {warm_rep.n_computed} computed, "
              f"in {warm:.1f} s")
        per_run = rep.runs.seconds / max(1, rep.n_computed)
        os_after = opensim_per_run()
        if os_before is not None and os_after is not None:
            import statistics
            t_os = statistics.median(os_before + os_after)
            print(f"IK per run: osimlite {per_run * 1e3:.0f} ms (IK phase / computed runs, batched per model) vs OpenSim "
                  f"InverseKinematicsTool.run() {t_os * 1e3:.0f} ms on S01_PSF_T06 (median of 3 runs just before and 3 "
                  f"just after: {statistics.median(os_before) * 1e3:.0f} / {statistics.median(os_after) * 1e3:.0f} ms): "
                  f"{t_os / per_run:.1f}x (goal >= 20x); load average {os.getloadavg()[0]:.1f}")
        if rep.runs.failed:
            print(f"{len(rep.runs.failed)} run(s) failed", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
