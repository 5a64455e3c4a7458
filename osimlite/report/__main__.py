"""Command line of ``python -m osimlite.report MANIFEST [-o report.html] [--jobs N] [--cache DIR] [--scheduler ADDRESS] [--screenshot] [-q]``."""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path



def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m osimlite.report",
        description="Run IK for every model x trial of a manifest (TOML or JSON; see docs/report.md) and write "
                    "one self-contained HTML page with the tables and figures, plus <stem>_files/ "
                    "(CSV, JSON, PNG) beside it.")
    p.add_argument("manifest", help="report manifest (.toml or .json)")
    p.add_argument("-o", "--output", default="report.html", help="HTML page to write (default: report.html)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: every available core)")
    p.add_argument("--cache", metavar="DIR", help="IK result cache (default: .osimlite-report-cache/ next to the output)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the IK on a Dask distributed cluster: scheduler address (tcp://host:8786) or "
                        "scheduler file (.json); needs pip install 'osimlite[dask]' (see docs/report.md)")
    p.add_argument("--no-cache", action="store_true", help="recompute every run and store nothing")
    p.add_argument("--screenshot", action="store_true",
                   help="also render the page in headless Chromium at 1280 px and save <stem>_files/screenshot.png "
                        "(a warning if Chromium is not installed)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from ..cli import report_error
    from ..fileio import refuse_overwrite
    from . import build_report
    from .manifest import load_manifest
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            man = load_manifest(args.manifest)
            inputs = [args.manifest, *(p for s in man.subjects for p in [*s.models.values(), *(t.setup for t in s.trials)])]
            refuse_overwrite([args.output], inputs)          # before hours of IK, not after
            rep = build_report(man, args.output, jobs=args.jobs, cache_dir=args.cache,
                               use_cache=not args.no_cache, progress=not args.quiet,
                               scheduler=args.scheduler)
    except BaseException as exc:  # noqa: BLE001 - one line and an exit code (osimlite/cli.py)
        if isinstance(exc, SystemExit):
            raise
        return report_error(exc)
    for sid, trial, model in rep.runs.failed:
        print(f"error: IK failed for {sid} {trial} with model {model}: {rep.runs.results[(sid, trial, model)].error}",
              file=sys.stderr)
    if args.screenshot:
        from . import files_dir
        from .browser import BrowserError, screenshot
        try:
            info = screenshot(args.output, files_dir(Path(args.output)) / "screenshot.png")
            if not args.quiet:
                print(f"screenshot: {info['screenshot']} (1280 x {info['screenshot_height']} px; "
                      f"{len(info['broken'])} broken images, page {info['scroll_width']} px wide)")
        except BrowserError as exc:
            print(f"warning: no screenshot: {exc}", file=sys.stderr)
    if not args.quiet:
        out = Path(args.output)
        print(f"{len(rep.runs.results)} IK runs ({rep.n_computed} computed, {rep.n_cached} from cache, "
              f"{len(rep.runs.failed)} failed) in {time.perf_counter() - t0:.1f} s; wrote {out} and "
              f"{out.with_name(out.stem + '_files')}/")
    return 0 if rep.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
