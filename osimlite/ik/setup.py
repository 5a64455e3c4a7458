"""InverseKinematicsTool setup files (OpenSim 3.x and 4.x use the same tags).

Defaults follow OpenSim 4.6 (``opensim-semantics.md`` §8.1): a missing ``time_range``
means OpenSim's ``(-inf, 2)``, which we record as ``None`` so callers can warn; a task's
``weight`` defaults to 0 and ``apply`` to true. Paths are resolved relative to the setup
file's folder, then the working directory.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ReadError, combine_errors
from ..fileio import exists
from ..xmlsafe import child, children, read_xml, text

OPENSIM_DEFAULT_TIME_RANGE = (-math.inf, 2.0)
UNASSIGNED = ("", "Unassigned", "unassigned")
VALUE_TYPES = ("default_value", "manual_value", "from_file")


@dataclass
class IKMarkerTask:
    """Weight of one marker in the IK objective (``apply=False`` drops the marker)."""
    name: str
    apply: bool = True
    weight: float = 0.0
    line: int | None = None


@dataclass
class IKCoordinateTask:
    """A coordinate target: the model default, a manual value (rad / m) or a file column."""
    name: str
    apply: bool = True
    weight: float = 0.0
    value_type: str = "default_value"
    value: float = 0.0
    line: int | None = None


@dataclass
class IKSetup:
    """The contents of an InverseKinematicsTool setup file.

    File properties hold the raw strings of the file (None when absent or Unassigned);
    use :meth:`resolve_path` to turn one into a path.
    """
    path: Path | None = None
    name: str = ""
    model_file: str | None = None
    marker_file: str | None = None
    coordinate_file: str | None = None
    output_motion_file: str | None = None
    results_directory: str = "./"
    time_range: tuple[float, float] | None = None
    accuracy: float = 1e-5
    constraint_weight: float = math.inf
    report_errors: bool = True
    report_marker_locations: bool = False
    marker_rotation: str | None = None   # osimlite extension <marker_rotation>x:-90</marker_rotation>
    marker_tasks: list[IKMarkerTask] = field(default_factory=list)
    coordinate_tasks: list[IKCoordinateTask] = field(default_factory=list)
    lines: dict[str, int] = field(default_factory=dict)
    version: int | None = None

    @property
    def directory(self) -> Path:
        return Path(self.path).parent if self.path is not None else Path(".")

    @property
    def effective_time_range(self) -> tuple[float, float]:
        """The time range OpenSim would use (its default is (-inf, 2) s)."""
        return self.time_range if self.time_range is not None else OPENSIM_DEFAULT_TIME_RANGE

    def resolve_path(self, raw: str | None, what: str = "file", must_exist: bool = True) -> Path | None:
        """Resolve ``raw`` (a property value); ReadError listing every place tried if missing."""
        return resolve_input(raw, self.path, what, "InverseKinematicsTool", self.lines.get(what), must_exist)

    def output_path(self, raw: str | None) -> Path | None:
        """Where an output property points (relative to the setup folder)."""
        if raw is None or raw.strip() in UNASSIGNED:
            return None
        p = Path(raw.strip())
        return p if p.is_absolute() else self.directory / p

    def marker_weights(self) -> dict[str, float]:
        """Applied marker tasks: name -> weight, in task order."""
        return {t.name: t.weight for t in self.marker_tasks if t.apply}


def resolve_input(raw: str | None, setup_path, what: str, tool: str, line: int | None = None,
                  must_exist: bool = True) -> Path | None:
    """An input path named by a setup file: relative to the setup's folder, then the working
    directory. None for ""/Unassigned; a ReadError listing every place tried if it is missing."""
    if raw is None or raw.strip() in UNASSIGNED:
        return None
    p = Path(raw.strip())
    folder = Path(setup_path).parent if setup_path is not None else Path(".")
    cands = [p] if p.is_absolute() else list(dict.fromkeys([folder / p, Path(os.getcwd()) / p]))
    for c in cands:
        if exists(c):
            return c
    if not must_exist:
        return cands[0]
    raise ReadError(f"{what} {raw!r} not found (tried: {'; '.join(map(str, cands))})", path=setup_path,
                    line=line, element=f"/{tool}/{what}")


# Tool element names OpenSim 4.6 still reads under another name: ``Object::renameType`` in
# RegisterTypes_osimTools.cpp ("IKTool" -> "InverseKinematicsTool", OpenSim 2.x's spelling).
TOOL_ALIASES = {"InverseKinematicsTool": ("IKTool",)}


def find_tool(path, tag: str):
    """Read an OpenSim tool document; returns (its ``<tag>`` element, the document version).

    As OpenSim 4.6: the tool may be the document's root (version 10500, pre-1.6) or inside
    ``<OpenSimDocument Version=...>``, and may be spelled by an old name OpenSim still maps
    (:data:`TOOL_ALIASES`, e.g. OpenSim 2.x's ``<IKTool>``)."""
    _, tree = read_xml(path)
    root = tree.getroot()
    names = (tag, *TOOL_ALIASES.get(tag, ()))
    tool = root if root.tag in names else next((c for n in names if (c := child(root, n)) is not None), None)
    if tool is None:
        also = f" (or {', '.join(f'<{n}>' for n in names[1:])})" if len(names) > 1 else ""
        raise ReadError(f"expected <{tag}>{also} inside <{root.tag}>: this is not a {tag} setup", path=path,
                        line=root.sourceline)
    version = None
    if root.tag == "OpenSimDocument":
        try:
            version = int(root.get("Version", "0"))
        except ValueError:
            version = None
    elif root is tool:
        version = 10500   # no <OpenSimDocument>: OpenSim reads the file as version 10500 (XMLDocument)
    return tool, version


def _float(s: str, what: str, elem, path, element: str | None = None, errors: list | None = None) -> float:
    """``s`` as a number (Inf spellings allowed). On bad text: a ReadError naming ``elem``'s line
    and ``element`` (default ``/InverseKinematicsTool/<what>``), raised, or appended to ``errors``
    (then NaN is returned and reading goes on, to report every error of the file at once)."""
    s = s.strip()
    low = s.lower()
    if low in ("inf", "infinity", "+inf"):
        return math.inf
    if low in ("-inf", "-infinity"):
        return -math.inf
    try:
        return float(s)
    except ValueError:
        exc = ReadError(f"expected a number, got {s!r}", path=path, line=elem.sourceline,
                        element=element or f"/InverseKinematicsTool/{what}")
        if errors is None:
            raise exc from None
        errors.append(exc)
        return math.nan


def _bool(s: str, what: str, elem, path, element: str | None = None, errors: list | None = None) -> bool:
    """``s`` as true/false (1/0); errors as in :func:`_float` (True is returned)."""
    low = s.strip().lower()
    if low in ("true", "1"):
        return True
    if low in ("false", "0"):
        return False
    exc = ReadError(f"expected true or false, got {s.strip()!r}", path=path, line=elem.sourceline,
                    element=element or f"/InverseKinematicsTool/{what}")
    if errors is None:
        raise exc
    errors.append(exc)
    return True


def _value(el, tag: str, default: str, what, path, where: str, errors: list, parse=None):
    """The text of ``el``'s ``<tag>`` child (``default`` when absent), parsed by ``parse``
    (:func:`_float`) with the child's own line and element path in any error."""
    sub = child(el, tag)
    raw = (sub.text or "").strip() if sub is not None else ""
    return (parse or _float)(raw or default, tag, sub if sub is not None else el, path, f"{where}/{tag}", errors)


def _tasks(taskset, setup: IKSetup, path) -> None:
    if taskset is None:
        return
    if taskset.get("file"):
        # OpenSim lets a set live in its own file: <IKTaskSet file="tasks.xml"/>
        sub = setup.resolve_path(taskset.get("file"), "IKTaskSet")
        if path is not None and sub is not None and Path(sub).resolve() == Path(path).resolve():
            raise ReadError(f"<IKTaskSet file={taskset.get('file')!r}> names this setup file itself; expected a "
                            "separate file holding an <IKTaskSet>", path=path, line=taskset.sourceline,
                            element="/InverseKinematicsTool/IKTaskSet")
        _, tree = read_xml(sub)
        root = tree.getroot()
        taskset = root if root.tag == "IKTaskSet" else child(root, "IKTaskSet")
        if taskset is None:
            raise ReadError(f"expected an <IKTaskSet> as the root (or below <{root.tag}>)", path=sub,
                            line=root.sourceline)
        path = sub
    objs = child(taskset, "objects")
    errors = setup._errors
    for el in children(objs) if objs is not None else []:
        name = (el.get("name") or "").strip()
        where = f"/InverseKinematicsTool/IKTaskSet/{name}"
        apply_ = _value(el, "apply", "true", "apply", path, where, errors, _bool)
        weight = _value(el, "weight", "0", "weight", path, where, errors)
        if el.tag == "IKMarkerTask":
            setup.marker_tasks.append(IKMarkerTask(name, apply_, weight, el.sourceline))
        elif el.tag == "IKCoordinateTask":
            vt = (text(el, "value_type", "default_value") or "default_value").strip().lower()
            if vt not in VALUE_TYPES:
                import difflib
                close = difflib.get_close_matches(vt, VALUE_TYPES, n=1)
                vel = child(el, "value_type")
                errors.append(ReadError(f"expected one of {', '.join(VALUE_TYPES)}, got {vt!r}"
                                        + (f" (did you mean {close[0]!r}?)" if close else ""), path=path,
                                        line=(vel if vel is not None else el).sourceline, element=f"{where}/value_type"))
            value = _value(el, "value", "0", "value", path, where, errors)
            setup.coordinate_tasks.append(IKCoordinateTask(name, apply_, weight, vt, value, el.sourceline))
        else:
            errors.append(ReadError(f"expected IKMarkerTask or IKCoordinateTask, got unknown task type <{el.tag}>",
                                    path=path, line=el.sourceline, element=where))


def read_ik_setup(path) -> IKSetup:
    """Read an InverseKinematicsTool setup file (3.x or 4.x)."""
    path = Path(path)
    tool, version = find_tool(path, "InverseKinematicsTool")
    return parse_ik_tool(tool, path, version)


@dataclass
class _Prop:
    """A property OpenSim's conversion of an old setup adds (no element of the file)."""
    tag: str
    text: str
    sourceline: int | None


def _properties(tool, path, version: int | None) -> list:
    """The tool's property elements as OpenSim 4.6 reads them, in order.

    OpenSim 2.x setups (``<IKTool>`` of version ≤ 20201, or a root ``<IKTool>`` with no
    ``<OpenSimDocument>``) held the trial in ``<IKTrialSet><objects><IKTrial>``; OpenSim's
    ``InverseKinematicsTool::updateFromXMLNode`` moves the first IKTrial's children after the
    tool's own, drops ``<optimizer_algorithm>`` and appends ``<constraint_weight>20.0`` and
    ``<accuracy>`` 1e-4 (1e-5 for a root ``<IKTool>``); the first element of a name is the one
    read, so the tool's own properties win. (OpenSim also writes the converted setup next to the
    old one as ``*_v23.xml``; osimlite writes nothing.)"""
    kids = children(tool)
    old = tool.tag == "IKTool" and version is not None and version <= 20201
    if not old:
        return kids
    trialset = child(tool, "IKTrialSet")
    objs = child(trialset, "objects") if trialset is not None else None
    trial = child(objs, "IKTrial") if objs is not None else None
    if trial is None:
        raise ReadError(f"an OpenSim 2.x <IKTool> (version {version}) must hold <IKTrialSet><objects><IKTrial>; "
                        "got none (OpenSim 4.6: \"Old IKTool setup file doesn't have required IKTrialSet element\")",
                        path=path, line=tool.sourceline, element="/IKTool/IKTrialSet")
    line = trialset.sourceline
    accuracy = "1e-5" if tool.getparent() is None else "1e-4"
    return ([k for k in kids if k.tag not in ("IKTrialSet", "optimizer_algorithm")] + children(trial)
            + [_Prop("constraint_weight", "20.0", line), _Prop("accuracy", accuracy, line)])


def parse_ik_tool(tool, path, version: int | None = None) -> IKSetup:
    """An :class:`IKSetup` from an ``<InverseKinematicsTool>`` element (of a file at ``path``,
    against whose folder relative paths resolve)."""
    setup = IKSetup(path=path, name=tool.get("name", "") or "", version=version)
    errors: list[ReadError] = []
    setup._errors = errors          # every value error of the file, reported together at the end
    seen = set()
    for el in _properties(tool, path, version):
        if el.tag in seen:
            continue   # OpenSim reads the first element of a property's name (measured: <accuracy> twice)
        seen.add(el.tag)
        setup.lines[el.tag] = el.sourceline
        val = (el.text or "").strip()
        tag = el.tag
        if tag in ("model_file", "marker_file", "coordinate_file", "output_motion_file"):
            setattr(setup, tag, None if val in UNASSIGNED else val)
        elif tag == "marker_rotation":   # osimlite: lab-to-OpenSim rotation of the marker data
            setup.marker_rotation = val or None
        elif tag == "results_directory":
            setup.results_directory = val or "./"
        elif tag == "time_range":
            parts = val.split()
            if not parts:
                # <time_range/> reads as an empty list; OpenSim 4.6 then uses its default range,
                # exactly as for a missing element (measured: both stop at the frame nearest 2 s)
                setup.time_range = None
                continue
            if len(parts) != 2:
                errors.append(ReadError(f"expected two numbers (start end), got {val!r}", path=path,
                                        line=el.sourceline, element="/InverseKinematicsTool/time_range"))
                continue
            setup.time_range = (_float(parts[0], tag, el, path, errors=errors),
                                _float(parts[1], tag, el, path, errors=errors))
        elif tag in ("accuracy", "constraint_weight"):
            if val:
                setattr(setup, tag, _float(val, tag, el, path, errors=errors))
        elif tag in ("report_errors", "report_marker_locations"):
            if val:
                setattr(setup, tag, _bool(val, tag, el, path, errors=errors))
        elif tag == "IKTaskSet":
            _tasks(el, setup, path)
    del setup._errors
    if errors:
        raise combine_errors(errors)
    return setup
