"""``osimlite`` (console script) and ``python -m osimlite``: one entry point for every tool.

``osimlite run SETUP`` dispatches on the setup's tool, as OpenSim's ``opensim-cmd run-tool``
does: the first element inside ``<OpenSimDocument>`` (:data:`TOOLS`) or, for a ``.toml``/
``.json`` file, a report manifest. ``osimlite COMMAND ARGS...`` forwards ``ARGS`` to the
command's module (:data:`COMMANDS`), whose ``main(argv=None) -> int`` is the same function
``python -m osimlite.COMMAND`` runs.

The tools are imported lazily, only the one asked for: ``osimlite --version`` and ``--help``
import no tool. A command whose package is not part of this installation (e.g. ``scale`` before
it lands) is one ``error:`` line and exit 2; when its package appears with a ``__main__.py``
defining ``main(argv)`` it works without an edit here.
"""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

#: command -> (module whose ``main(argv)`` runs it, one-line description, example)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "run": ("", "run a setup file, dispatched on its tool (IK, refinement, scale, report manifest)",
            "osimlite run S01_PSF_T06_IK_Settings.xml"),
    "ik": ("osimlite.ik.__main__", "inverse kinematics from an InverseKinematicsTool setup",
           "osimlite ik S01_PSF_T06_IK_Settings.xml -v --plot"),
    "refine": ("osimlite.refine.__main__", "marker-placement refinement (Price et al. 2019)",
               "osimlite refine --subject price2019/S01/ik_setup"),
    "scale": ("osimlite.scale.__main__", "scale a generic model to a subject (ScaleTool setup)",
              "osimlite scale subject01_Setup_Scale.xml"),
    "analyze": ("osimlite.analyze.__main__", "muscle-tendon lengths and moment arms along a motion",
                "osimlite analyze subject.osim walk_ik.mot --results-dir out"),
    "validate": ("osimlite.validate.__main__", "CI checks of models, trials and setups",
                 "osimlite validate price2019/S01/ --format github"),
    "report": ("osimlite.report.__main__", "batch IK over a study, one HTML page",
               "osimlite report study.toml -o report.html"),
    "convert": ("osimlite.convert.__main__", "any marker file to an OpenSim .trc",
                "osimlite convert trial.c3d trial.trc --rotate x:-90"),
    "plot": ("osimlite.ik.plot", "PNG of an IK motion's coordinates and marker errors",
             "osimlite plot S01_PSF_T06_ik.mot"),
}

#: setup tool element -> command (``osimlite run``)
TOOLS = {
    "InverseKinematicsTool": "ik",
    "MarkerRefinementTool": "refine",
    "ScaleTool": "scale",
}   # (osimlite analyze takes MODEL MOTION, not an AnalyzeTool setup: not dispatched by run)
MANIFEST_SUFFIXES = (".toml", ".json")


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: osimlite COMMAND [ARGS...]    (osimlite COMMAND --help for a command's options)",
             "       osimlite run SETUP [ARGS...]  (dispatch on the setup's tool)",
             "       osimlite --version", "", "commands:"]
    for name, (_, what, example) in COMMANDS.items():
        lines.append(f"  {name:<{width}}  {what}")
        lines.append(f"  {'':<{width}}    e.g. {example}")
    lines += ["", "exit status: 0 done, 1 ran but failed, 2 unusable input or usage, 130 interrupted"]
    return "\n".join(lines)


def _error(msg: str) -> int:
    print(f"osimlite: error: {msg}", file=sys.stderr)
    return 2


def _load(command: str):
    """The ``main`` of ``command``'s module, or an error line (str) when it is not installed."""
    module = COMMANDS[command][0]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        pkg = module.rsplit(".", 1)[0] if module.endswith(".__main__") else module
        if exc.name in (module, pkg):
            return (f"osimlite {command}: this installation has no {pkg} package (expected {module} with "
                    f"main(argv)); the command is not available in osimlite {_version()}")
        raise
    main = getattr(mod, "main", None)
    if not callable(main):
        return f"osimlite {command}: {module} has no main(argv) function"
    return main


def _version() -> str:
    from .version import __version__
    return __version__


def tool_of(path: str) -> tuple[str | None, str]:
    """(command, what was found) for ``osimlite run PATH``."""
    from .fileio import exists, is_dir
    from .xmlsafe import tool_element
    p = Path(path)
    if not exists(p) or is_dir(p):
        return None, "a directory" if is_dir(p) else "no such file"
    if p.suffix.lower() in MANIFEST_SUFFIXES:
        return "report", "a report manifest"
    tool = tool_element(p)
    if tool in TOOLS:
        return TOOLS[tool], f"<{tool}>"
    return None, f"<{tool}>" if tool else "no XML element"


def run(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: osimlite run SETUP [ARGS...]\n\nRun SETUP with the tool its first element names: "
              + ", ".join(f"<{t}> -> osimlite {c}" for t, c in TOOLS.items())
              + "; a .toml/.json report manifest -> osimlite report. ARGS go to that tool.\n"
                "e.g. osimlite run S01_PSF_T06_IK_Settings.xml -q", file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    command, found = tool_of(argv[0])
    if command is None:
        known = ", ".join(f"<{t}>" for t in TOOLS)
        return _error(f"{argv[0]}: expected a setup file whose tool element is one of {known} (or a .toml/.json "
                      f"report manifest), got {found}")
    return _call(command, list(argv))


def _call(command: str, args: list[str]) -> int:
    main_fn = _load(command)
    if isinstance(main_fn, str):
        return _error(main_fn)
    try:
        return int(main_fn(args) or 0)
    except SystemExit as exc:           # argparse's --help (0) and usage errors (2)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)


def main(argv=None) -> int:
    """``osimlite COMMAND ARGS...``; returns the command's exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        if len(argv) > 1 and argv[0] == "help" and argv[1] in COMMANDS:
            return main([argv[1], "--help"])
        print(usage(), file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    if argv[0] in ("-V", "--version"):
        print(f"osimlite {_version()}")
        return 0
    command, rest = argv[0], argv[1:]
    if command == "run":
        return run(rest)
    if command not in COMMANDS:
        import difflib
        close = difflib.get_close_matches(command, list(COMMANDS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        return _error(f"unknown command {command!r}{hint}; expected one of {', '.join(COMMANDS)}")
    return _call(command, rest)


if __name__ == "__main__":
    raise SystemExit(main())
