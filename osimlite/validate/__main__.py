"""Command line: ``python -m osimlite.validate PATH... [--trc TRIAL...] [--setup SETUP...]
[--format text|json|junit|github] [--select RULES] [--ignore RULES] [--strict]``.

Exit status: 0 no error-level finding, 1 at least one (with ``--strict`` warnings count),
2 the validator could not run (bad arguments, missing paths, bad configuration).
Defaults come from ``[tool.osimlite.validate]`` in the nearest ``pyproject.toml``
(keys ``select``, ``ignore``, ``strict``, ``format``).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any, Sequence

from . import run
from .findings import GROUPS, RULES
from .output import FORMATS, render

CONFIG_KEYS = ("select", "ignore", "strict", "format")


class UsageError(Exception):
    """The validator cannot run (exit status 2)."""


def find_pyproject(start: Path) -> Path | None:
    """The nearest pyproject.toml in ``start`` or its parents."""
    start = start.resolve()
    for d in (start, *start.parents):
        p = d / "pyproject.toml"
        if p.is_file():
            return p
    return None


def load_config(path: Path | None, notes: list[str]) -> dict[str, Any]:
    """``[tool.osimlite.validate]`` of ``path`` (empty when absent or unreadable)."""
    if path is None:
        return {}
    try:
        import tomllib  # Python 3.11+
    except ModuleNotFoundError:
        try:
            import tomli as tomllib  # type: ignore[no-redef]
        except ModuleNotFoundError:
            notes.append(f"note: {path}: settings ignored (install 'tomli' to read pyproject.toml on Python < 3.11)")
            return {}
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{path}: invalid TOML: {exc}") from None
    cfg = data.get("tool", {}).get("osimlite", {}).get("validate", {})
    if not isinstance(cfg, dict):
        raise UsageError(f"{path}: [tool.osimlite.validate] must be a table")
    for k in cfg:
        if k not in CONFIG_KEYS:
            notes.append(f"note: {path}: unknown key {k!r} in [tool.osimlite.validate] ignored "
                         f"(known: {', '.join(CONFIG_KEYS)})")
    out = {k: cfg[k] for k in CONFIG_KEYS if k in cfg}
    if "strict" in out and not isinstance(out["strict"], bool):
        raise UsageError(f"{path}: [tool.osimlite.validate] strict must be true or false")
    if "format" in out and out["format"] not in FORMATS:
        raise UsageError(f"{path}: [tool.osimlite.validate] format must be one of {', '.join(FORMATS)}")
    for k in ("select", "ignore"):
        if k in out and not isinstance(out[k], (str, list)):
            raise UsageError(f"{path}: [tool.osimlite.validate] {k} must be a list of rule codes or a string")
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m osimlite.validate",
        description="Check OpenSim models (.osim), trials (.trc), motions (.mot/.sto) and IK setups (.xml).",
        epilog="Exit status: 0 no error, 1 errors found (warnings too with --strict), 2 could not run. "
               "Rules: see docs/validate.md or --list-rules.")
    p.add_argument("paths", nargs="*", metavar="PATH", help="model, trial, motion, setup or directory")
    p.add_argument("--trc", nargs="+", action="extend", default=[], metavar="TRIAL",
                   help="trial(s) to check against every model given as PATH")
    p.add_argument("--setup", nargs="+", action="extend", default=[], metavar="SETUP",
                   help="IK setup(s); each pulls in the model and trial it names")
    p.add_argument("--format", choices=FORMATS, default=None, help="output format (default text)")
    p.add_argument("--select", default=None, metavar="RULES",
                   help="only these rules: codes, prefixes or groups, comma-separated (e.g. OSL2,OSL501,units)")
    p.add_argument("--ignore", default=None, metavar="RULES", help="skip these rules (same syntax)")
    p.add_argument("--strict", action="store_true", default=None, help="warnings count as errors")
    p.add_argument("--no-strict", dest="strict", action="store_false", help="override strict=true from pyproject")
    p.add_argument("--output", "-o", default=None, metavar="FILE", help="write the report to FILE (default stdout)")
    p.add_argument("--config", default=None, metavar="PYPROJECT", help="read settings from this pyproject.toml")
    p.add_argument("--no-config", action="store_true", help="ignore pyproject.toml")
    p.add_argument("--list-rules", action="store_true", help="print the rules and exit")
    return p


def _check_inputs(args) -> None:
    """Every PATH must exist; --trc/--setup files (and PATHs that are not folders) must be readable
    regular files. Otherwise the validator cannot run: UsageError (exit 2), one message."""
    import stat
    problems = []
    for kind, items in (("", args.paths), ("--trc ", args.trc), ("--setup ", args.setup)):
        for p in items:
            try:
                st = os.stat(p)
            except FileNotFoundError:
                problems.append(f"{kind}{p}: not found")
                continue
            except OSError as exc:
                problems.append(f"{kind}{p}: cannot access: {exc.strerror or exc}")
                continue
            if stat.S_ISDIR(st.st_mode):
                if kind:
                    problems.append(f"{kind}{p}: is a directory; expected a file")
                continue
            if not stat.S_ISREG(st.st_mode):
                problems.append(f"{kind}{p}: not a regular file")
                continue
            try:
                with Path(p).open("rb") as fh:
                    fh.read(1)
            except OSError as exc:
                problems.append(f"{kind}{p}: cannot read: {exc.strerror or exc}")
    if problems:
        raise UsageError("; ".join(problems))


def _rules_table() -> str:
    lines = []
    for group in GROUPS:
        rules = [r for r in RULES.values() if r.group == group]
        if rules:
            lines.append(f"{group}:")
            lines.extend(f"  {r.id}  {r.severity:<7}  {r.title}" for r in rules)
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.list_rules:
        sys.stdout.write(_rules_table())
        return 0
    notes: list[str] = []
    try:
        cfg_path = None if args.no_config else (Path(args.config) if args.config else find_pyproject(Path.cwd()))
        if args.config and not Path(args.config).is_file():
            raise UsageError(f"--config {args.config}: file not found")
        cfg = load_config(cfg_path, notes)
        if not (args.paths or args.trc or args.setup):
            raise UsageError("nothing to check: give at least one PATH, --trc TRIAL or --setup SETUP")
        _check_inputs(args)
        fmt = args.format or cfg.get("format", "text")
        strict = args.strict if args.strict is not None else bool(cfg.get("strict", False))
        select = args.select if args.select is not None else cfg.get("select")
        ignore = args.ignore if args.ignore is not None else cfg.get("ignore")
        try:
            report = run(args.paths, args.trc, args.setup, select=select, ignore=ignore)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        text = render(report, fmt, strict)
    except UsageError as exc:
        for n in notes:
            print(n, file=sys.stderr)
        print(f"osimlite.validate: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # a bug: report it as "could not run"
        print(f"osimlite.validate: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    for n in notes:
        print(n, file=sys.stderr)
    if args.output:
        from ..fileio import atomic_write
        inputs = [*args.paths, *args.trc, *args.setup, *report.files]
        try:
            with atomic_write(args.output, protect=tuple(inputs)) as fh:
                fh.write(text)
        except (OSError, KeyboardInterrupt) as exc:      # WriteError is an OSError
            print(f"osimlite.validate: error: cannot write {args.output}: {exc}", file=sys.stderr)
            return 130 if isinstance(exc, KeyboardInterrupt) else 2
        if fmt != "text":
            sys.stdout.write(render(report, "text", strict))
    else:
        sys.stdout.write(text)
    return 1 if report.failed(strict) else 0


if __name__ == "__main__":
    sys.exit(main())
