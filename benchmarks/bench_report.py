"""Time the whole S01+S02 report (60 IK runs) cold, i.e. with an empty cache (goal <= 30 s on 2 cores).

    python benchmarks/bench_report.py [--jobs N] [--keep DIR]

Runs ``build_report`` on ``fixtures/report/price2019_S01_S02.toml`` into a fresh temporary
folder (so the IK cache is empty), then once more warm (everything from the cache), and
prints one line per run. The wall time includes IK, tables, figures and writing the page.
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
        if rep.runs.failed:
            print(f"{len(rep.runs.failed)} run(s) failed", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
